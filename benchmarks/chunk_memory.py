"""Scorer throughput and peak RSS for a given chunk size (one fresh process per measurement).

    python benchmarks/chunk_memory.py CHUNK SCORING_WIDTH     # e.g. 512 320

Four YCB-V models (or the demo objects), batches of 1024 poses per model, one warm-up pass.
"""

import sys
import time

import numpy as np

import perch_jax.geometry.render as R

chunk, width = int(sys.argv[1]), int(sys.argv[2])
R.BATCH_BUCKETS = tuple(b for b in (16, 64, 256, 512, 1024) if b <= chunk)
R.MAX_BATCH = chunk

from perch_jax.scoring import bench  # noqa: E402
from perch_jax.scoring.scorer import Scorer, ScoreRequest  # noqa: E402

rng = np.random.default_rng(0)
models, _ = bench.load_bench_models(4)
obs, T_ct = bench.bench_scene(models, rng)
scorer = Scorer()
for m in models:
    scorer.add_model(m)
h = scorer.add_scene(obs, scoring_width=width)
hyps = [bench.hypotheses(m, T_ct, 1024, rng) for m in models]
for m, P in zip(models, hyps):
    scorer.score(ScoreRequest(h, m.name, P))
t = time.perf_counter()
for m, P in zip(models, hyps):
    scorer.score(ScoreRequest(h, m.name, P))
dt = time.perf_counter() - t
print(f"chunk {chunk} width {width}: {4 * 1024 / dt:.0f} hyp/s, peak RSS {bench.peak_rss_mb():.0f} MB")
