"""Estimation: PERCH, C-PERCH and D2P (thesis Ch. 3-5) and their baselines.

``config`` (settings and result types) -> ``problem`` (set-up: table, scorer scene, hypotheses
from ``hypotheses`` with ``icp`` and ``footprints``) -> ``tree`` (the Monotone Scene Generation
Tree: successors, lazy edges, with ``memo``'s reused counts, ``solids``' collision tests and
``heuristics``) -> ``estimator``
(the entry point: Focal-MHA*, the alpha sweep, the depth-first fallback); ``baselines`` holds
greedy and BF-ICP; ``dataset`` estimates an image of a BOP dataset.

May import: ``errors``, ``geometry``, ``scene``, ``scoring``, ``data`` and ``search``.
"""
