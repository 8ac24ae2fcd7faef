"""``perch-jax synth``: write a synthetic tabletop benchmark in BOP format."""

from __future__ import annotations

import numpy as np

from perch_jax.cli.output import parse_floats, say
from perch_jax.errors import InputError


def add_parser(sub) -> None:
    s = sub.add_parser("synth", help="write a synthetic tabletop benchmark in BOP format")
    s.add_argument("--out", required=True, help="output dataset folder")
    s.add_argument("--scenes", type=int, default=30)
    s.add_argument("--objects", default="3-5", help="modelled objects per scene, N or MIN-MAX (default 3-5)")
    s.add_argument("--clutter", default="0-3", help="unmodelled clutter objects per scene, N or MIN-MAX (default 0-3)")
    s.add_argument("--sensor", "--noise", dest="noise", default="kinect", help="sensor noise model: kinect, realsense or none")
    s.add_argument("--elevation", default="15-40", help="camera elevation above the table, degrees, MIN-MAX (up to 90: straight down)")
    s.add_argument("--resolution", default="640x480", help="image size WIDTHxHEIGHT (default 640x480; e.g. 1280x720)")
    s.add_argument("--distance", default="0.6-1.0", help="camera distance to the objects, m, MIN-MAX (default 0.6-1.0)")
    s.add_argument(
        "--depth-bias",
        type=float,
        default=0.0,
        help="systematic depth error, mm at 1 m: surfaces appear 0.5-1x this far behind (default 0)",
    )
    s.add_argument("--roll", type=float, default=8.0, help="camera roll, degrees: drawn from [-ROLL, ROLL] (up to 180)")
    s.add_argument("--rest-jitter", default="0,0", help="LIFT_MM,TILT_DEG: objects sit up to this far off the table plane (default 0,0)")
    s.add_argument("--models", default="auto", help="ycbv, demo, auto (ycbv when present) or a folder of meshes")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--scene", default="table", choices=["table", "stacked"],
        help="table: objects at rest on the table; stacked: about half dropped onto others in free 6-DoF poses",
    )  # fmt: skip
    s.set_defaults(fn=run)


def _bounded(v: float, field: str, lo: float, hi: float) -> float:
    if not lo <= v <= hi:
        raise InputError(field, f"must be between {lo:g} and {hi:g}, got {v:g}")
    return v


def _range(text: str, field: str, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split("-")) if "-" in text else (float(text),) * 2
    except ValueError:
        raise InputError(field, f"expected MIN-MAX or one number, got {text!r}") from None
    if not (lo <= a <= b <= hi):
        raise InputError(field, f"expected {lo:g} <= MIN <= MAX <= {hi:g}, got {text!r}")
    return a, b


def run(args) -> int:
    from perch_jax.data.synth import SynthConfig, generate

    lift, tilt = parse_floats(args.rest_jitter, 2, "rest_jitter")
    if lift < 0 or tilt < 0:
        raise InputError("rest_jitter", "lift and tilt must be >= 0")

    try:
        width, height = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        raise InputError("resolution", f"expected WIDTHxHEIGHT such as 1280x720, got {args.resolution!r}") from None
    cfg = SynthConfig(
        width=width,
        height=height,
        distance=_range(args.distance, "distance", 0.3, 3.0),
        depth_bias_mm=args.depth_bias,
        scenes=args.scenes,
        objects=tuple(int(x) for x in args.objects.split("-")) if "-" in args.objects else (int(args.objects),) * 2,
        clutter=tuple(int(x) for x in args.clutter.split("-")) if "-" in args.clutter else (int(args.clutter),) * 2,
        sensor=args.noise,
        elevation_deg=_range(args.elevation, "elevation", 0.0, 90.0),
        roll_deg=_bounded(args.roll, "roll", 0.0, 180.0),
        rest_lift_mm=lift,
        rest_tilt_deg=tilt,
        seed=args.seed,
        models=args.models,
        scene=args.scene,
    )
    man = generate(args.out, cfg, progress=say)
    vf = np.concatenate([s["visib_fract"] for s in man["scenes"]])
    print(
        f"wrote {len(man['scenes'])} scenes to {args.out}: {len(vf)} objects, "
        f"{np.mean(vf < 0.5) * 100:.0f}% less than half visible, median visible fraction {np.median(vf):.2f} [{man['seconds']} s]"
    )
    return 0
