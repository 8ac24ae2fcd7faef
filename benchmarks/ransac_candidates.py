"""Time CandidateSource.propose (RANSAC candidates of one model), for a side by side of two trees:

PYTHONPATH=<tree> python benchmarks/ransac_candidates.py
"""

import time

import numpy as np
from scipy.spatial.transform import Rotation

from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.correspondences import drawn_from_truth
from perch_jax.estimation.ransac import CandidateSource

rng = np.random.default_rng(0)
surf = rng.uniform(-0.08, 0.08, (2000, 3))
pose = np.eye(4)
pose[:3, :3] = Rotation.random(random_state=1).as_matrix()
pose[:3, 3] = [0.05, -0.02, 0.7]
cloud = rng.uniform([-0.4, -0.3, 0.5], [0.4, 0.3, 1.2], (5000, 3))
for n, r in ((60, 0.5), (100, 0.2), (300, 0.2)):
    corr = drawn_from_truth("m", surf, pose, n, r, rng, scene_points=cloud)
    src = CandidateSource(corr, EstimatorConfig(), np.random.default_rng(1), 0.2)
    src.propose(40)
    t0 = time.perf_counter()
    out = []
    for _ in range(10):
        out.append(src.propose(40))
    dt = (time.perf_counter() - t0) / 10
    print(
        f"matches {n} inliers {r}: {dt * 1000:.1f} ms per batch of 500 triplets; poses {sum(len(o) for o in out)}; first {np.round(out[0][0, :3, 3], 6).tolist() if len(out[0]) else None}"
    )
