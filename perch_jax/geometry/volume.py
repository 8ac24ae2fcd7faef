"""The volume V(O) an object occupies, as a signed distance grid in the model frame.

PERCH's observed cost J_o counts observed points that fall inside a hypothesised object's volume
but are not explained by its rendered surface (thesis Eq. 3.3). Following Sec. 4.5.4, the volume is
precomputed once per model as a voxel grid of signed distances (negative inside), so the scorer
tests an observed point by transforming it into the model frame and reading one voxel:
``q in V(O)  <=>  sdf(q) <= delta``. Nearest-voxel lookup makes the boundary exact to within half a
voxel diagonal (``spacing * sqrt(3) / 2``).

The grid is built without ray casting: the unsigned distance comes from a KD-tree over dense
surface samples, the sign from flood-filling the outside of the voxelised surface, which also
works for meshes with small holes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

MAX_DELTA = 0.02  # largest delta (m) the grid supports: the grid extends this far beyond the model
OUTSIDE = 1.0  # sdf value beyond the grid (m)


@dataclasses.dataclass(frozen=True)
class VolumeGrid:
    """Signed distance to the model surface on a regular grid (model frame, metres).

    Attributes:
      sdf: (nx, ny, nz) float32, negative inside, clamped to +-(MAX_DELTA + 2 spacing); voxel
        (i, j, k) has its centre at ``origin + spacing * (i, j, k)``.
      origin: (3,) float64 centre of voxel (0, 0, 0).
      spacing: voxel size (m).
    """

    sdf: np.ndarray
    origin: np.ndarray
    spacing: float

    def lookup(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) model-frame points -> (...) nearest-voxel signed distance (OUTSIDE off-grid)."""
        idx = np.rint((np.asarray(points) - self.origin) / self.spacing).astype(np.int64)
        shape = np.array(self.sdf.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=-1)
        idx = np.clip(idx, 0, shape - 1)
        out = self.sdf[idx[..., 0], idx[..., 1], idx[..., 2]]
        return np.where(inside, out, OUTSIDE).astype(np.float32)


def build_volume(mesh, spacing: float | None = None, max_voxels: int = 2_000_000, n_samples: int = 200_000, seed: int = 0) -> VolumeGrid:
    """Signed distance grid of a trimesh.Trimesh (metres).

    Args:
      mesh: the model's full-resolution mesh.
      spacing: voxel size; default min(2.5 mm, extent / 48), grown if needed to stay within
        ``max_voxels``.
      n_samples: surface samples for the unsigned distance (their spacing bounds its error).
    """
    lo, hi = mesh.bounds
    ext = hi - lo
    if spacing is None:
        spacing = min(0.0025, float(ext.max()) / 48)
    pad = MAX_DELTA + 2 * spacing
    while True:
        dims = np.ceil((ext + 2 * pad) / spacing).astype(int) + 1
        if np.prod(dims) <= max_voxels:
            break
        spacing *= 1.25
    origin = lo - pad
    rng = np.random.default_rng(seed)
    pts, _ = sample_surface(mesh, n_samples, rng)
    grid = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3)
    centres = origin + spacing * grid
    # Only distances up to MAX_DELTA matter (V(O) is sdf <= delta): bounded queries are fast.
    bound = MAX_DELTA + 2 * spacing
    # An unbalanced, non-compact tree: the same exact distances, 4-6x faster on surface samples
    # (the balanced build splits a 2-D sheet of points badly; BENCHMARKS.md "Model preprocessing").
    tree = cKDTree(pts, balanced_tree=False, compact_nodes=False)
    dist, _ = tree.query(centres, distance_upper_bound=bound, workers=-1)
    dist = np.minimum(dist, bound).reshape(dims)
    # Sign: voxels touched by the surface (within one voxel) form a shell; everything the outside
    # flood fill cannot reach, shell excluded, is inside.
    shell = dist <= spacing * 0.87
    outside = ndimage.binary_fill_holes(shell) == 0
    inside = ~outside & ~shell
    # Inside voxels near the shell are closer to the surface than the shell test says; the sign
    # is what matters there: negative distance inside, positive outside, shell by its distance.
    sdf = np.where(inside, -dist, dist).astype(np.float32)
    return VolumeGrid(sdf, origin.astype(np.float64), float(spacing))


def sample_surface(mesh, n: int, rng):
    """Area-uniform surface samples (deterministic for a given rng)."""
    tri = mesh.triangles
    area = mesh.area_faces
    p = area / area.sum()
    face = rng.choice(len(tri), size=n, p=p)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    t = tri[face]
    pts = a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]
    return pts, face
