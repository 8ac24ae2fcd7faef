"""The ``perch-jax`` command line: one module per command, each with ``add_parser(sub)`` and ``run(args)``.

``main`` parses and dispatches; ``output`` holds the shared printing, parsing and depth-PNG
helpers. The commands may import every other part of the package; nothing outside ``cli/``
imports it.
"""

from perch_jax.cli.main import main

__all__ = ["main"]
