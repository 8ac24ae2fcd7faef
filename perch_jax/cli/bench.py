"""``perch-jax bench``: hypotheses scored per second, side by side with the Open3D+NumPy baseline."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="hypotheses scored per second, side by side with the Open3D+NumPy baseline")
    b.add_argument("--quick", action="store_true", help="a short run (about 3 minutes on 2 cores)")
    b.add_argument("--json", action="store_true", help="print one JSON line (progress goes to stderr)")
    b.add_argument("--resolutions", help="comma-separated WxH scoring resolutions (default 160x120,320x240)")
    b.add_argument("--batches", help="comma-separated batch sizes (default: 64,256,1024,4096 at 160x120 and 64,1024 at 320x240)")
    b.add_argument("--models", type=int, help="use this many models (default 12; quick: 4)")
    b.add_argument("--no-baseline", action="store_true", help="skip the baseline")
    b.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.scoring.bench import run as run_bench

    say = (lambda s: print(s, file=sys.stderr, flush=True)) if args.json else (lambda s: print(s, flush=True))
    res = [tuple(int(v) for v in r.split("x")) for r in args.resolutions.split(",")] if args.resolutions else None
    batches = [int(b) for b in args.batches.split(",")] if args.batches else None
    rep = run_bench(quick=args.quick, resolutions=res, batches=batches, n_models=args.models, baseline=not args.no_baseline, progress=say)
    if args.json:
        print(json.dumps(rep))
    else:
        print(
            f"\n{rep['resolution']} batch {rep['batch']}: {rep['hypotheses_per_s']:.0f} hypotheses/s"
            + (f", baseline {rep['baseline_hypotheses_per_s']:.0f}/s, ratio {rep['ratio']:.2f}" if rep["ratio"] else "")
            + f"; {rep['models']} models ({rep['model_source']}), {rep['faces']:.0f} faces; {rep['device']}, jax {rep['jax_version']};"
            f" peak RSS {rep['peak_rss_mb']:.0f} MB ({rep['peak_rss_with_baseline_mb']:.0f} MB with the baseline); first call {rep['first_call_s']}"
        )
    return 0
