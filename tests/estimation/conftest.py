"""Fixtures of the estimation tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(dataset, ground truth, {obj_id: model}) of one synthetic frame: three demo objects that
    touch and partly hide each other, one clutter object, Kinect-like noise."""
    from perch_jax.data.bop import BopDataset
    from perch_jax.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("estimate-scene")
    generate(root, SynthConfig(scenes=1, objects=(3, 3), clutter=(1, 1), models="demo", seed=3, wall_probability=0.0))
    ds = BopDataset(root)
    gts = ds.ground_truth(1, 0)
    models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
    return ds, gts, models
