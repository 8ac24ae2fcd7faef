"""``perch-jax serve``: the HTTP service (server/, FastAPI) under uvicorn."""

from __future__ import annotations

import os


def add_parser(sub) -> None:
    x = sub.add_parser("serve", help="run the HTTP service (FastAPI under uvicorn)")
    x.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)")
    x.add_argument("--port", type=int, default=8000)
    x.add_argument("--data-dir", help="models and the job store (default $PERCH_DATA_DIR, else ./perch-data)")
    x.set_defaults(fn=run)


def run(args) -> int:
    import uvicorn

    if args.data_dir:
        os.environ["PERCH_DATA_DIR"] = args.data_dir
    # by name: the CLI does not import the server package (tests/test_layout.py)
    uvicorn.run("server.app:create_app", factory=True, host=args.host, port=args.port, log_level="info")
    return 0
