"""What each model's first batches hold on one frame: RANSAC's and PPF's (``geometric_poses``).

    python benchmarks/ppf_batches.py [--bop ../shared/real/lmo] [--scene 2] [--im 3]

The frame's set-up as RANSAC-Tree runs it with ``geometric_poses=True`` (table found, PPF
matches and voted poses per model), then per ground-truth object: its first RANSAC batch
(``4 x ransac_batch`` proposals, the ``ransac_batch`` cheapest alone kept) and its PPF batch
(the distinct voted poses, at most ``geometric_source.PPF_POSE_CANDIDATES``, the ``ransac_batch``
cheapest of those with silhouette support >= ``geometric_edge_support`` kept, as the estimator
keeps them), each candidate's cost alone at the search's width (the tree's fitness) and ADD-S / diameter to the
truth. Candidates far from the truth but cheaper than "not found" (``null_cost``) are successors
the search must rule out. No timing is measured beyond the set-up's.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import numpy as np

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points
from perch_jax.estimation import problem
from perch_jax.estimation import ransac_tree as RT
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.geometric_source import GeometricMatches, ppf_pose_batch
from perch_jax.estimation.ransac import CandidateSource
from perch_jax.estimation.silhouette import admit_by_support


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bop", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared/real/lmo"))
    ap.add_argument("--scene", type=int, default=2)
    ap.add_argument("--im", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    ds = BopDataset(a.bop)
    gts = ds.ground_truth(a.scene, a.im)
    models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, geometric_poses=True, seed=a.seed)
    t0 = time.perf_counter()
    fr = problem.prepare(ds.observation(a.scene, a.im), [models[g.obj_id] for g in gts], cfg)
    rng = np.random.default_rng(cfg.seed)
    tree, scene = RT.frame_tree(fr, cfg)
    geo = GeometricMatches(fr, cfg)
    corr = {m.name: geo.matches(m.name)[0] for m in models.values()}
    print(f"set-up (table, PPF per model) {time.perf_counter() - t0:.1f} s; not found costs {cfg.null_cost}", flush=True)
    for g in gts:
        m = models[g.obj_id]
        mp = model_points(m)
        src = CandidateSource(corr[m.name], cfg, rng, m.diameter)
        first = tree.add(m.name, src.propose(4 * cfg.ransac_batch), "ransac", keep=cfg.ransac_batch)
        V = ppf_pose_batch(m, geo.matches(m.name)[1])
        ppf = tree.add(m.name, V, "ppf", keep=cfg.ransac_batch, admit=admit_by_support(fr.scorer, scene, cfg.geometric_edge_support))
        for name, cs in (("ransac", first), ("ppf", ppf)):
            if cs is None:
                print(f"obj {g.obj_id} {name}: no candidate")
                continue
            e = np.array([M.adds(mp, p, g.pose) / m.diameter for p in cs.poses])
            print(
                f"obj {g.obj_id} {name}: {len(e)} candidates, {int((e < 0.1).sum())} within 0.1 d; "
                f"cost alone {np.round(cs.fitness, 3).tolist()}; ADD-S/d {np.round(e, 2).tolist()}",
                flush=True,
            )


if __name__ == "__main__":
    main()
