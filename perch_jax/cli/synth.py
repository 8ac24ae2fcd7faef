"""``perch-jax synth``: write a synthetic tabletop benchmark in BOP format."""

from __future__ import annotations

import numpy as np

from perch_jax.cli.output import say


def add_parser(sub) -> None:
    s = sub.add_parser("synth", help="write a synthetic tabletop benchmark in BOP format")
    s.add_argument("--out", required=True, help="output dataset folder")
    s.add_argument("--scenes", type=int, default=30)
    s.add_argument("--objects", default="3-5", help="modelled objects per scene, N or MIN-MAX (default 3-5)")
    s.add_argument("--clutter", default="0-3", help="unmodelled clutter objects per scene, N or MIN-MAX (default 0-3)")
    s.add_argument("--noise", default="kinect", help="sensor noise: kinect, realsense or none")
    s.add_argument("--models", default="auto", help="ycbv, demo, auto (ycbv when present) or a folder of meshes")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.data.synth import SynthConfig, generate

    cfg = SynthConfig(
        scenes=args.scenes,
        objects=tuple(int(x) for x in args.objects.split("-")) if "-" in args.objects else (int(args.objects),) * 2,
        clutter=tuple(int(x) for x in args.clutter.split("-")) if "-" in args.clutter else (int(args.clutter),) * 2,
        sensor=args.noise,
        seed=args.seed,
        models=args.models,
    )
    man = generate(args.out, cfg, progress=say)
    vf = np.concatenate([s["visib_fract"] for s in man["scenes"]])
    print(
        f"wrote {len(man['scenes'])} scenes to {args.out}: {len(vf)} objects, "
        f"{np.mean(vf < 0.5) * 100:.0f}% less than half visible, median visible fraction {np.median(vf):.2f} [{man['seconds']} s]"
    )
    return 0
