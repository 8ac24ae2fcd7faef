"""``perch-jax model``: load and preprocess a model; print its summary."""

from __future__ import annotations

import json

import numpy as np


def add_parser(sub) -> None:
    m = sub.add_parser("model", help="load and preprocess a model; print its summary")
    m.add_argument("model", help="mesh file")
    m.add_argument("--units", default="auto", choices=["m", "mm", "auto"])
    m.add_argument("--symmetry", default=None, help="none | continuous[:x,y,z] | discrete:n[:x,y,z]")
    m.add_argument("--render-faces", type=int, default=1000, help="render-mesh face target (0: keep the mesh)")
    m.add_argument("--json", action="store_true")
    m.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.geometry.models import load_model

    m = load_model(args.model, units=args.units, symmetry=args.symmetry, render_faces=None if args.render_faces == 0 else args.render_faces)
    s = m.summary()
    s["diameter_m"] = round(m.diameter, 5)
    s["resting_up_axes"] = [np.round(T[:3, :3].T @ [0, 0, 1.0], 3).tolist() for T in m.resting.transforms]
    print(json.dumps(s, indent=None if args.json else 2))
    return 0
