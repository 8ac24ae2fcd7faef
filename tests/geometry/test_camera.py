"""Camera intrinsics: bad values are refused naming the field."""

from __future__ import annotations

import pytest

from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera


@pytest.mark.parametrize(
    "args, field, message",
    [
        ((0, 500, 320, 240, 640, 480), "intrinsics.fx", "positive"),
        ((float("nan"), 500, 320, 240, 640, 480), "intrinsics.fx", "finite"),
        ((500, 500, 900, 240, 640, 480), "intrinsics.cx", "outside"),
        ((500, 500, 320, 240, 0, 480), "intrinsics.width", "between"),
        ((500, 500, 320, 240, 640.5, 480), "intrinsics.width", "integer"),
        ((500, 1500, 320, 240, 640, 480), "intrinsics.fy", "square"),
        ((10, 10, 320, 240, 640, 480), "intrinsics.fx", "170 degrees"),
    ],
)
def test_camera_errors(args, field, message):
    with pytest.raises(InputError) as e:
        Camera(*args)
    assert e.value.field == field and message in e.value.message
