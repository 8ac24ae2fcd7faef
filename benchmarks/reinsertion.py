"""A re-insertion step from a search's first answer, priced with the tree's own edges (an
experiment, not part of the estimator; BENCHMARKS.md "No pre-render cut at 10 s"):

    python benchmarks/reinsertion.py DATASET SCENE BUDGET [--real ../shared/real]   # e.g. ycbv 2 30

The frame's first image is set up with the defaults, searched with ``max_expansions`` BUDGET and
no time limit; then each object of the answer is taken out in turn and its model's three
cheapest successors are tried at each place of the other objects' order, every path priced from
the root edge by edge (successors and lazy evaluations of the tree, so a path the tree prunes
costs inf). Prints every improvement, the final scene and ADD-S / diameter per object of both.
"""

import argparse
import math
import pathlib
import time

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.estimator import objects_of, search
from perch_jax.estimation.problem import set_up
from perch_jax.estimation.tree import SceneTree, State

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("dataset")
p.add_argument("scene", type=int)
p.add_argument("budget", type=int)
p.add_argument("--real", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "real"))
a = p.parse_args()
sub, scene, B = a.dataset, a.scene, a.budget
ds = BopDataset(pathlib.Path(a.real) / sub)
i = ds.image_ids(scene)[0]
gts = ds.ground_truth(scene, i)
gt = {g.obj_id: g for g in gts}
ids = [g.obj_id for g in gts]  # a repeated id: replicates
models = {o: ds.load_model(o) for o in gt}
cfg = EstimatorConfig(time_limit=None, max_expansions=B)
tree = SceneTree(set_up(ds.observation(scene, i), [models[o] for o in ids], cfg))
res, _ = search(tree, cfg.alpha, None, B)
if res.goal is None:
    raise SystemExit(f"no complete scene in {B} expansions: nothing to re-insert into")
gids = list(res.goal.gids)
print("first answer", round(res.cost, 4), gids, [tree.gid_of[g] for g in gids])


children: dict = {}  # state key -> {gid: (grid cost, lazy, child)}: each state expanded once


def children_of(s):
    if s.key not in children:
        succ = tree.successors(s)
        children[s.key] = {ch.gids[-1]: (c, lz, ch) for ch, c, lz in zip(succ.states, succ.costs, succ.lazy)}
    return children[s.key]


def edge(s, g):
    """cost of adding gid g to state s (None if pruned); lazy edges evaluated (memoised by the tree)."""
    got = children_of(s).get(g)
    if got is None:
        return None
    c, lz, ch = got
    return tree.evaluate(s, ch) if lz else c


def path_cost(seq):
    s, tot = State(()), 0.0
    for g in seq:
        c = edge(s, g)
        if c is None:
            return math.inf
        tot += c
        s = State(s.gids + (g,))
    return tot


t0 = time.perf_counter()
best, best_seq = res.cost, gids
for j in range(len(gids)):
    name = tree.gid_of[gids[j]][0]
    rest = gids[:j] + gids[j + 1 :]
    for place in range(len(rest) + 1):
        kids = children_of(State(tuple(rest[:place])))
        for g in sorted((g for g in kids if tree.gid_of[g][0] == name), key=lambda g: kids[g][0])[:3]:
            seq = rest[:place] + [g] + rest[place:]
            c = path_cost(seq)
            if c < best - 1e-9:
                best, best_seq = c, seq
                print(f"  better {c:.4f} moving {name} to place {place} [{time.perf_counter() - t0:.1f} s]", flush=True)
print("after re-insertion", round(best, 4), [tree.gid_of[g] for g in best_seq], f"{time.perf_counter() - t0:.1f} s")
names = {m.name: o for o, m in models.items()}
for label, seq in (("first", gids), ("re-inserted", best_seq)):
    out = []
    for o in objects_of(tree, seq):
        oid = names[o.model]
        out.append(f"{oid}:{M.adds(model_points(models[oid]), o.pose, gt[oid].pose) / ds.model_info(oid).diameter:.3f}")
    print(label, " ".join(out))
