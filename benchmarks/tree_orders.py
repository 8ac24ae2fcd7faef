"""Is it the cost or the search? The cheapest scene the tree holds near the truth, by enumeration.

    python benchmarks/tree_orders.py [--real ../shared/real] [--dataset ycbv] [--scene 2] [--im 0]
        [--nearest 2] [--config JSON] [--front-to-back]

The frame's set-up as the estimator runs it (grid methods, defaults unless ``--config``), then
every path through the Monotone Scene Generation Tree that places each ground-truth object at
one of its ``--nearest`` hypotheses nearest the truth (ADD-S / d) or declares it not found, in
every order: each edge scored given its parent as the search scores it (``SceneTree.successors``)
and lazily refined as the search refines it (``SceneTree.evaluate``). A path is missing where the
tree prunes an edge (a collision of solids, hiding placed objects, too little of it shown).
Prints the cheapest path: its cost, and per object the hypothesis and its ADD-S / d (None: not
found). Compare it with the estimator's answer cost: a cheaper answer that is further from the
truth means the cost prefers it; a dearer one means the search did not reach this path.
Orders x choices grow as n! (k + 1)^n: meant for frames of up to 5 objects. ``--front-to-back``
tries one order only (the objects' annotated centres nearest the camera first, the order in which
none hides one placed before it), (k + 1)^n paths: for larger frames such as LM-O's eight.
"""

from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import time

import numpy as np

from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points, nearest_point_errors
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.problem import set_up
from perch_jax.estimation.tree import SceneTree, State


def nearest_hypotheses(tree: SceneTree, ds: BopDataset, gts, models, k: int) -> dict:
    """obj_id -> [(gid, ADD-S / d)] of its k hypotheses nearest the truth (300 model points)."""
    out = {}
    for g in gts:
        m = models[g.obj_id]
        c = tree.cand[m.name]
        pts = model_points(m)
        P = pts[np.linspace(0, len(pts) - 1, min(len(pts), 300)).astype(int)]
        per = nearest_point_errors(P, c["camera"], g.pose) / ds.model_info(g.obj_id).diameter
        out[g.obj_id] = [(c["base"] + int(j), round(float(per[j]), 3)) for j in np.argsort(per, kind="stable")[:k]]
    return out


def cheapest_path(tree: SceneTree, options: dict, orders=None) -> tuple[float, list]:
    """(cost, [(obj_id, gid, ADD-S / d or None)]) of the cheapest path over ``options`` (obj_id ->
    [(gid, adds)]), over ``orders`` (lists of obj_ids; None: every order); (inf, []) if the tree
    prunes every one."""
    children: dict = {}

    def successors(st):
        if st.key not in children:
            sc = tree.successors(st)
            children[st.key] = {ch.gids[-1]: (ch, c) for ch, c in zip(sc.states, sc.costs)}
        return children[st.key]

    best = (np.inf, [])
    for order in orders if orders is not None else itertools.permutations(options):
        for pick in itertools.product(*(options[o] for o in order)):
            st, cost = State(()), 0.0
            for gid, _ in pick:
                got = successors(st).get(gid)
                if got is None:
                    cost = np.inf
                    break
                ch, c0 = got
                cost += c0 if tree.gid_of[gid][1] < 0 else tree.evaluate(st, ch)
                st = ch
            if cost < best[0]:
                best = (cost, [(o, gid, e) for o, (gid, e) in zip(order, pick)])
    return best


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared/real"))
    ap.add_argument("--dataset", default="ycbv")
    ap.add_argument("--scene", type=int, default=2)
    ap.add_argument("--im", type=int, default=0)
    ap.add_argument("--nearest", type=int, default=2)
    ap.add_argument("--config", default="{}", help="EstimatorConfig fields as JSON")
    ap.add_argument("--front-to-back", action="store_true", help="one order: nearest centres first")
    a = ap.parse_args(argv)
    ds = BopDataset(pathlib.Path(a.real) / a.dataset)
    gts = ds.ground_truth(a.scene, a.im)
    models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
    cfg = EstimatorConfig(**({"time_limit": 60.0} | json.loads(a.config)))
    tree = SceneTree(set_up(ds.observation(a.scene, a.im), [models[g.obj_id] for g in gts], cfg))
    near = nearest_hypotheses(tree, ds, gts, models, a.nearest)
    for o, hs in near.items():
        print(f"obj {o}: nearest hypotheses (gid, ADD-S / d) {hs}")
    options = {o: hs + [(tree.null_gid[models[o].name], None)] for o, hs in near.items()}
    orders = [sorted(options, key=lambda o: next(g.pose[2, 3] for g in gts if g.obj_id == o))] if a.front_to_back else None
    t0 = time.perf_counter()
    cost, path = cheapest_path(tree, options, orders)
    print(f"cheapest path: cost {cost:.3f} [{time.perf_counter() - t0:.0f} s]")
    for o, gid, e in path:
        print(f"  obj {o}: " + ("not found" if e is None else f"hypothesis {gid}, {e} d"))


if __name__ == "__main__":
    main()
