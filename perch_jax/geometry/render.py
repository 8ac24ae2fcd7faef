"""Batched exact depth rendering by ray–triangle intersection, in pure JAX.

Every pixel's depth is the first hit of the ray through the pixel centre, exactly as a ray caster
(Embree) computes it; the difference is only in the order of work. Instead of traversing a BVH per
ray, each triangle tests the pixel-centre rays inside its own projected bounding box (a K x K
"patch"), computes the hit depth from the triangle's plane, and the nearest hit per pixel is kept by
a scatter-min into a z-buffer. That order needs no per-ray control flow, so it vectorises on CPU and
GPU alike, and a batch of B poses is one XLA program.

Triangles are grouped offline into *meshlets* of S triangles with similar normals and sizes
(:func:`build_meshlets`). For each pose a cheap pre-pass (:func:`prepass`) culls meshlets that are
back-facing (closed meshes only) or off-screen and sorts the rest into patch-size classes: a meshlet
whose largest triangle covers at most K pixel centres per axis is rasterised with a K x K patch. The
host reads the per-class counts, picks static capacities (bucketed, so the jit cache stays small)
and calls :func:`raster` with them. Capacities come from the counts, so no triangle is ever dropped:
the result is exact, and the work is proportional to the visible surface, not to the largest
triangle.

Shapes: B poses, M meshlets of S triangles, an ROI of h x w pixels per pose. Depth is float32
metres with ``inf`` where no triangle is hit (the public API turns that into 0).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from perch_jax.geometry.arrays import join_rows, to_device
from perch_jax.geometry.jaxconfig import configure

# Patch sizes of the size classes. Class k rasterises meshlets whose triangles each cover at most
# LADDER[k] pixel centres along u and along v; the ladder reaches the largest image side allowed.
LADDER = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048, 3072, 4096, 6144, 8192)
Z_NEAR = 1e-2  # triangles with a vertex closer than this to the camera plane are not rendered (m)
BIG_INT = np.int32(0x7F800000)  # the int32 bit pattern of float32 +inf
MESHLET_STEP = 16  # meshlet counts are padded to multiples of this,
MESHLET_FLOOR = 128  # and to at least this: the meshlets of a mesh decimated to the default 1,000
# faces (models.DEFAULT_RENDER_FACES), so that smaller meshes share its compiled programs


@dataclasses.dataclass(frozen=True)
class Meshlets:
    """A triangle mesh grouped for rendering.

    Attributes:
      tris: (M, 9, S) float32 model-frame vertex coordinates (metres) of each meshlet's S
        triangles; row ``3 * vertex + axis``. Padding triangles are all zeros (never drawn).
      closed: the mesh is watertight with outward normals, so back faces may be culled.
      corners: (8, 3) float64 corners of the model's axis-aligned bounding box.
      n_faces: number of real triangles.
    """

    tris: np.ndarray
    closed: bool
    corners: np.ndarray
    n_faces: int

    @property
    def size(self) -> int:
        return self.tris.shape[2]


def build_meshlets(vertices: np.ndarray, faces: np.ndarray, closed: bool, size: int = 8) -> Meshlets:
    """Group faces into meshlets of ``size`` triangles with similar normals, then similar size.

    Similar normals make back-face culling of whole meshlets effective and make the triangles of a
    meshlet foreshorten alike, so the largest one (which sets the patch size) is close to the rest.

    Args:
      vertices: (V, 3) float vertex positions (m).
      faces: (F, 3) int vertex indices.
      closed: whether the mesh is watertight with outward normals.
      size: triangles per meshlet (S).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.maximum(nn, 1e-30)
    edge = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(1)
    # Octahedral map of the normal to a 6x6 grid of cells on the sphere: a cheap, stable clustering.
    a = np.abs(n).sum(1, keepdims=True)
    o = n / np.maximum(a, 1e-30)
    ox, oy = o[:, 0], o[:, 1]
    neg = o[:, 2] < 0
    ox2 = np.where(neg, (1 - np.abs(oy)) * np.sign(ox + 1e-30), ox)
    oy2 = np.where(neg, (1 - np.abs(ox)) * np.sign(oy + 1e-30), oy)
    cells = 6
    cx = np.clip(((ox2 + 1) / 2 * cells).astype(int), 0, cells - 1)
    cy = np.clip(((oy2 + 1) / 2 * cells).astype(int), 0, cells - 1)
    cell = cy * cells + cx
    order = np.lexsort((-edge, cell))
    tri = tri[order]
    m = -(-len(tri) // size)
    m = max(MESHLET_FLOOR, -(-m // MESHLET_STEP) * MESHLET_STEP)  # shared compiled shapes across similar meshes
    padded = np.zeros((m * size, 3, 3), dtype=np.float32)
    padded[: len(tri)] = tri
    lo, hi = v.min(0), v.max(0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    soa = np.ascontiguousarray(padded.reshape(m, size, 9).transpose(0, 2, 1))
    return Meshlets(soa, bool(closed), corners, int(len(f)))


# ----------------------------------------------------------------------------------------------
# Device functions. `intr` is a (4,) float32 array (fx, fy, cx, cy); `size` is (W, H) static.
# Triangles are laid out as (..., 9, S) rows so that every arithmetic step works on contiguous
# (..., S) arrays; poses enter as 12 broadcastable coefficients (row-major 3x4).


def _project(tris, pose, intr, size, closed):
    """Project triangles and decide which are drawn.

    Args:
      tris: (..., 9, S) model-frame triangles, row ``3 * vertex + axis``.
      pose: sequence of 12 arrays broadcastable to (..., S): the row-major 3x4 camera-from-model.
    Returns a dict of (..., S) arrays: u, v (3 lists of arrays per vertex); live (drawn); i0, j0, i1,
    j1 (the first and last pixel-centre row/column inside the clipped bounding box); nu, nv (pixel
    centres per axis, 0 when not drawn); area (signed, pixels^2); plane (nx, ny, nz, dn), camera frame.
    """
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    W, H = size
    p = pose
    X = [tris[..., 3 * k, :] for k in range(3)]
    Y = [tris[..., 3 * k + 1, :] for k in range(3)]
    Z = [tris[..., 3 * k + 2, :] for k in range(3)]
    x = [X[k] * p[0] + Y[k] * p[1] + Z[k] * p[2] + p[3] for k in range(3)]
    y = [X[k] * p[4] + Y[k] * p[5] + Z[k] * p[6] + p[7] for k in range(3)]
    z = [X[k] * p[8] + Y[k] * p[9] + Z[k] * p[10] + p[11] for k in range(3)]
    zs = [jnp.where(zk > Z_NEAR, zk, 1.0) for zk in z]
    u = [fx * x[k] / zs[k] + cx for k in range(3)]
    v = [fy * y[k] / zs[k] + cy for k in range(3)]
    ax, ay, az = x[1] - x[0], y[1] - y[0], z[1] - z[0]
    bx, by, bz = x[2] - x[0], y[2] - y[0], z[2] - z[0]
    nx = ay * bz - az * by
    ny = az * bx - ax * bz
    nz = ax * by - ay * bx
    dn = nx * x[0] + ny * y[0] + nz * z[0]
    area = (u[1] - u[0]) * (v[2] - v[0]) - (v[1] - v[0]) * (u[2] - u[0])
    umin = jnp.minimum(jnp.minimum(u[0], u[1]), u[2])
    umax = jnp.maximum(jnp.maximum(u[0], u[1]), u[2])
    vmin = jnp.minimum(jnp.minimum(v[0], v[1]), v[2])
    vmax = jnp.maximum(jnp.maximum(v[0], v[1]), v[2])
    j0 = jnp.maximum(jnp.ceil(umin), 0.0)
    i0 = jnp.maximum(jnp.ceil(vmin), 0.0)
    j1 = jnp.minimum(jnp.floor(umax), W - 1.0)
    i1 = jnp.minimum(jnp.floor(vmax), H - 1.0)
    zmin = jnp.minimum(jnp.minimum(z[0], z[1]), z[2])
    live = (zmin > Z_NEAR) & (jnp.abs(area) > 1e-12) & (jnp.abs(dn) > 1e-20) & (j1 >= j0) & (i1 >= i0)
    # closed: only triangles whose outward normal faces the camera (a traced bool, so that open
    # and closed meshes share compiled programs)
    live = live & ((dn < 0) | jnp.logical_not(closed))
    nu = jnp.where(live, j1 - j0 + 1, 0.0)
    nv = jnp.where(live, i1 - i0 + 1, 0.0)
    return dict(u=u, v=v, live=live, i0=i0, j0=j0, i1=i1, j1=j1, nu=nu, nv=nv, area=area, plane=(nx, ny, nz, dn))


def _coefficients(pose):
    """(..., 4, 4) poses -> 12 arrays (...): the row-major 3x4 part."""
    return [pose[..., i, j] for i in range(3) for j in range(4)]


def _ladder_index(n):
    """Index of the smallest LADDER entry >= n (n >= 1), as a sum of comparisons (no search loop)."""
    return (n[..., None] > jnp.asarray(LADDER, jnp.float32)).sum(-1).astype(jnp.int32)


N_LADDER = len(LADDER)


def _meshlet_reduce(tr):
    """Per-meshlet (max pixel centres per axis, drawn bounding box) in ONE variadic reduction.

    A single ``lax.reduce`` over several operands keeps XLA from recomputing the projection once
    per reduced quantity (measured: 94 -> 8 us per pose for 1000 faces on this CPU).
    """
    live = tr["live"]
    big = jnp.float32(1e9)
    ops = (
        tr["nu"],
        tr["nv"],
        jnp.where(live, tr["i0"], big),
        jnp.where(live, tr["i1"], -big),
        jnp.where(live, tr["j0"], big),
        jnp.where(live, tr["j1"], -big),
    )
    init = tuple(jnp.float32(x) for x in (0, 0, 1e9, -1e9, 1e9, -1e9))

    def comb(a, b):
        return (
            jnp.maximum(a[0], b[0]),
            jnp.maximum(a[1], b[1]),
            jnp.minimum(a[2], b[2]),
            jnp.maximum(a[3], b[3]),
            jnp.minimum(a[4], b[4]),
            jnp.maximum(a[5], b[5]),
        )

    return lax.reduce(ops, init, comb, (ops[0].ndim - 1,))


@functools.partial(jax.jit, static_argnames=("size",))
def prepass(tris, poses, intr, *, size, closed):
    """Which meshlets each pose draws, with which patch size, and where.

    Args:
      tris: (M, 9, S) float32 meshlets; poses: (B, 4, 4) float32 camera-from-model.
      intr: (4,) float32 (fx, fy, cx, cy); size: (W, H) static image size; closed: bool (traced).
    Returns:
      cls: (B, M) int32 patch class of every meshlet: k draws with LADDER[k] x LADDER[k] patches,
        -1 draws nothing.
      bbox: (B, 4) int32 (row min, row max, col min, col max) of the pixel centres that drawn
        triangles may cover; an empty box (min > max) when nothing is drawn.
    """

    def one(pose):
        tr = _project(tris, _coefficients(pose), intr, size, closed)
        ku, kv, i0, i1, j0, j1 = _meshlet_reduce(tr)  # (M,) each
        k = jnp.maximum(ku, kv)
        cls = jnp.where(k > 0, _ladder_index(k), -1)
        bbox = jnp.stack([i0.min(), i1.max(), j0.min(), j1.max()])
        return cls, jnp.clip(bbox, -1, 1 << 20).astype(jnp.int32)

    return jax.vmap(one)(poses)


# Patch kernels exist for these sizes only; a class with a larger LADDER size is drawn as a grid of
# TILE[k] x TILE[k] tiles per triangle (so at most len(KERNELS) programs are ever compiled).
KERNELS = (1, 2, 3, 4, 6, 8, 16, 32)


def tiling(k: int) -> tuple[int, int]:
    """(kernel patch size, tiles per axis) that draw LADDER class k."""
    K = LADDER[k]
    if K <= 8:
        return K, 1
    t = 6 if K == 12 else 8 if K <= 64 else 16 if K <= 256 else 32
    return t, -(-K // t)


@functools.partial(jax.jit, static_argnames=("K",), donate_argnames=("buf",))
def raster_items(buf, tris, poses, intr, image, roi, origins, items, tiles, *, closed, K):
    """Rasterise a work list of (pose, meshlet, tile) items with K x K patches into a z-buffer.

    The z-buffer is a pool of strips of full image width: pose b owns rows ``b*h .. b*h + h - 1``
    (its ROI's rows; columns are image columns). Each triangle's patch is one K x K window. The
    ROI size is a value, not a shape, so one compiled program serves every batch and ROI size of
    an image width.

    Args:
      buf: (R, W) int32 float32-depth bit patterns (donated); R >= (B + 1) * h.
      tris: (M, 9, S) float32 meshlets; poses: (P, 4, 4) float32, P > every pose index.
      intr: (4,) float32 (fx, fy, cx, cy); image: (2,) int32 (W, H); roi: (2,) int32 (h, w), at
        least K rows (it holds the drawn pixels, so a class-K meshlet's ROI always has them).
      origins: (P, 2) int32 image (row, column) of each pose's ROI; every pixel the pose draws lies
        inside its ROI.
      items: (N,) int32 flat ids ``b * M + m``; ids >= P * M are padding.
      tiles: (N,) int32 tile offset ``tr * 256 + tc`` in units of K within the triangle's patch.
      closed: bool, traced: open and closed meshes share the program; K: static patch size (a
        member of KERNELS). With ``closed`` and "every tile offset 0" as static flags the real
        frames compiled 128 raster programs, without them 75 (BENCHMARKS.md "Fewer raster programs").
    Returns:
      The updated buffer.
    """
    M = tris.shape[0]
    P = poses.shape[0]
    h = roi[0]
    valid = items < P * M
    b = jnp.where(valid, items // M, 0)
    m = jnp.where(valid, items % M, 0)
    sel = tris[m]  # (N, 9, S)
    rows12 = poses[:, :3, :].reshape(P, 12)[b]  # one row gather: (N, 12)
    pose = [rows12[:, k : k + 1] for k in range(12)]  # 12 x (N, 1)
    size = (image[0].astype(jnp.float32), image[1].astype(jnp.float32))
    tr = _project(sel, pose, intr, size, closed)  # (N, S) arrays
    live = tr["live"] & valid[:, None]
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    u, v = tr["u"], tr["v"]  # 3 x (N, S)
    nx, ny, nz, dn = tr["plane"]
    sgn = jnp.where(tr["area"] >= 0, 1.0, -1.0)
    org = origins[b].astype(jnp.float32)  # (N, 2)
    ti = (tiles // 256).astype(jnp.float32)[:, None] * K
    tj = (tiles % 256).astype(jnp.float32)[:, None] * K
    # Window origin in ROI coordinates, clamped so that the K x K window fits inside the ROI; the
    # triangle's own pixel range [i0, i1] x [j0, j1] is then masked inside the window.
    r = jnp.clip(tr["i0"] + ti - org[:, 0:1], 0, (h - K).astype(jnp.float32))  # (N, S)
    c = jnp.clip(tr["j0"] + tj, 0, (image[0] - K).astype(jnp.float32))  # image column
    pi0 = r + org[:, 0:1]  # image row of the window's first row
    pj0 = c
    # Affine per-triangle coefficients at the window origin: e(di, dj) = e0 + ev di + eu dj.
    coef = []
    for a_, b_ in ((0, 1), (1, 2), (2, 0)):
        ua, va, ub, vb = u[a_], v[a_], u[b_], v[b_]
        eu = -(vb - va) * sgn
        ev = (ub - ua) * sgn
        coef.append((ev * (pi0 - va) + eu * (pj0 - ua), ev, eu))
    iu, iv = nx / (fx * dn), ny / (fy * dn)
    coef.append((iu * (pj0 - cx) + iv * (pi0 - cy) + nz / dn, iv, iu))
    lo_i = jnp.where(live, tr["i0"] - pi0, 1e9)  # dead triangles cover nothing
    hi_i, lo_j, hi_j = tr["i1"] - pi0, tr["j0"] - pj0, tr["j1"] - pj0
    flat = [x for cf in coef for x in cf] + [lo_i, hi_i, lo_j, hi_j]
    if K >= 4:  # materialise per-triangle values once (for small patches recomputing is cheaper)
        flat = lax.optimization_barrier(flat)
    (e0, e0v, e0u, e1, e1v, e1u, e2, e2v, e2u, z0, zv, zu, lo_i, hi_i, lo_j, hi_j) = flat
    # Candidates are laid out (N, K, K, S) so that the arithmetic vectorises over the S triangles
    # of a meshlet, then transposed to (N, S, K rows, K columns) windows for the scatter.
    ex = lambda a: a[:, None, None, :]
    di = jnp.arange(K, dtype=jnp.float32)[:, None, None]
    dj = jnp.arange(K, dtype=jnp.float32)[None, :, None]
    inside = (di >= ex(lo_i)) & (di <= ex(hi_i)) & (dj >= ex(lo_j)) & (dj <= ex(hi_j))
    inside &= ex(e0) + ex(e0v) * di + ex(e0u) * dj >= 0
    inside &= ex(e1) + ex(e1v) * di + ex(e1u) * dj >= 0
    inside &= ex(e2) + ex(e2v) * di + ex(e2u) * dj >= 0
    invz = ex(z0) + ex(zv) * di + ex(zu) * dj
    depth = jnp.where(inside & (invz > 0), 1.0 / invz, jnp.inf)
    # Positive float32 values order like their int32 bit patterns: min over ints is exact and
    # maps to native atomics on GPU.
    dint = jnp.moveaxis(lax.bitcast_convert_type(depth.astype(jnp.float32), jnp.int32), 3, 1)
    # Strip row of each window; padding items write to the spare strip after the batch.
    slot = jnp.where(valid, b, P - 1)[:, None]
    row = slot * h + r.astype(jnp.int32)  # (N, S)
    index = jnp.stack([row, jnp.broadcast_to(c.astype(jnp.int32), row.shape)], -1)
    dnums = lax.ScatterDimensionNumbers(update_window_dims=(1, 2), inserted_window_dims=(), scatter_dims_to_operand_dims=(0, 1))
    return lax.scatter_min(buf, index.reshape(-1, 2), dint.reshape(-1, K, K), dnums, mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS)


@functools.partial(jax.jit, static_argnames=("rows", "width"))
def new_zbuffer(rows: int, width: int):
    """(rows, width) int32 strip pool filled with +inf."""
    return jnp.full((rows, width), BIG_INT, jnp.int32)


@jax.jit
def drawn_extent(depth):
    """Which rows and columns of each ROI hold a drawn pixel.

    Args: depth: (B, h, w) float32 (inf = not covered).
    Returns: (B, h) bool rows and (B, w) bool columns.
    """
    fin = jnp.isfinite(depth)
    return fin.any(2), fin.any(1)


@functools.partial(jax.jit, static_argnames=("n", "roi"))
def zbuffer_depth(buf, cols, *, n, roi):
    """The n ROIs of a strip pool as (n, h, w) float32 depth, inf where nothing is hit.

    Args:
      buf: (R, W) strip pool; cols: (n,) int32 first image column of each ROI.
    """
    h, w = roi
    strips = buf[: n * h].reshape(n, h, buf.shape[1])
    out = jax.vmap(lambda s, c: lax.dynamic_slice(s, (0, c), (h, w)))(strips, cols)
    return lax.bitcast_convert_type(out, jnp.float32)


# ----------------------------------------------------------------------------------------------
# Host side: ROI sizes and work lists.

ROI_STEP = 16  # coarse on purpose: every distinct ROI size compiles its own kernels
MIN_ROI = 8
ITEM_CANDIDATES = 1 << 20  # pixel candidates per raster_items call (sets its chunk of items)


def roi_for(bbox: np.ndarray, size: tuple[int, int], margin: int = 0, floor: tuple[int, int] = (0, 0)):
    """ROI size (h, w), per-pose origins (B, 2) and emptiness (B,) from prepass bounding boxes.

    Each ROI holds its pose's drawn pixels plus ``margin`` pixels around them, clipped to the
    image; sizes are rounded up to multiples of ROI_STEP (and at least ``floor``).
    """
    W, H = size
    bbox = np.asarray(bbox).astype(np.int64)
    empty = bbox[:, 1] < bbox[:, 0]
    r0 = np.maximum(np.where(empty, 0, bbox[:, 0] - margin), 0)
    r1 = np.minimum(np.where(empty, 0, bbox[:, 1] + margin), H - 1)
    c0 = np.maximum(np.where(empty, 0, bbox[:, 2] - margin), 0)
    c1 = np.minimum(np.where(empty, 0, bbox[:, 3] + margin), W - 1)
    hh = max(int((r1 - r0 + 1).max(initial=1)), floor[0])
    ww = max(int((c1 - c0 + 1).max(initial=1)), floor[1])
    h = min(H, -(-hh // ROI_STEP) * ROI_STEP)
    w = min(W, -(-ww // ROI_STEP) * ROI_STEP)
    # Keep each ROI inside the image: shift it up/left where it would run past the far edge.
    origins = np.stack([np.minimum(r0, H - h), np.minimum(c0, W - w)], 1).astype(np.int32)
    return (h, w), origins, empty


POOL_ROI_ROWS = 128


def pool_rows(n: int) -> int:
    """Strip-pool rows for n rows of strips: a power of two, at least 256."""
    return max(256, 1 << (int(n) - 1).bit_length())


def chunk_size(K: int, S: int) -> int:
    """Items per raster_items call for patch size K: a power of two near ITEM_CANDIDATES pixels."""
    n = max(64, ITEM_CANDIDATES // (K * K * S))
    return 1 << (n.bit_length() - 1)


def work_lists(cls: np.ndarray, S: int, spare: int):
    """Yield (K, items, tiles) chunks: every drawn (pose, meshlet, tile) exactly once.

    Args:
      cls: (B, M) prepass classes; S: triangles per meshlet; spare: a pose index whose items are
        padding (ids >= spare * M).
    A kernel size K uses chunks of two lengths, n and n/16, so that it compiles at most two
    programs and a short tail wastes at most n/16 items.
    """
    B, M = cls.shape
    flat = cls.reshape(-1)
    order = np.argsort(flat, kind="stable")
    sorted_cls = flat[order]
    pad = spare * M
    by_kernel: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for k in np.unique(sorted_cls):
        if k < 0:
            continue
        lo, hi = np.searchsorted(sorted_cls, [k, k + 1])
        ids = order[lo:hi].astype(np.int32)
        K, nt = tiling(int(k))
        if nt > 1:
            t = np.arange(nt * nt, dtype=np.int32)
            tiles = np.tile((t // nt) * 256 + t % nt, len(ids))
            ids = np.repeat(ids, nt * nt)
        else:
            tiles = np.zeros(len(ids), np.int32)
        by_kernel.setdefault(K, []).append((ids, tiles))
    for K, parts in by_kernel.items():
        ids = np.concatenate([p[0] for p in parts])
        tiles = np.concatenate([p[1] for p in parts])
        n = chunk_size(K, S)
        small = max(16, n // 16)
        s0 = 0
        while s0 < len(ids):
            length = n if len(ids) - s0 > n - small else small
            part, tpart = ids[s0 : s0 + length], tiles[s0 : s0 + length]
            s0 += length
            if len(part) < length:
                part = np.concatenate([part, np.full(length - len(part), pad, np.int32)])
                tpart = np.concatenate([tpart, np.zeros(length - len(tpart), np.int32)])
            yield K, part, tpart


def rasterize(tris, closed: bool, poses, intr, size: tuple[int, int], roi: tuple[int, int], origins, cls: np.ndarray):
    """Render poses into their ROIs given prepass classes.

    Args:
      tris: (M, 9, S) device meshlets; poses: (B, 4, 4) device float32; intr: (4,) device.
      size: (W, H) image size; roi: (h, w) ROI size (each at least max(KERNELS));
      origins: (B, 2) int32 ROI origins (host); cls: (B, M) prepass classes (host).
    Returns:
      (B, h, w) float32 device array, inf where nothing is hit.
    """
    B = int(poses.shape[0])
    h, w = roi
    # Sized for ROIs of at least POOL_ROI_ROWS rows (or the image height): at scoring resolution
    # one pool shape per batch bucket, so the raster programs compiled for one scene serve others.
    buf = new_zbuffer(pool_rows((B + 1) * max(h, min(size[1], POOL_ROI_ROWS))), size[0])
    poses_p = join_rows([poses, to_device(np.zeros((1, 4, 4), np.float32))])  # the spare pose of padded items
    org = to_device(np.concatenate([np.asarray(origins, np.int32), np.zeros((1, 2), np.int32)]))
    image = to_device(np.array(size, np.int32))
    roi_a = to_device(np.array(roi, np.int32))
    S = tris.shape[2]
    for K, items, tiles in work_lists(cls, S, spare=B + 1):
        buf = raster_items(buf, tris, poses_p, intr, image, roi_a, org, items, tiles, closed=closed, K=K)
    return zbuffer_depth(buf, to_device(np.asarray(origins, np.int32)[:, 1]), n=B, roi=roi)


def intrinsics_array(camera) -> np.ndarray:
    return np.array([camera.fx, camera.fy, camera.cx, camera.cy], dtype=np.float32)


def render_full(meshlets: Meshlets, poses: np.ndarray, camera) -> np.ndarray:
    """Render poses of one mesh (host convenience: numpy in, numpy out).

    Any mesh and batch shares compiled programs with others of its size class: the meshlets are
    padded with empty ones to a power of two (:func:`meshlet_bucket`), a batch to
    :func:`batch_bucket` poses (one pose alone: a batch of one, drawn into the whole image), and
    padding poses draw nothing.

    Args:
      meshlets: the mesh; poses: (B, 4, 4) camera-from-model (metres); camera: a Camera.
    Returns:
      (B, H, W) float32 depth in metres, 0 where nothing is hit.
    """
    configure()  # the persistent compilation cache, as the scorer has it: synth and model loading render here
    poses = np.asarray(poses, dtype=np.float32).reshape(-1, 4, 4)
    n = len(poses)
    size = (camera.width, camera.height)
    intr = to_device(intrinsics_array(camera))
    M = meshlets.tris.shape[0]
    tris = to_device(np.concatenate([meshlets.tris, np.zeros((meshlet_bucket(M) - M, *meshlets.tris.shape[1:]), np.float32)]))
    out = np.zeros((n, camera.height, camera.width), np.float32)
    for s0 in range(0, n, MAX_BATCH):
        chunk = poses[s0 : s0 + MAX_BATCH]
        nb = 1 if len(chunk) == 1 else batch_bucket(len(chunk))
        P = to_device(np.concatenate([chunk, np.repeat(chunk[:1], nb - len(chunk), 0)]))
        cls, bbox = prepass(tris, P, intr, size=size, closed=meshlets.closed)
        cls = np.array(cls)
        cls[len(chunk) :] = -1  # padding poses draw nothing
        # one pose: its ROI is the whole image (one buffer and read-back shape per image size)
        roi, origins, empty = roi_for(np.asarray(bbox), size, floor=(size[1], size[0]) if nb == 1 else (0, 0))
        if empty.all():
            continue
        depth = np.asarray(rasterize(tris, meshlets.closed, P, intr, size, roi, origins, cls))
        h, w = roi
        for b in range(len(chunk)):
            if not empty[b]:
                r, c = origins[b]
                out[s0 + b, r : r + h, c : c + w] = depth[b]
    out[~np.isfinite(out)] = 0.0
    return out


def meshlet_bucket(m: int) -> int:
    """Padded meshlet count of a mesh of m meshlets for :func:`render_full`: a power of two,
    at least MESHLET_FLOOR (padding meshlets are empty and never drawn)."""
    return max(MESHLET_FLOOR, 1 << (int(m) - 1).bit_length())


BATCH_BUCKETS = (16, 64, 256, 512)
MAX_BATCH = BATCH_BUCKETS[-1]


def batch_bucket(n: int) -> int:
    """Padded batch size for n poses: the smallest bucket >= n, or a multiple of MAX_BATCH."""
    for b in BATCH_BUCKETS:
        if n <= b:
            return b
    return -(-n // MAX_BATCH) * MAX_BATCH
