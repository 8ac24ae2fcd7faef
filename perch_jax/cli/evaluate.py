"""``perch-jax eval --bop DIR --results CSV [--json] [--plots DIR]``: score estimates against BOP ground truth."""

from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np

from perch_jax.cli.output import depth_png


def add_parser(sub) -> None:
    e = sub.add_parser("eval", help="score a BOP results CSV against a dataset's ground truth")
    e.add_argument("--bop", required=True, help="BOP dataset folder")
    e.add_argument("--results", required=True, help="results CSV (scene_id,im_id,obj_id,score,R,t,time)")
    e.add_argument("--json", action="store_true", help="print one JSON line")
    e.add_argument("--plots", help="write PNG plots (recall curves, observed vs estimated depth) here")
    e.add_argument("--no-vsd", action="store_true", help="skip VSD (it renders every matched pose)")
    e.set_defaults(fn=run)


def plots(summary, matches, bop_dir, results_csv, out_dir) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from perch_jax.data import metrics as M
    from perch_jax.data.bop import BopDataset, read_results
    from perch_jax.geometry.render import render_full

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    # Recall against threshold.
    adds = np.array([m.errors["adds"] if m.matched else np.inf for m in matches])
    ds = BopDataset(bop_dir)
    diam = np.array([ds.model_info(m.obj_id).diameter for m in matches])
    th = np.linspace(0, 0.3, 61)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(th, [(adds < t * diam).mean() for t in th])
    ax[0].axvline(0.1, ls="--", c="gray")
    ax[0].set(xlabel="ADD-S threshold (fraction of diameter)", ylabel="recall", ylim=(0, 1.02), title="ADD-S")
    for r, row in summary.get("grid", {}).items():
        ax[1].plot(M.DYAW_GRID, list(row.values()), marker="o", label=f"dt < {r}")
    ax[1].set(xlabel="yaw threshold (deg)", ylabel="recall", ylim=(0, 1.02), title="table-frame dt x dtheta")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    p = out / "recall.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    written.append(p)
    # Per scene: observed depth beside the reconstruction from the estimates.
    ests = read_results(results_csv)
    for s in ds.scene_ids():
        for i in ds.image_ids(s)[:1]:
            cam, _ = ds.camera(s, i)
            depth = ds.depth(s, i)
            recon = np.full(depth.shape, np.inf)
            for e in (e for e in ests if e.scene_id == s and e.im_id == i):
                d = render_full(ds.load_model(e.obj_id).render.meshlets, e.pose[None], cam)[0]
                recon = np.minimum(recon, np.where(d > 0, d, np.inf))
            recon[~np.isfinite(recon)] = 0
            v = depth[depth > 0]
            lo, hi = (float(np.percentile(v, 1)), float(np.percentile(v, 99))) if v.size else (0, 1)
            a, b = out / f"scene{s:06d}_observed.png", out / f"scene{s:06d}_estimate.png"
            depth_png(depth, a, lo, hi)
            depth_png(recon, b, lo, hi)
            from PIL import Image

            ia, ib = Image.open(a), Image.open(b)
            both = Image.new("RGB", (ia.width * 2 + 8, ia.height))
            both.paste(ia, (0, 0))
            both.paste(ib, (ia.width + 8, 0))
            pp = out / f"scene{s:06d}.png"
            both.save(pp)
            a.unlink()
            b.unlink()
            written.append(pp)
    return written


def run(args) -> int:
    from perch_jax.data.evaluate import evaluate, format_tables

    say = (lambda s: print(s, file=sys.stderr, flush=True)) if args.verbose else None
    summary, matches = evaluate(args.bop, args.results, vsd=not args.no_vsd, progress=say)
    if args.plots:
        written = plots(summary, matches, args.bop, args.results, args.plots)
        summary["plots"] = [str(p) for p in written]
    if args.json:
        print(json.dumps(summary, default=lambda x: None if isinstance(x, float) and math.isnan(x) else x))
    else:
        print(format_tables(summary))
        if args.plots:
            print(f"plots: {len(summary['plots'])} files in {args.plots}")
    return 0
