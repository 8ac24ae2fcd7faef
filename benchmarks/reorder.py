"""Re-ordering moves (``perch_jax.estimation.reorder``) from a first answer, on one real frame:

    python benchmarks/reorder.py DATASET SCENE [--budget N] [--real ../shared/real]   # e.g. ycbv 2

The frame's first image is set up with the defaults (no time limit). The first answer is a scene
completed depth first (``estimator.dive``), or with ``--budget N`` the answer of a search of N
expansions with the moves off. The moves then run to the end (no deadline). Prints both costs,
the moves' time and counts, and ADD-S / diameter per object of both answers (BENCHMARKS.md
"Re-ordering moves").
"""

import argparse
import pathlib
import time

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points
from perch_jax.estimation import reorder
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.estimator import dive, objects_of, search
from perch_jax.estimation.problem import set_up
from perch_jax.estimation.tree import SceneTree

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("dataset")
p.add_argument("scene", type=int)
p.add_argument("--budget", type=int, default=None, help="first answer from a search of this many expansions (moves off)")
p.add_argument("--real", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "real"))
a = p.parse_args()
ds = BopDataset(pathlib.Path(a.real) / a.dataset)
i = ds.image_ids(a.scene)[0]
gts = ds.ground_truth(a.scene, i)
gt = {g.obj_id: g for g in gts}
models = {o: ds.load_model(o) for o in gt}
cfg = EstimatorConfig(time_limit=None, max_expansions=a.budget, reorder=False)
t0 = time.perf_counter()
tree = SceneTree(set_up(ds.observation(a.scene, i), [models[g.obj_id] for g in gts], cfg))
t1 = time.perf_counter()
if a.budget is None:
    gids, cost = dive(tree, cfg.alpha)
    source = "dive"
else:
    res, _ = search(tree, cfg.alpha, None, a.budget)
    if res.goal is None:
        raise SystemExit(f"no complete scene in {a.budget} expansions")
    gids, cost, source = res.goal.gids, res.cost, f"search of {a.budget} expansions"
t2 = time.perf_counter()
moved, moved_cost, st = reorder.improve(tree, gids)
print(f"set-up {t1 - t0:.1f} s; {source}: cost {cost:.4f} in {t2 - t1:.1f} s; moves: cost {moved_cost:.4f}, {st}")
names = {m.name: o for o, m in models.items()}
for label, seq in ((source, gids), ("moved", moved)):
    out = []
    for o in objects_of(tree, seq):
        oid = names[o.model]
        out.append(f"{oid}:{M.adds(model_points(models[oid]), o.pose, gt[oid].pose) / ds.model_info(oid).diameter:.3f}")
    print(f"{label}: ADD-S/d " + " ".join(out))
