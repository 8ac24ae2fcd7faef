"""Where PPF's right pose ranks: by votes, among the distinct poses, and by depth fitness.

    python benchmarks/ppf_distinct.py --bop DIR [--targets 2:17,6:18,...] [--found SCENES]

DIR: the stacked benchmark's scenes (benchmarks/stacked.py). Per target (scene:obj_id), PPF on
the frame's object points as RANSAC-Tree runs it (the table from the generator, references
strided as geometric_source.GeometricMatches does), then: how many of the 100 best matches are
within 1.5 cm of the truth; the first of the voted poses within ADD-S 0.1 d; the distinct poses
(ransac.distinct_poses) rendered alone, and for N = 40, 100, 200, 400 the rank by fitness (the
object's C-PERCH cost alone) of the first right one among the first N distinct. The default
targets are the 18 of the 2026-12-18 12:57 run (`geometric_poses`, 30 s) missed without a
candidate within 0.1 d; ``--found 1,3`` lists every target of those scenes instead.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points
from perch_jax.estimation import descriptors, ppf, problem, ransac
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.geometric_source import ppf_reference_step
from perch_jax.estimation.problem import auto_search_width
from perch_jax.estimation.ransac_tree import RansacTree

MISSED = "2:17,6:18,8:17,9:9,9:17,11:7,14:17,16:1,16:19,19:17,19:7,20:18,21:5,24:5,25:18,27:11,29:19,30:18"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bop", required=True)
    ap.add_argument("--targets", default=MISSED)
    ap.add_argument("--found", help="comma-separated scenes: every target of them")
    args = ap.parse_args(argv)
    ds, cfg = BopDataset(args.bop), EstimatorConfig()
    if args.found:
        targets = [(int(s), g.obj_id) for s in args.found.split(",") for g in ds.ground_truth(int(s), 0) if g.visib_fract >= 0.1]
    else:
        targets = [tuple(int(x) for x in t.split(":")) for t in args.targets.split(",")]
    for s, oid in targets:
        gts = ds.ground_truth(s, 0)
        models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
        fr = problem.prepare(ds.observation(s, 0), [models[g.obj_id] for g in gts], cfg, camera_from_table=ds.table(s, 0))
        cam, depth = fr.pre.observation.camera, fr.pre.observation.depth
        pts = cam.backproject(depth)[depth > 0]
        g = next(x for x in gts if x.obj_id == oid)
        m = models[oid]
        step = ppf_reference_step(len(descriptors.voxel_down(pts, ppf.PPF_VOXEL * m.diameter)))
        t0 = time.perf_counter()
        corr, T, _ = ppf.ppf_with_poses(m, pts, ref_step=step, rng=np.random.default_rng(0))
        t_ppf = time.perf_counter() - t0
        right = np.linalg.norm(corr.model_points @ g.pose[:3, :3].T + g.pose[:3, 3] - corr.scene_points, axis=1) < 0.015
        mp = model_points(m)
        e_all = np.array([M.adds(mp, p, g.pose) / m.diameter for p in T])
        first = int(np.argmax(e_all < 0.1)) if (e_all < 0.1).any() else None
        P = T[ransac.distinct_poses(T, m.mesh.bounding_box.centroid, m.diameter, limit=400)]
        width = auto_search_width(cam, list(fr.unique.values()), depth, cfg.scoring_width)
        scene = fr.scorer.add_scene(fr.pre.observation, delta=cfg.delta, scoring_width=cfg.scoring_width if width is None else width)
        tree = RansacTree(fr.scorer, scene, Counter(x.name for x in fr.models), cfg, fr.scorer.scene(scene).n_observed)
        fit = tree.add(m.name, P, "ppf").fitness
        e = np.array([M.adds(mp, p, g.pose) / m.diameter for p in P])
        ranks = []
        for n in (40, 100, 200, 400):
            sub = np.arange(min(n, len(P)))
            good = np.flatnonzero(e[sub[np.argsort(fit[sub], kind="stable")]] < 0.1)
            ranks.append(f"N={n}: {good[0] if len(good) else '-'}")
        print(
            f"scene {s} obj {oid} visible {g.visib_fract:.2f}: 100 best matches right {int(right.sum())}; first right voted pose "
            f"{first} of {len(T)}; {len(P)} distinct; fitness rank of the first right: {', '.join(ranks)} [PPF {t_ppf:.1f} s]",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
