"""Host-to-device transfers, row joins and row gathers that compile no XLA program.

Under JAX 0.10 ``jnp.asarray(numpy_array)`` runs a jitted identity (``stage``), and
``jnp.concatenate``, ``jnp.broadcast_to`` and fancy indexing of a device array each run a jitted
program: traced, lowered and compiled (or read from the persistent cache) once per process and
distinct shapes. On this project's 2-core CPU machine that is about 15 ms per new shape for
``jnp.asarray`` and 60-120 ms for ``jnp.concatenate`` (``benchmarks/cold_programs.py``), and one
estimate meets hundreds of shapes (candidate sets and cost-kernel calls of every size): a cold
process paid it in every ``perch-jax estimate``. ``jax.device_put`` of a host array compiles
nothing. On the CPU backend device arrays are host memory, so rows are joined and gathered by
numpy there (views of the device buffers, one copy; faster than the jitted concatenation even
once it is compiled); on an accelerator they stay on it (jnp).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["join_rows", "take_rows", "to_device"]


def to_device(x, dtype=None) -> jax.Array:
    """``x`` (a host array or anything numpy takes) as a device array; a device array of the
    right dtype is returned as it is."""
    if isinstance(x, jax.Array) and (dtype is None or x.dtype == np.dtype(dtype)):
        return x
    return jax.device_put(np.asarray(x, dtype))


@functools.cache
def _on_host() -> bool:
    return jax.default_backend() == "cpu"


def _view(a) -> np.ndarray:
    """A host view of a CPU device array (DLPack: no copy, and none cached on the array, as
    ``np.asarray`` would keep one), or ``a`` as numpy."""
    return np.from_dlpack(a) if isinstance(a, jax.Array) else np.asarray(a)


def join_rows(arrays, rows: int | None = None) -> jax.Array:
    """Device arrays (n_i, ...) of one trailing shape joined along axis 0 and padded to ``rows``
    (>= their sum; None: the sum) with copies of the first row: (rows, ...)."""
    arrays = list(arrays)
    total = sum(int(a.shape[0]) for a in arrays)
    rows = total if rows is None else int(rows)
    if rows < total:
        raise ValueError(f"rows {rows} < the {total} rows joined")
    if len(arrays) == 1 and rows == total:
        return to_device(arrays[0])
    if _on_host():
        parts = [_view(a) for a in arrays]
        if rows > total:
            parts.append(np.repeat(parts[0][:1], rows - total, 0))
        return jax.device_put(np.concatenate(parts))
    out = arrays[0] if len(arrays) == 1 else jnp.concatenate(arrays)
    if rows > total:
        out = jnp.concatenate([out, jnp.broadcast_to(out[:1], (rows - total, *out.shape[1:]))])
    return out


def take_rows(a, idx) -> jax.Array:
    """Rows ``idx`` ((B,) host integers) of a device array ``a`` (N, ...): (B, ...)."""
    idx = np.asarray(idx, np.int64)
    if _on_host():
        return jax.device_put(_view(a)[idx])
    return jnp.asarray(a)[jax.device_put(idx.astype(np.int32))]
