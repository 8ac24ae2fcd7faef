"""What a cold process pays before it computes: jitted programs per new shape, and a set-up twice.

    python benchmarks/cold_programs.py [--real ../shared/real] [--shapes 30]

1. Per new shape, in this process: ``jnp.asarray`` of a host array (JAX 0.10 runs a jitted
   ``stage`` for it) against ``jax.device_put`` (perch_jax.geometry.arrays.to_device), and
   ``jnp.concatenate`` + ``jnp.broadcast_to`` padding against ``arrays.join_rows``.
2. The C-PERCH set-up (problem.set_up) of the LM-O frame (scene 2, image 3) of ``--real``, twice
   in this process: the first pays the tracing, lowering and compilation (or persistent-cache
   reads) of every jitted program it meets, counted by name from ``jax_log_compiles``; the second
   is the warm figure. Skipped when the frame is absent.
"""

from __future__ import annotations

import argparse
import collections
import logging
import pathlib
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from perch_jax.geometry.arrays import join_rows, to_device
from perch_jax.geometry.jaxconfig import configure


def per_shape(n: int) -> dict:
    """Seconds per new shape of each way (shapes distinct within and across the ways)."""
    out = {}

    def timed(name, f):
        t = time.perf_counter()
        for k in range(n):
            jax.block_until_ready(f(k))
        out[name] = (time.perf_counter() - t) / n

    base = iter(range(1000, 100000, 997))
    timed("jnp.asarray", lambda k, b=next(base): jnp.asarray(np.ones((b + k, 4, 4), np.float32)))
    timed("to_device", lambda k, b=next(base): to_device(np.ones((b + k, 4, 4), np.float32)))
    parts = [to_device(np.ones((512, 16, 16), np.float32)) for _ in range(2)]

    def jnp_join(k):
        d = jnp.concatenate([*parts, jnp.ones((k + 1, 16, 16))])
        return jnp.concatenate([d, jnp.broadcast_to(d[:1], (3, 16, 16))])

    timed("jnp.concatenate", jnp_join)
    timed("join_rows", lambda k: join_rows([*parts, to_device(np.ones((k + 1, 16, 16), np.float32))], 1024 + k + 4))
    return out


def cold_set_up(real: pathlib.Path) -> dict | None:
    from perch_jax.data.bop import BopDataset
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up

    root = real / "lmo"
    if not root.exists():
        return None
    names: collections.Counter = collections.Counter()

    class Count(logging.Handler):
        def emit(self, record):
            m = re.match(r"Compiling (\S+)", record.getMessage())
            if m:
                names[m.group(1)] += 1

    handler = Count()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    jax.config.update("jax_log_compiles", True)
    ds = BopDataset(root)
    ids = [g.obj_id for g in ds.ground_truth(2, 3)]
    models = {o: ds.load_model(o) for o in set(ids)}
    obs = ds.observation(2, 3)
    seconds = []
    for _ in range(2):
        t = time.perf_counter()
        set_up(obs, [models[o] for o in ids], EstimatorConfig())
        seconds.append(time.perf_counter() - t)
        if len(seconds) == 1:
            jax.config.update("jax_log_compiles", False)
    logger.removeHandler(handler)
    return {"cold_s": seconds[0], "warm_s": seconds[1], "programs": sum(names.values()), "by_name": dict(names.most_common())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", type=pathlib.Path, default=pathlib.Path(__file__).resolve().parents[2] / "shared" / "real")
    ap.add_argument("--shapes", type=int, default=30)
    args = ap.parse_args()
    logging.getLogger("jax").setLevel(logging.WARNING)
    configure()
    for name, s in per_shape(args.shapes).items():
        print(f"{name:16s} {1e3 * s:8.2f} ms per new shape")
    res = cold_set_up(args.real)
    if res is None:
        print(f"no LM-O frame under {args.real}: set-up skipped")
    else:
        print(f"LM-O set-up: cold {res['cold_s']:.1f} s, warm {res['warm_s']:.1f} s; {res['programs']} programs in the cold one")
        print("  " + ", ".join(f"{k} {v}" for k, v in res["by_name"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
