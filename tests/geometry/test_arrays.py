"""geometry.arrays: the same rows as numpy's concatenation and indexing, and no jitted program compiled."""

from __future__ import annotations

import logging

import jax
import numpy as np
import pytest

from perch_jax.geometry.arrays import join_rows, take_rows, to_device


class _Compiles(logging.Handler):
    def __init__(self):
        super().__init__()
        self.names = []

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Compiling"):
            self.names.append(msg.split()[1])


@pytest.fixture
def compiles():
    h = _Compiles()
    logger = logging.getLogger("jax")
    logger.addHandler(h)
    with jax.log_compiles(True):
        yield h.names
    logger.removeHandler(h)


def test_join_and_take_match_numpy_and_compile_nothing(compiles):
    rng = np.random.default_rng(3)
    host = [rng.normal(size=(n, 5, 7)).astype(np.float32) for n in (13, 4, 29)]  # shapes no other test uses
    dev = [to_device(a) for a in host]
    joined = join_rows(dev, 50)
    ref = np.concatenate(host + [np.repeat(host[0][:1], 50 - 46, 0)])
    assert isinstance(joined, jax.Array) and joined.shape == (50, 5, 7)
    np.testing.assert_array_equal(np.asarray(joined), ref)
    idx = np.array([45, 0, 17, 17, 3])
    np.testing.assert_array_equal(np.asarray(take_rows(joined, idx)), ref[idx])
    np.testing.assert_array_equal(np.asarray(join_rows(dev[1:2])), host[1])
    assert compiles == []  # the point of the module: no jitted program per shape


def test_to_device_keeps_device_arrays_and_converts_dtypes():
    a = to_device(np.arange(6, dtype=np.int32))
    assert to_device(a) is a
    b = to_device(a, np.float32)
    assert b.dtype == np.float32 and np.array_equal(np.asarray(b), np.arange(6))


def test_join_rows_refuses_fewer_rows_than_given():
    with pytest.raises(ValueError, match="rows 3 < the 4"):
        join_rows([to_device(np.zeros((4, 2), np.float32))], 3)
