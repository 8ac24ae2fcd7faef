"""``perch-jax job {status,wait,cancel,results} ID --server URL``: a job on a perch-jax service."""

from __future__ import annotations

import json
import pathlib


def add_parser(sub) -> None:
    x = sub.add_parser("job", help="status, wait for, cancel or fetch the results of a job on a perch-jax service")
    x.add_argument("action", choices=["status", "wait", "cancel", "results"])
    x.add_argument("job_id")
    x.add_argument("--server", required=True, help="URL of the service")
    x.add_argument("--out", help="results CSV (BOP format) for wait and results (results without it: JSON on stdout)")
    x.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.cli.remote import client
    from perch_jax.cli.submit import wait_and_write

    with client(args.server) as c:
        if args.action == "status":
            j = c.job(args.job_id)
            print(json.dumps({k: v for k, v in j.items() if k != "spec"}))
        elif args.action == "cancel":
            print(c.cancel_job(args.job_id)["state"])
        elif args.action == "wait":
            return wait_and_write(c, args.job_id, args.out)
        elif args.out:
            pathlib.Path(args.out).write_text(c.job_results_csv(args.job_id))
        else:
            print(json.dumps(c.job_results(args.job_id)))
    return 0
