"""``perch-jax submit``: a BOP folder's frames as a durable job on a perch-jax service."""

from __future__ import annotations

import pathlib
import sys

from perch_jax.cli.estimate import add_search_options, config_of
from perch_jax.cli.output import parse_ids, say


def add_parser(sub) -> None:
    x = sub.add_parser("submit", help="estimate every image of a BOP folder as a job on a perch-jax service")
    x.add_argument("--server", required=True, help="URL of the service")
    x.add_argument("--bop", required=True, help="BOP dataset folder here: its models and frames are uploaded")
    x.add_argument("--scene-ids", help="comma-separated scene ids (default: all)")
    x.add_argument("--obj-ids", help="comma-separated object ids for every image (default: each image's ground truth's)")
    add_search_options(x)
    x.add_argument("--detach", action="store_true", help="print the job id and return; `perch-jax job wait ID` later")
    x.add_argument("--out", help="results CSV (BOP format), written when the job ends (needed without --detach)")
    x.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.cli.remote import client, frame_of, options, upload_models
    from perch_jax.data.bop import BopDataset
    from perch_jax.errors import InputError

    if not args.detach and not args.out:
        raise InputError("out", "give --out (the results CSV), or --detach")
    ds = BopDataset(args.bop)
    scenes = parse_ids(args.scene_ids, "scene_ids") if args.scene_ids else ds.scene_ids()
    fixed = parse_ids(args.obj_ids, "obj_ids") if args.obj_ids else None
    cfg = config_of(args)
    with client(args.server) as c:
        todo = [(s, i, fixed or [g.obj_id for g in ds.ground_truth(s, i)]) for s in scenes for i in ds.image_ids(s)]
        ids = upload_models(c, ds, [o for _, _, objs in todo for o in objs])
        frames = [
            {"frame": frame_of(c, ds, s, i), "objects": [ids[o] for o in objs], "scene_id": s, "im_id": i, "obj_ids": objs}
            for s, i, objs in todo
        ]  # fmt: skip
        job = c.submit_job(frames=frames, config=options(cfg))
        print(job["id"])
        if args.detach:
            return 0
        return wait_and_write(c, job["id"], args.out)


def wait_and_write(c, job_id: str, out: str | None) -> int:
    """Wait for the job with a progress bar on stderr; write its results CSV to ``out``."""

    def bar(j):
        n, k = j["frames"], j["frames_done"]
        fill = int(30 * k / max(n, 1))
        sys.stderr.write(f"\r{job_id} [{'#' * fill}{'.' * (30 - fill)}] {k}/{n} frames, {j['state']}   ")
        sys.stderr.flush()

    j = c.wait_job(job_id, progress=bar)
    sys.stderr.write("\n")
    if out:
        pathlib.Path(out).write_text(c.job_results_csv(job_id))
        say(f"{out}: results of {j['frames_done']} frames ({j['frames_failed']} failed)")
    return 0 if j["state"] == "done" else 1
