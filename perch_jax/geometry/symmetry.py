"""Rotational symmetry of an object, as declared by the user.

A symmetric object has several poses that look the same, so the search needs fewer yaws and the
metrics must not punish an estimate that differs from the truth by a symmetry.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from perch_jax.errors import InputError

KINDS = ("none", "continuous", "discrete")


@dataclasses.dataclass(frozen=True)
class Symmetry:
    """Rotational symmetry about an axis through the model origin.

    Attributes:
      kind: "none", "continuous" (any rotation about ``axis``: a can, a bowl) or "discrete"
        (rotations by multiples of 2 pi / ``order``: a box has order 2 about its long axis).
      axis: unit axis in the model frame.
      order: n for "discrete" symmetry (n >= 2); ignored otherwise.
    """

    kind: str = "none"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    order: int = 1

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError("symmetry.kind", f"must be one of {KINDS}, got {self.kind!r}")
        a = np.asarray(self.axis, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
            raise InputError("symmetry.axis", f"must be a non-zero 3-vector, got {self.axis!r}")
        object.__setattr__(self, "axis", tuple(float(x) for x in a / np.linalg.norm(a)))
        if self.kind == "discrete":
            if not isinstance(self.order, (int, np.integer)) or self.order < 2:
                raise InputError("symmetry.order", f"discrete symmetry needs an integer order >= 2, got {self.order!r}")
        else:
            object.__setattr__(self, "order", 1)

    @classmethod
    def parse(cls, spec) -> Symmetry:
        """From a Symmetry, None, a dict, or a string: "none", "continuous[:x,y,z]", "discrete:n[:x,y,z]"."""
        if spec is None:
            return cls()
        if isinstance(spec, Symmetry):
            return spec
        if isinstance(spec, dict):
            return cls(**spec)
        if not isinstance(spec, str):
            raise InputError("symmetry", f"expected a string or mapping, got {type(spec).__name__}")
        parts = spec.strip().split(":")
        kind = parts[0]
        try:
            if kind == "discrete":
                if len(parts) < 2:
                    raise InputError("symmetry", "discrete symmetry needs an order, e.g. 'discrete:2'")
                order = int(parts[1])
                axis = tuple(float(x) for x in parts[2].split(",")) if len(parts) > 2 else (0.0, 0.0, 1.0)
                return cls("discrete", axis, order)
            axis = tuple(float(x) for x in parts[1].split(",")) if len(parts) > 1 else (0.0, 0.0, 1.0)
            return cls(kind, axis)
        except InputError:
            raise
        except ValueError as e:
            raise InputError("symmetry", f"cannot parse {spec!r}: {e}") from None

    def rotations(self, n_continuous: int = 36) -> np.ndarray:
        """(n, 3, 3) model-frame rotations that map the object onto itself (identity first).

        Continuous symmetry is sampled with ``n_continuous`` rotations.
        """
        n = {"none": 1, "discrete": self.order, "continuous": n_continuous}[self.kind]
        return np.stack([axis_angle(self.axis, 2 * math.pi * k / n) for k in range(n)])

    def yaw_period(self, table_from_model_rotation: np.ndarray, tol_deg: float = 5.0) -> float:
        """Yaw period (radians) of the object resting with the given orientation on a table.

        The search needs yaws in [0, period) only. The period is 2 pi unless the symmetry axis is
        vertical in that resting pose, when it is 2 pi / order (or 0 for continuous symmetry: every
        yaw looks the same).
        """
        if self.kind == "none":
            return 2 * math.pi
        up = np.asarray(table_from_model_rotation)[:3, :3] @ np.asarray(self.axis)
        if abs(up[2]) < math.cos(math.radians(tol_deg)):
            return 2 * math.pi
        return 0.0 if self.kind == "continuous" else 2 * math.pi / self.order

    def to_dict(self) -> dict:
        return {"kind": self.kind, "axis": list(self.axis), "order": self.order}

    def spec(self) -> str:
        """The string form :meth:`parse` reads back to this symmetry ("none", "continuous:x,y,z",
        "discrete:n:x,y,z")."""
        axis = ",".join(repr(float(x)) for x in self.axis)
        return {"none": "none", "continuous": f"continuous:{axis}", "discrete": f"discrete:{self.order}:{axis}"}[self.kind]


def axis_angle(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
