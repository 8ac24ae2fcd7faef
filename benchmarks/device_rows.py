"""The cost kernel (cost.edge_counts) over B candidates: one device call of B rows against calls of
--cut rows (512) each, on the default backend: what perch_jax.scoring.device.Device's
``max_rows`` (2,048) trades on this machine.

    python benchmarks/device_rows.py [--rows 1024,2048] [--cut 512] [--repeats 5]

Random inputs of the kernel's shapes (a 640x480 scene, 60 % of each ROI drawn); each shape is
run once first (trace, lower, compile: the "first call" column), then ``--repeats`` times; the
best time is reported. Both ways compute the same counts (tests/scoring/test_device.py).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from perch_jax.scoring import cost as C

H, W, PAD = 480, 640, 6
SHAPES = [((32, 32), (2, 2)), ((48, 48), (1, 1)), ((64, 64), (2, 2)), ((96, 80), (2, 3))]


def inputs(rng, B, roi):
    h, w = roi
    drawn = rng.random((B, h, w)) < 0.6
    depth = np.where(drawn, 0.8 + 0.1 * rng.random((B, h, w)), np.inf).astype(np.float32)
    origins = rng.integers(0, [H - h, W - w], (B, 2)).astype(np.int32)
    rows = (jnp.asarray(depth), jnp.asarray(origins), jnp.asarray(np.tile(np.eye(4, dtype=np.float32), (B, 1, 1))))
    return rows + (jnp.zeros(B, jnp.int32), jnp.zeros(B, jnp.int32))


def best(f, repeats: int) -> float:
    """The least of ``repeats`` wall times of f() (s)."""
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--rows", default="1024,2048")
    p.add_argument("--cut", type=int, default=512)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    HP, WP = H + 2 * PAD, W + 2 * PAD
    scene = {"points": jnp.asarray((0.8 + 0.1 * rng.random((1, 3, HP, WP))).astype(np.float32)), "valid": jnp.ones((1, HP, WP), bool)}
    parent = {"depth": jnp.full((1, HP, WP), jnp.inf), "residual": jnp.zeros((1, HP, WP), bool)}
    bank = {"sdf": jnp.zeros(1000), "table": jnp.array([[0, 10, 10, 10, 0, 0, 0, 0.01]], jnp.float32)}
    params = jnp.array([[0.01, 0.01, 1, 600, 600, 320, 240]], jnp.float32)
    print(f"backend {jax.default_backend()}, {jax.devices()[0].device_kind}")
    print(f"| rows | ROI | radius | first call, one call (s) | one call (ms) | calls of {a.cut} (ms) | ratio |")
    print("|---|---|---|---|---|---|---|")
    for B in [int(x) for x in a.rows.split(",")]:
        for roi, radius in SHAPES:

            def run(*x, roi=roi, radius=radius):
                return C.edge_counts(*x, scene, parent, bank, params, roi=roi, radius=radius, pad=PAD).block_until_ready()

            x = inputs(rng, B, roi)
            parts = [tuple(v[s : s + a.cut] for v in x) for s in range(0, B, a.cut)]
            jax.block_until_ready(parts)
            t = time.perf_counter()
            whole = run(*x)
            first = time.perf_counter() - t
            split = np.concatenate([np.asarray(run(*q)) for q in parts])
            assert np.array_equal(np.asarray(whole), split)

            one = best(lambda x=x: run(*x), a.repeats)
            cut = best(lambda parts=parts: [run(*q) for q in parts], a.repeats)
            print(f"| {B} | {roi[0]}x{roi[1]} | {radius} | {first:.2f} | {one * 1e3:.0f} | {cut * 1e3:.0f} | {cut / one:.2f} |", flush=True)


if __name__ == "__main__":
    main()
