"""perch-jax: multi-object pose estimation by deliberative perception (PERCH), in JAX.

``perch_jax.estimate(observation, objects, config) -> Result`` is the estimator; the names below
are imported on first use, so ``import perch_jax`` stays light.

The package's parts, in the order a request travels, each importing only those before it:

- ``geometry``: camera, object models, resting poses, symmetry, volume, the renderer;
- ``scene``: the observation, depth files, sensor noise, the support plane, preprocessing;
- ``scoring``: the JAX cost kernel and the batched scorer (and its Open3D baseline);
- ``data``: BOP datasets, metrics, evaluation, the synthetic generator (beside ``scoring``:
  neither imports the other);
- ``estimation``: set-up, hypotheses, the scene tree, the estimator and its baselines;
- ``cli`` (and the top-level ``server``): the user-facing commands; nothing imports them.

``search`` (generic A*/MHA*) imports nothing of perception; ``errors`` is used by all.
``tests/test_layout.py`` checks these rules.
"""

__version__ = "0.1.0"

_LAZY = {
    "estimate": "perch_jax.estimation.estimator",
    "EstimatorConfig": "perch_jax.estimation.config",
    "Result": "perch_jax.estimation.config",
    "Detection": "perch_jax.estimation.config",
    "load_model": "perch_jax.geometry.models",
    "make_observation": "perch_jax.scene.observation",
    "Camera": "perch_jax.geometry.camera",
    "Scorer": "perch_jax.scoring.scorer",
    "BopDataset": "perch_jax.data.bop",
    "astar": "perch_jax.search",
    "mha_star": "perch_jax.search",
    "improved_mha_star": "perch_jax.search",
}
__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'perch_jax' has no attribute {name!r}")
