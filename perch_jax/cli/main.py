"""``perch-jax``: the parser and the dispatch.

Every command exits 0 on success, 2 with a one-line ``error: <field>: <message>`` on bad input,
and 1 on an unexpected failure.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from perch_jax.errors import PerchError

# command modules, in the order of ``perch-jax --help``
COMMANDS = ("render", "bench", "demo", "synth", "evaluate", "estimate", "model", "serve", "submit", "job")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="perch-jax", description="Multi-object pose estimation by deliberative perception (PERCH).")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress and warnings")
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"perch_jax.cli.{name}").add_parser(sub)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.fn(args) or 0)
    except PerchError as e:  # InputError included: bad input names its field
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # the commands over the service: its answers and an unreachable server
        kind = type(e).__module__.split(".")[0]
        if kind == "perch_jax_client":  # ServiceError: a 4xx names the field, as a local error does
            print(f"error: {e.field + ': ' if e.field else ''}{e.message} (HTTP {e.status})", file=sys.stderr)
            return 2 if 400 <= e.status < 500 else 1
        if kind == "httpx":
            print(f"error: server: {e}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
