"""The search options of ``perch-jax estimate`` and ``submit`` reach the EstimatorConfig."""

from __future__ import annotations

import pytest

from perch_jax.cli.estimate import config_of
from perch_jax.cli.main import build_parser
from perch_jax.estimation.config import EstimatorConfig


def _base(command: str, tmp_path) -> list[str]:
    """The required arguments of ``estimate`` (a local run) or ``submit`` (to a server, detached)."""
    if command == "estimate":
        return [command, "--bop", str(tmp_path), "--scene-id", "1", "--im-id", "0", "--out", str(tmp_path / "r.csv")]
    return [command, "--bop", str(tmp_path), "--server", "http://127.0.0.1:1", "--detach"]


@pytest.mark.parametrize("command", ["estimate", "submit"])
def test_ransac_tree_options_reach_the_config(command, tmp_path):
    base = _base(command, tmp_path)
    parser = build_parser()
    opts = "--method ransac-tree --geometric-poses --geometric-edge-support 0.25 --edge-search lazy-wa --ransac-batch 7 --grid-candidates 5 --collisions"
    args = parser.parse_args(base + opts.split())
    cfg = config_of(args)
    assert (cfg.method, cfg.geometric_poses, cfg.edge_search, cfg.ransac_batch) == ("ransac-tree", True, "lazy-wa", 7)
    assert cfg.geometric_edge_support == 0.25 and cfg.grid_candidates == 5 and cfg.ransac_collisions is True
    assert config_of(parser.parse_args(base)).ransac_collisions is EstimatorConfig().ransac_collisions is False
    assert config_of(parser.parse_args(base)).grid_candidates == EstimatorConfig().grid_candidates
    assert config_of(parser.parse_args(base)).geometric_poses is False
    assert config_of(parser.parse_args(base)).geometric_edge_support == EstimatorConfig().geometric_edge_support
    assert config_of(parser.parse_args(base + ["--search-variant", "unconstrained"])).search_variant == "unconstrained"
    assert config_of(parser.parse_args(base)).search_variant == EstimatorConfig().search_variant == "focal"
    assert config_of(parser.parse_args(base)).reorder is EstimatorConfig().reorder is True
    assert config_of(parser.parse_args(base + ["--no-reorder"])).reorder is False


@pytest.mark.parametrize("command", ["estimate", "submit"])
def test_the_first_search_w_defaults_per_method(command, tmp_path):
    """Unset, w is the thesis's 10 for every method (RANSAC-Tree too, since 2026-12-21); given, it is kept."""
    base = _base(command, tmp_path)
    parser = build_parser()
    assert config_of(parser.parse_args(base)).w == EstimatorConfig().w == 10.0
    assert config_of(parser.parse_args(base + ["--method", "ransac-tree"])).w == EstimatorConfig(method="ransac-tree").w == 10.0
    assert config_of(parser.parse_args(base + ["--method", "ransac-tree", "--w", "4"])).w == 4.0
    assert EstimatorConfig(method="perch", w=3).w == 3
