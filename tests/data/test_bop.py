"""BOP results CSVs: round trip and errors."""

from __future__ import annotations

import numpy as np
import pytest

from perch_jax.data import bop as B
from perch_jax.errors import InputError

# -- depth files -------------------------------------------------------------------------------


def test_results_csv_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    ests = []
    for k in range(5):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=k).as_matrix()
        T[:3, 3] = rng.uniform(-0.3, 0.3, 3) + [0, 0, 0.8]
        ests.append(B.Estimate(1, 0, k + 1, 0.5 + k, T, 1.25))
    p = tmp_path / "r.csv"
    B.write_results(p, ests)
    assert p.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    back = B.read_results(p)
    for a, b in zip(ests, back):
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id)
        assert np.allclose(a.pose, b.pose, atol=1e-6) and b.time == pytest.approx(1.25)
    # t is in millimetres in the file
    row = p.read_text().splitlines()[1].split(",")
    assert np.allclose([float(x) for x in row[5].split()], ests[0].pose[:3, 3] * 1000, atol=1e-3)
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="header"):
        B.read_results(tmp_path / "bad.csv")
    (tmp_path / "bad2.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.5,1 0 0,0 0 0,1\n")
    with pytest.raises(InputError, match="R needs 9"):
        B.read_results(tmp_path / "bad2.csv")
