"""perch-jax: multi-object pose estimation by deliberative perception (PERCH), in JAX.

``perch_jax.estimate(observation, objects, config) -> Result`` is the estimator (see
:mod:`perch_jax.perch`); the names below are imported on first use, so ``import perch_jax``
stays light.
"""

__version__ = "0.1.0"

_LAZY = {
    "estimate": "perch_jax.perch",
    "EstimatorConfig": "perch_jax.perch",
    "Result": "perch_jax.perch",
    "Detection": "perch_jax.perch",
    "load_model": "perch_jax.models",
    "make_observation": "perch_jax.observation",
    "Camera": "perch_jax.camera",
    "Scorer": "perch_jax.scorer",
}
__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'perch_jax' has no attribute {name!r}")
