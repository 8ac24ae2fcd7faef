"""Scoring: the batched JAX scorer, the only place that builds JAX programs for the explanation cost.

The cost kernel (windowed outlier counts, Eq. 3.1-3.2 and 4.1-4.5), the scorer that batches,
memoises and composes renders of candidate poses against a scene, the batched planar ICP of
hypotheses, JAX's compilation settings, and the Open3D+NumPy baseline with the benchmark that
compares the two.

May import: ``errors``, ``geometry`` and ``scene``.
"""
