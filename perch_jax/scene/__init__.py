"""The observed scene: what a camera gave, and the table the objects stand on.

Observations (depth in metres, intrinsics, mask; checked), depth file I/O, sensor noise models,
the support plane (RANSAC) and the table frame with its 3-DoF poses, and preprocessing (the
object points standing on the table and their search region).

May import: ``errors`` and ``geometry``.
"""
