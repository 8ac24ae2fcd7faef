"""Scorer requests and scenes: bad input is refused naming the field, before any work."""

from __future__ import annotations

import numpy as np
import pytest

from perch_jax.errors import InputError, NotFoundError
from perch_jax.scene.observation import make_observation
from perch_jax.scoring.scorer import MAX_HYPOTHESES, Scorer, ScoreRequest


@pytest.fixture(scope="module")
def scorer_scene(demo_models, camera):
    s = Scorer()
    s.add_model(demo_models["can"])
    d = np.zeros((480, 640))
    d[200:300, 250:350] = 0.8
    return s, s.add_scene(make_observation(d, camera))


def test_scorer_request_errors(scorer_scene):
    s, h = scorer_scene
    P = np.eye(4)[None].repeat(2, 0)
    P[:, 2, 3] = 0.8
    cases = [
        (ScoreRequest("scene-999", "can", P), NotFoundError, "scene"),
        (ScoreRequest(h, "teapot", P), NotFoundError, "model_id"),
        (ScoreRequest(h, "can", np.ones((2, 3, 3))), InputError, "poses"),
        (ScoreRequest(h, "can", P * 2), InputError, "poses"),
        (ScoreRequest(h, ["can"], P), InputError, "model_ids"),
        (ScoreRequest(h, "can", np.full((1, 4, 4), np.nan)), InputError, "poses"),
        (ScoreRequest(h, "can", P, parent=[("can", np.zeros(5))]), InputError, "pose"),
    ]
    for req, exc, field in cases:
        with pytest.raises(exc) as e:
            s.score(req)
        assert e.value.field == field, (req, e.value)


def test_oversized_request_is_refused_before_any_work(scorer_scene, monkeypatch):
    import perch_jax.scoring.scorer as S

    s, h = scorer_scene
    monkeypatch.setattr(S, "MAX_HYPOTHESES", 3)
    P = np.eye(4)[None].repeat(4, 0)
    with pytest.raises(InputError, match="more than the limit"):
        s.score(ScoreRequest(h, "can", P))
    assert MAX_HYPOTHESES >= 100_000


def test_scene_errors(scorer_scene, camera):
    s, _ = scorer_scene
    obs = make_observation(np.full((480, 640), 0.8), camera)
    with pytest.raises(InputError) as e:
        s.add_scene(obs, delta=5.0)
    assert e.value.field == "delta"
    with pytest.raises(InputError) as e:
        s.add_scene(obs, downsample_factor=100)
    assert e.value.field == "scoring.downsample"
