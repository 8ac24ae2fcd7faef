"""The device that searches share: the models' device arrays and a batcher of cost-kernel calls.

Every Scorer scores on a Device. A Scorer made alone has a Device of its own; Scorers given one
Device (a service's synchronous estimates, job frames and remote scorer sessions, or threads of
one program) share

- the models' device arrays: triangles and one signed-distance bank, keyed by the models'
  content hash (two searches' "mug" meshes never mix; one mesh is uploaded once), and
- the cost kernel (cost.edge_counts): a search's scoring call is cut into chunks (candidates of
  one model, at most render.MAX_BATCH each); the chunks of concurrent calls that have the same
  static shapes (ROI, window radius, padded scene size) run as *one* device call over their
  concatenated candidates, each candidate reading its own observed scene and parent through a
  context index.

Batching policy (dynamic batching with a leader): the first waiting caller runs the device;
before it does, it waits at most ``max_wait`` seconds for a call from every other search thread
seen in the last ``active_window`` seconds, then takes all that is pending (at most
``max_rows`` candidates per device call; the rest go in further calls). Calls that arrive while
the device runs are taken by the next leader. A lone search never waits. The queue is bounded by
its callers (each search thread has one call pending at most; a service bounds the number of
searches: ``PERCH_JAX_MAX_RUNNING``, 429 beyond ``PERCH_JAX_MAX_WAITING``) and, as a last guard,
by ``max_pending`` candidates: a call that would queue more raises errors.DeviceFull (a
service's 503 with Retry-After) rather than wait without bound.

Counts are integers computed per candidate by the same kernel from the same rows, so coalesced
results equal sequential ones exactly (tests/scoring/test_device.py checks it).
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time

import jax.numpy as jnp
import numpy as np

from perch_jax.errors import DeviceFull
from perch_jax.geometry import render as R
from perch_jax.geometry.arrays import join_rows, to_device
from perch_jax.geometry.models import ObjectModel
from perch_jax.scoring import cost as C

__all__ = ["Chunk", "Context", "Device"]

CONTEXT_BUCKETS = (1, 2, 4, 8, 16, 32, 64)


@dataclasses.dataclass(eq=False)
class Context:
    """What one scoring call's candidates are added to: an observed scene's padded device arrays
    (``points`` (3, H+2p, W+2p), ``valid`` (H+2p, W+2p)), a parent's (``depth``, ``residual``,
    both (H+2p, W+2p)) and the (7,) kernel parameters (see cost.edge_counts)."""

    points: object
    valid: object
    depth: object
    residual: object
    params: np.ndarray
    radius: tuple[int, int]
    pad: int


@dataclasses.dataclass(eq=False)
class Chunk:
    """One chunk of a scoring call: nb padded rows (n real) of one model's renders.

    depth (nb, h, w) float32 device; origins (nb, 2) int32; poses (nb, 4, 4) float32; model: its
    bank index."""

    depth: object
    origins: np.ndarray
    poses: object
    model: int
    n: int
    context: Context
    client: int = 0
    result: np.ndarray | None = None
    error: BaseException | None = None

    def key(self):
        sh = self.context.points.shape
        return (tuple(self.depth.shape[1:]), self.context.radius, self.context.pad, tuple(sh))


def _bucket(n: int, buckets) -> int:
    return next((b for b in buckets if n <= b), n)


class Device:
    """Models' device arrays and the batcher of cost-kernel calls (see the module docstring).

    Args:
      max_wait: seconds a caller waits for the calls of other active search threads (0: never).
      max_rows: most candidates in one device call (at least 1).
      active_window: a thread that called within this many seconds is waited for.
      on_call: called after every device call with (candidates, chunks, distinct threads).
      on_request: called with the candidates of every scoring call (Device.counts) a search makes.
      max_pending: most candidates queued for the device (None: no bound).
    """

    def __init__(
        self,
        max_wait: float = 0.002,
        max_rows: int = 4 * R.MAX_BATCH,
        active_window: float = 0.25,
        on_call=None,
        on_request=None,
        max_pending: int | None = None,
    ):
        self.max_wait, self.max_rows, self.active_window = float(max_wait), int(max_rows), float(active_window)
        if self.max_rows < 1:
            raise ValueError(f"max_rows: must be at least 1, got {max_rows}")
        self.max_pending = max_pending
        self.on_call, self.on_request = on_call, on_request
        self._models: dict[str, dict] = {}
        self._volumes: list = []
        self._bank = None
        self._lock = threading.Lock()  # models and bank
        self._cv = threading.Condition()
        self._pending: list[Chunk] = []
        self._leader = False
        self._seen: dict[int, float] = {}
        self._shapes: set = set()  # static shapes of the kernel calls so far (each compiled once)
        self.stats = collections.Counter()

    # -- models -------------------------------------------------------------------------------

    def model(self, model: ObjectModel) -> dict:
        """The device arrays of a model (``tris``, ``closed``, bank ``index``), uploaded once per
        content hash."""
        with self._lock:
            hit = self._models.get(model.content_hash)
            if hit is None:
                ml = model.render.meshlets
                hit = {"tris": to_device(ml.tris), "closed": ml.closed, "index": len(self._volumes)}
                self._models[model.content_hash] = hit
                self._volumes.append(model.volume)
                self._bank = None
            return hit

    def bank(self) -> dict:
        """The signed-distance bank of every model so far (cost.sdf_lookup). It only grows: a model
        keeps its index, and a bank handed out stays valid for the models it had."""
        with self._lock:
            if self._bank is None:
                grids, rows, off = [], [], 0
                for vol in self._volumes:
                    g = vol.sdf.astype(np.float32).reshape(-1)
                    rows.append([off, *vol.sdf.shape, *vol.origin, vol.spacing])
                    grids.append(g)
                    off += g.size
                total = max(1 << 20, 1 << (off - 1).bit_length()) if off else 1 << 20
                sdf = np.ones(total, np.float32)
                sdf[:off] = np.concatenate(grids) if grids else []
                cap = max(16, 1 << (len(rows) - 1).bit_length()) if rows else 16
                table = np.zeros((cap, 8), np.float32)
                table[: len(rows)] = rows
                table[len(rows) :, 1:4] = 1
                self._bank = {"sdf": to_device(sdf), "table": to_device(table)}
            return self._bank

    # -- the batcher --------------------------------------------------------------------------

    def counts(self, chunks: list[Chunk]) -> list[np.ndarray]:
        """(n, len(COUNTS)) int64 counts of each chunk's real rows, in order; blocks until done.

        Chunks of other threads' calls may share the device calls (module docstring)."""
        if not chunks:
            return []
        me = threading.get_ident()
        for c in chunks:
            c.client = me
        with self._cv:
            rows = sum(c.n for c in chunks)
            queued = sum(c.n for c in self._pending)
            if self.max_pending is not None and queued and queued + rows > self.max_pending:
                self.stats["refused"] += 1
                raise DeviceFull(f"{queued} candidates are waiting for the device; try again shortly", retry_after=1)
            if self.on_request is not None:
                self.on_request(rows)
            now = time.monotonic()
            self._seen[me] = now
            self._pending.extend(chunks)
            self._cv.notify_all()
            while any(c.result is None and c.error is None for c in chunks):
                if self._leader:
                    self._cv.wait()
                    continue
                self._leader = True
                try:
                    batch = self._gather()
                    self._cv.release()
                    try:
                        self._run(batch)
                    finally:
                        self._cv.acquire()
                finally:
                    self._leader = False
                    self._cv.notify_all()
        for c in chunks:
            if c.error is not None:
                raise c.error
        return [c.result for c in chunks]

    def _gather(self) -> list[Chunk]:
        """(Holding the condition) wait for the other active threads' calls, up to max_wait; take
        what is pending."""
        deadline = time.monotonic() + self.max_wait
        while True:
            now = time.monotonic()
            for t in [t for t, s in self._seen.items() if now - s > self.active_window]:
                del self._seen[t]
            waiting = {c.client for c in self._pending}
            if set(self._seen) <= waiting or now >= deadline:
                break
            self._cv.wait(deadline - now)
        batch, self._pending = self._pending, []
        return batch

    def _run(self, batch: list[Chunk]) -> None:
        groups: dict = {}
        for c in batch:
            groups.setdefault(c.key(), []).append(c)
        for group in groups.values():
            part, rows = [], 0
            for c in group:
                if part and rows + len(c.origins) > self.max_rows:
                    self._call(part)
                    part, rows = [], 0
                part.append(c)
                rows += len(c.origins)
            self._call(part)

    def _call(self, part: list[Chunk]) -> None:
        try:
            ctxs = list({id(c.context): c.context for c in part}.values())
            k_of = {id(x): k for k, x in enumerate(ctxs)}
            K = _bucket(len(ctxs), CONTEXT_BUCKETS)
            ctxs_p = ctxs + [ctxs[0]] * (K - len(ctxs))
            origins = np.concatenate([c.origins for c in part])
            models = np.concatenate([np.full(len(c.origins), c.model, np.int32) for c in part])
            contexts = np.concatenate([np.full(len(c.origins), k_of[id(c.context)], np.int32) for c in part])
            total = len(origins)
            nb = R.batch_bucket(total)
            # joined, padded with copies of the first row (their counts are dropped)
            depth, poses = join_rows([c.depth for c in part], nb), join_rows([c.poses for c in part], nb)
            if nb > total:
                origins = np.concatenate([origins, np.repeat(origins[:1], nb - total, 0)])
                models = np.concatenate([models, np.repeat(models[:1], nb - total)])
                contexts = np.concatenate([contexts, np.zeros(nb - total, np.int32)])

            def stack(name):
                xs = [getattr(x, name) for x in ctxs_p]
                return xs[0][None] if K == 1 else jnp.stack(xs)

            c0 = ctxs[0]
            out = C.edge_counts(
                depth, to_device(origins), poses, to_device(models), to_device(contexts),
                {"points": stack("points"), "valid": stack("valid")}, {"depth": stack("depth"), "residual": stack("residual")},
                self.bank(), to_device(np.stack([x.params for x in ctxs_p]).astype(np.float32)),
                roi=tuple(depth.shape[1:]), radius=c0.radius, pad=c0.pad,
            )  # fmt: skip
            out = np.asarray(out).astype(np.int64)
            s = 0
            for c in part:
                c.result = out[s : s + c.n]
                s += len(c.origins)
            real = sum(c.n for c in part)
            clients = len({c.client for c in part})
            self.stats["device_calls"] += 1
            self.stats["candidates"] += real
            if clients > 1:
                self.stats["coalesced_calls"] += 1
            self.stats["max_rows"] = max(self.stats["max_rows"], real)
            self._shapes.add((tuple(depth.shape), K, c0.radius, tuple(c0.points.shape)))
            self.stats["shapes"] = len(self._shapes)
            if self.on_call is not None:
                self.on_call(real, len(part), clients)
        except BaseException as e:  # every waiting caller gets the error, none hangs
            for c in part:
                c.error = e
