"""``perch-jax estimate``: estimate object poses in one image of a BOP dataset and write BOP results."""

from __future__ import annotations

import json
import pathlib

import numpy as np

from perch_jax.cli.output import parse_floats, parse_ids, say
from perch_jax.errors import InputError
from perch_jax.estimation.config import EDGE_SEARCHES, METHODS, SEARCH_VARIANTS


def add_parser(sub) -> None:
    x = sub.add_parser("estimate", help="estimate object poses in one image of a BOP dataset")
    x.add_argument("--bop", required=True, help="BOP dataset folder")
    x.add_argument("--scene-id", type=int, required=True)
    x.add_argument("--im-id", type=int, required=True)
    x.add_argument("--obj-ids", help="comma-separated object ids (repeat an id for replicates); default: the ground truth's")
    x.add_argument("--mask", help="PNG: non-zero pixels form the workspace")
    x.add_argument(
        "--up",
        help="X,Y,Z: roughly where 'up' is in the camera frame, e.g. 0,-1,0 for image-up, --up=-X,.. when it starts with a minus (default: found from the frame)",
    )
    x.add_argument("--camera-from-table", help="JSON file: the 4x4 camera-from-table transform (m, +z up); skips table finding")
    x.add_argument(
        "--correspondences",
        help="ransac-tree: JSON file, a list of {model (obj id or name), model_points, scene_points (camera frame, m) or pixels (column, row)}; default: geometric matches",
    )
    x.add_argument(
        "--candidates", help="ransac-tree: JSON file, {model (obj id or name): [4x4 camera-from-model poses, m]} from any learner"
    )
    add_search_options(x)
    x.add_argument("--out", required=True, help="results CSV (BOP format)")
    where = x.add_mutually_exclusive_group()
    where.add_argument("--server", help="URL of a perch-jax service: estimate there (models and the frame are uploaded)")
    where.add_argument(
        "--remote-scorer",
        metavar="URL",
        help="URL of a perch-jax service: search here, score there (a scorer session; the models are uploaded)",
    )
    x.set_defaults(fn=run)


def add_search_options(x) -> None:
    """The estimator's options, shared by ``estimate`` and ``submit``."""
    x.add_argument("--clutter", type=float, help="C-PERCH clutter penalty alpha (implies --method cperch for perch)")
    x.add_argument("--w", type=float, default=None, help="suboptimality bound of the first search (default 10, every method)")
    x.add_argument(
        "--time-limit", type=float, default=30.0, help="seconds (default 30): the search stops at it; a long set-up can outlast it"
    )
    x.add_argument(
        "--max-expansions", type=int, help="a budget of search expansions: reproducible on any machine when the time limit is not reached"
    )
    x.add_argument("--method", default="cperch", choices=list(METHODS))
    x.add_argument(
        "--search-variant", default="focal", choices=list(SEARCH_VARIANTS),
        help="the tree search's Improved MHA* variant: focal (default), unconstrained (dives to complete scenes early), plus",
    )  # fmt: skip
    x.add_argument("--detections", help="JSON list of {label, box: [x0, y0, x1, y1], confidence} for d2p")
    x.add_argument("--grid-step", type=float, default=0.04, help="x-y discretisation in metres (default 0.04)")
    x.add_argument("--yaw-step", type=float, default=22.5, help="yaw discretisation in degrees (default 22.5)")
    x.add_argument("--ransac-batch", type=int, default=10, help="ransac-tree: candidates added per object and episode (default 10)")
    x.add_argument("--seed", type=int, default=0, help="ransac-tree: seed of the random draws (default 0)")
    x.add_argument(
        "--edge-search", default="mha", choices=list(EDGE_SEARCHES),
        help="ransac-tree: each episode's search: mha (Focal-MHA*, every edge scored; default), aee (ESP* + AEE*: edges scored in context only where needed), lazy-wa",
    )  # fmt: skip
    x.add_argument(
        "--geometric-poses", action="store_true",
        help="ransac-tree with PPF matches: each object's second batch is PPF's distinct voted poses (off by default; see BENCHMARKS.md)",
    )  # fmt: skip
    x.add_argument(
        "--geometric-edge-support", type=float, default=0.4,
        help="with --geometric-poses: keep a PPF pose only if at least this share of the pixels around its silhouette see the scene fall away (default 0.4; 0: off)",
    )  # fmt: skip
    x.add_argument(
        "--grid-candidates", type=int, default=None, metavar="N",
        help="ransac-tree: also give each object the grid set-up's N cheapest hypotheses and N best-fitting as candidates (0: off; default: 10 with the geometric matches, 0 with --correspondences)",
    )  # fmt: skip
    x.add_argument(
        "--collisions", action="store_true",
        help="ransac-tree: prune placements whose solid reaches into a placed object's, as C-PERCH does (off by default; see BENCHMARKS.md)",
    )  # fmt: skip
    x.add_argument(
        "--no-reorder", action="store_true",
        help="grid methods: no re-ordering moves (by default a depth-first scene, then each cheaper one, is improved by moving one object at a time in the order; README)",
    )  # fmt: skip


def config_of(args):
    """The EstimatorConfig of the search options."""
    from perch_jax.estimation.config import EstimatorConfig

    detections = _detections(args.detections) if args.detections else None
    cfg = EstimatorConfig(
        method=args.method, w=args.w, time_limit=args.time_limit, max_expansions=args.max_expansions, alpha=args.clutter if args.clutter is not None else 0.5,
        detections=detections, grid_step=args.grid_step, yaw_step_deg=args.yaw_step, ransac_batch=args.ransac_batch, seed=args.seed,
        edge_search=args.edge_search, search_variant=args.search_variant, geometric_poses=args.geometric_poses, geometric_edge_support=args.geometric_edge_support,
        grid_candidates=args.grid_candidates, ransac_collisions=args.collisions, reorder=not args.no_reorder,
    )  # fmt: skip
    if args.clutter is not None and args.method == "perch":
        cfg.method = "cperch"
    return cfg


def _mask(path: str) -> np.ndarray:
    from PIL import Image

    p = pathlib.Path(path)
    if not p.exists():
        raise InputError("mask", f"no such file: {p}")
    mask = np.asarray(Image.open(p)) > 0
    return mask.any(-1) if mask.ndim == 3 else mask


def _json_file(path: str, field: str):
    """The JSON in file ``path``, or InputError naming ``field``."""
    p = pathlib.Path(path)
    if not p.exists():
        raise InputError(field, f"no such file: {p}")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise InputError(field, f"{p} is not valid JSON: {e}") from None


def _detections(path: str) -> list:
    detections = _json_file(path, "detections")
    if not isinstance(detections, list) or not all(isinstance(d, dict) and {"label", "box"} <= set(d) for d in detections):
        raise InputError("detections", "expected a JSON list of {label, box: [x0, y0, x1, y1], confidence}")
    return detections


def _ransac_inputs(args, ds) -> dict:
    """The --correspondences and --candidates files, models named by BOP obj id or model name."""
    from perch_jax.estimation.correspondences import from_json, read_candidates

    def name(m):
        return f"obj_{int(m):06d}" if isinstance(m, int) or str(m).isdigit() else str(m)

    out = {}
    if args.correspondences:
        items = _json_file(args.correspondences, "correspondences")
        if isinstance(items, list):
            items = [dict(d, model=name(d["model"])) if isinstance(d, dict) and "model" in d else d for d in items]
        obs = ds.observation(args.scene_id, args.im_id)
        out["correspondences"] = from_json(items, obs.depth, obs.camera)
    if args.candidates:
        d = _json_file(args.candidates, "candidates")
        out["candidates"] = read_candidates({name(k): v for k, v in d.items()} if isinstance(d, dict) else d)
    return out


def run(args) -> int:
    from perch_jax.data.bop import BopDataset, write_results
    from perch_jax.estimation.dataset import estimate_image

    ds = BopDataset(args.bop)
    ds.scene_dir(args.scene_id)
    if args.im_id not in ds.image_ids(args.scene_id):
        raise InputError("im_id", f"image {args.im_id} is not in scene {args.scene_id}")
    obj_ids = parse_ids(args.obj_ids, "obj_ids") if args.obj_ids else [g.obj_id for g in ds.ground_truth(args.scene_id, args.im_id)]
    mask = _mask(args.mask) if args.mask else None
    cfg = config_of(args)
    table = {}
    if args.camera_from_table:
        table["camera_from_table"] = _json_file(args.camera_from_table, "camera_from_table")
    if args.up:
        table["up"] = parse_floats(args.up, 3, "up")
    if args.correspondences or args.candidates:
        if cfg.method not in ("ransac-tree", "ransac-greedy"):
            raise InputError("correspondences", "--correspondences and --candidates are for --method ransac-tree")
        if args.server:
            raise InputError(
                "correspondences", "--correspondences and --candidates are read here: not with --server (send them in the request)"
            )
        table.update(_ransac_inputs(args, ds))
    if args.server:
        from perch_jax.cli.remote import estimate_remote

        r, ests, dt = estimate_remote(args.server, ds, args.scene_id, args.im_id, obj_ids, cfg, mask=mask, **table)
        objs = [(f"obj_{e.obj_id:06d}", o["x"], o["y"], o["yaw"], o["rest"], o["cost"]) for e, o in zip(ests, r["objects"])]
        status, cost, bound, not_found = r["status"], r["cost"], r["bound"], r["stats"].get("not_found")
    else:
        scorer = None
        if args.remote_scorer:
            from perch_jax.cli.remote import remote_scorer

            scorer = remote_scorer(args.remote_scorer)
        try:
            res, ests, dt = estimate_image(ds, args.scene_id, args.im_id, obj_ids, cfg, mask=mask, progress=say, scorer=scorer, **table)
        finally:
            if scorer is not None:
                scorer.close()
        objs = [(o.model, o.x, o.y, o.yaw, o.rest, o.cost) for o in res.objects]
        status, cost, bound, not_found = res.status, res.cost, res.bound, res.stats.get("not_found")
    write_results(args.out, ests)
    for name, x, y, yaw, rest, c in objs:
        say(f"{name}: x {x:+.3f} y {y:+.3f} m, yaw {np.degrees(yaw):+6.1f} deg, rest {rest}, cost {float('inf') if c is None else c:.3f}")
    if not_found:
        say(f"not found: {', '.join(not_found)}")
    cost, bound = (float("inf") if v is None else v for v in (cost, bound))  # the service's JSON: null for inf
    print(f"{args.out}: {len(ests)} estimates, status {status}, cost {cost:.4f}, bound {bound:.3g}, {dt:.1f} s")
    return 0
