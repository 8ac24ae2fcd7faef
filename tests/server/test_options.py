"""The service's estimator options mirror the library's."""

from __future__ import annotations

import dataclasses

from perch_jax.estimation.config import EstimatorConfig
from server.schemas import EstimatorOptions


def test_the_service_takes_every_estimator_option():
    """EstimatorOptions (the service's ``config``) names every EstimatorConfig field and no other:
    an option added to the library is reachable over HTTP."""
    assert set(EstimatorOptions.model_fields) == {f.name for f in dataclasses.fields(EstimatorConfig)}
