"""The search options of ``perch-jax estimate`` and ``submit`` reach the EstimatorConfig."""

from __future__ import annotations

import pytest

from perch_jax.cli.estimate import config_of
from perch_jax.cli.main import build_parser


@pytest.mark.parametrize("command", ["estimate", "submit"])
def test_ransac_tree_options_reach_the_config(command, tmp_path):
    if command == "estimate":
        base = [command, "--bop", str(tmp_path), "--scene-id", "1", "--im-id", "0", "--out", str(tmp_path / "r.csv")]
    else:
        base = [command, "--bop", str(tmp_path), "--server", "http://127.0.0.1:1", "--detach"]
    parser = build_parser()
    args = parser.parse_args(base + ["--method", "ransac-tree", "--geometric-poses", "--edge-search", "lazy-wa", "--ransac-batch", "7"])
    cfg = config_of(args)
    assert (cfg.method, cfg.geometric_poses, cfg.edge_search, cfg.ransac_batch) == ("ransac-tree", True, "lazy-wa", 7)
    assert config_of(parser.parse_args(base)).geometric_poses is False
