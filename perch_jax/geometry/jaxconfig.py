"""Process-wide JAX settings perch-jax relies on (applied once, on first use of the scorer or of
``render.render_full``)."""

from __future__ import annotations

import os
import pathlib

_done = False


def cache_dir() -> pathlib.Path:
    """perch-jax's cache (model preprocessing, compiled programs): ``$PERCH_JAX_CACHE``, else
    ``~/.cache/perch-jax``."""
    return pathlib.Path(os.environ.get("PERCH_JAX_CACHE", pathlib.Path.home() / ".cache" / "perch-jax"))


def configure() -> None:
    """Enable the persistent compilation cache (``$PERCH_JAX_CACHE/xla``) unless disabled.

    Compiled XLA programs are then reused across processes: a second run of a CLI command or of
    the tests does not compile again. Set ``PERCH_JAX_XLA_CACHE=0`` to leave JAX's settings alone.
    """
    global _done
    if _done:
        return
    _done = True
    if os.environ.get("PERCH_JAX_XLA_CACHE", "1") == "0":
        return
    import jax

    path = cache_dir() / "xla"
    try:
        path.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.05)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except (OSError, AttributeError):
        pass
