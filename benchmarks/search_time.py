"""The scene-tree search's own time at a fixed expansion budget, per frame, for a side by side of
two checkouts (the search's answer at a budget does not depend on the machine's speed):

    PYTHONPATH=<checkout> python benchmarks/search_time.py [--real ../shared/real] [--expansions 60]
        [--repeats 3] [--json out.json]

Each frame of the real frames (``--real``, BOP layout; LM-O and YCB-Video) is estimated
``--repeats`` times in one process with the default method, no time limit and
``max_expansions`` set. The first run compiles; the search time reported is the best of the
others (seconds of the whole estimate minus its set-up: the searches at ``cfg.alpha`` and the
results' scoring). Also printed, of the last run: cost, expansions, successors generated and a
digest of the poses, which must be the same for the two checkouts when their searches are meant
to be the same.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys

import numpy as np

from perch_jax.data.bop import BopDataset
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.dataset import estimate_image


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--real", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "real"))
    p.add_argument("--expansions", type=int, default=60)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json")
    a = p.parse_args()
    if a.repeats < 2:
        p.error("--repeats must be at least 2 (the first run compiles)")
    root = pathlib.Path(a.real)
    if not root.is_dir():
        print(f"no real frames at {root}; nothing to do", file=sys.stderr)
        return 0
    out = []
    for sub in sorted(d for d in root.iterdir() if (d / "models").is_dir()):
        ds = BopDataset(sub)
        for s in ds.scene_ids():
            for i in ds.image_ids(s):
                ids = [g.obj_id for g in ds.ground_truth(s, i)]
                cfg = EstimatorConfig(time_limit=None, max_expansions=a.expansions)
                times = []
                for _ in range(a.repeats):
                    res, ests, _ = estimate_image(ds, s, i, ids, cfg)
                    times.append(res.stats["seconds"] - res.stats["setup_seconds"])
                poses = np.round(np.stack([e.pose for e in ests]), 4) if ests else np.zeros(0)  # the last run's
                row = {
                    "frame": f"{sub.name} {s}/{i}",
                    "cost": round(res.cost, 6),
                    "expanded": res.stats["expanded"],
                    "generated": res.stats["generated"],
                    "poses_md5": hashlib.md5(poses.tobytes()).hexdigest()[:12],
                    "search_s_best": round(min(times[1:]), 3),
                    "search_s_all": [round(t, 3) for t in times],
                }
                out.append(row)
                print(json.dumps(row), flush=True)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
