"""Silhouette edge support (estimation.silhouette): ring pixels counted by hand on small arrays,
and on a scene rendered by trimesh's ray caster (independent of the scorer's renderer): a box
at its true place against the same box sunk into the face of a larger, unmodelled one."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from perch_jax.estimation.silhouette import support_share


def _square(h=3, w=3, z=1.0):
    return np.full((h, w), z, np.float32)


def test_ring_counted_by_hand():
    obs = np.zeros((9, 9), np.float32)  # nothing observed around: every ring pixel supports
    assert support_share(_square(), (3, 3), obs) == 1.0
    # the 3 x 3 square at rows/cols 3..5 has a 12-pixel ring (cross dilation): rows 2 and 6 at
    # cols 3..5, cols 2 and 6 at rows 3..5. Make the top row the same surface (3 contradictions),
    # the left column an occluder in front (neutral), the rest farther (support): 6 of 9.
    obs[2, 3:6] = 1.005
    obs[3:6, 2] = 0.5
    obs[6, 3:6] = 1.3
    obs[3:6, 6] = 1.02  # 2 cm behind: beyond tau = 1.5 cm, support
    assert support_share(_square(), (3, 3), obs) == pytest.approx(6 / 9)
    assert support_share(_square(), (3, 3), obs, tau=0.025) == pytest.approx(3 / 9)  # now 1.02 is the same surface
    obs[:] = 0.5  # all in front: nothing decided
    assert support_share(_square(), (3, 3), obs) == 1.0


def test_border_and_offsets():
    obs = np.full((6, 6), 1.0, np.float32)
    # a square hanging over the top-left corner: only its ring inside the image counts, all of it
    # the same surface -> 0; shifted inside a hole of no depth -> 1
    assert support_share(_square(4, 4), (-2, -2), obs) == 0.0
    obs[:] = 0
    assert support_share(_square(4, 4), (-2, -2), obs) == 1.0
    assert support_share(_square(), (10, 10), obs) == 1.0  # entirely outside the image
    r = _square()
    r[1, 1] = np.inf  # a hole in the silhouette is ring too: the scene is seen through it
    obs[:] = 0
    obs[3, 3] = 1.0  # the hole's pixel (origin 2, 2) observes the same surface
    assert support_share(r, (2, 2), obs) == pytest.approx(12 / 13)


def _depth(meshes, K, shape):
    """(H, W) depth of the meshes by trimesh's ray caster, camera at the origin looking down +z."""
    H, W = shape
    scene = trimesh.util.concatenate(meshes)
    v, u = np.mgrid[0:H, 0:W]
    d = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1).reshape(-1, 3)
    loc, ray, _ = trimesh.ray.ray_triangle.RayMeshIntersector(scene).intersects_location(np.zeros_like(d), d, multiple_hits=False)
    z = np.zeros(H * W, np.float32)
    z[ray] = loc[:, 2]
    return z.reshape(H, W)


def test_a_box_sunk_into_a_larger_surface_is_contradicted():
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    big = trimesh.creation.box((0.30, 0.20, 0.10))
    big.apply_translation((-0.05, 0, 1.05))  # its front face at z = 1.0, centre x = -0.05
    small = trimesh.creation.box((0.06, 0.06, 0.04))
    true = small.copy()
    true.apply_translation((0.20, 0.0, 0.92))  # beside the big box, its front face at z = 0.9
    obs = _depth([big, true], K, (120, 160))
    here = _depth([true], K, (120, 160))
    sunk = small.copy()
    sunk.apply_translation((-0.05, 0.0, 1.02))  # its front face in the big box's front face
    there = _depth([sunk], K, (120, 160))
    as_render = lambda z: np.where(z > 0, z, np.inf).astype(np.float32)  # noqa: E731
    assert support_share(as_render(here), (0, 0), obs) == 1.0
    assert support_share(as_render(there), (0, 0), obs) == 0.0
    # half hidden behind a nearer occluder the true box keeps full support (occluders are neutral)
    occ = trimesh.creation.box((0.05, 0.2, 0.02))
    occ.apply_translation((0.20 - 0.03, 0, 0.7))
    obs2 = _depth([big, true, occ], K, (120, 160))
    assert support_share(as_render(here), (0, 0), obs2) == 1.0
