"""Durable batch jobs: many frames estimated one after another, each frame's answer written to
SQLite (WAL) as it finishes.

A job is a list of frames, from a BOP folder under the data dir or uploaded with the job (kept
as JSON files beside the store). The worker (one thread: the device is one) takes the oldest
queued or running job and estimates its frames that have no result yet; a frame's result is one
row, inserted once (primary key job, frame), so a server killed at any moment and restarted
resumes its jobs without redoing finished frames or writing any twice. Cancelling marks the job;
the worker stops before its next frame.

Each start of a frame is counted before it runs (table ``attempts``): a frame that took the
server down ``MAX_ATTEMPTS`` times (out of memory, say) is recorded as failed instead of being
tried at every restart. Events of a running frame (anytime incumbents) go to table ``events``,
which the service streams (``GET /v1/jobs/{id}/events``).
"""

from __future__ import annotations

import json
import pathlib
import sqlite3
import threading
import time
import traceback
import uuid

from perch_jax.errors import Busy, InputError, NotFoundError, PerchError

MAX_ATTEMPTS = 3

STATES = ("queued", "running", "done", "cancelled", "failed")
SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
  id TEXT PRIMARY KEY, state TEXT NOT NULL, created REAL NOT NULL, updated REAL NOT NULL,
  spec TEXT NOT NULL, n_frames INTEGER NOT NULL, error TEXT
);
CREATE TABLE IF NOT EXISTS frames (
  job_id TEXT NOT NULL, idx INTEGER NOT NULL, ok INTEGER NOT NULL, result TEXT NOT NULL, seconds REAL NOT NULL,
  finished REAL NOT NULL, PRIMARY KEY (job_id, idx)
);
CREATE TABLE IF NOT EXISTS attempts (job_id TEXT NOT NULL, idx INTEGER NOT NULL, n INTEGER NOT NULL, PRIMARY KEY (job_id, idx));
CREATE TABLE IF NOT EXISTS events (
  seq INTEGER PRIMARY KEY AUTOINCREMENT, job_id TEXT NOT NULL, idx INTEGER NOT NULL, kind TEXT NOT NULL, data TEXT NOT NULL,
  at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS events_of_job ON events (job_id, seq);
"""


class JobStore:
    """The jobs and their per-frame results in ``root``/jobs.sqlite3 (every call opens its own
    connection: safe from any thread)."""

    def __init__(self, root: pathlib.Path):
        self.root = pathlib.Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.path = self.root / "jobs.sqlite3"
        with self._db() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(SCHEMA)

    def _db(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        db.execute("PRAGMA synchronous=FULL")
        db.row_factory = sqlite3.Row
        return db

    def frames_dir(self, job_id: str) -> pathlib.Path:
        return self.root / "jobs" / job_id

    def create(self, spec: dict, frames: list[dict]) -> str:
        """A queued job of ``frames`` (each a JSON-able dict, written to disk before the job row
        exists: a job in the store always has its frames)."""
        jid = "j-" + uuid.uuid4().hex[:16]
        d = self.frames_dir(jid)
        d.mkdir(parents=True)
        for i, f in enumerate(frames):
            tmp = d / f".{i}.json.tmp"
            tmp.write_text(json.dumps(f))
            tmp.replace(d / f"{i}.json")
        now = time.time()
        with self._db() as db:
            db.execute("INSERT INTO jobs VALUES (?, 'queued', ?, ?, ?, ?, NULL)", (jid, now, now, json.dumps(spec), len(frames)))
        return jid

    def frame(self, job_id: str, idx: int) -> dict:
        return json.loads((self.frames_dir(job_id) / f"{idx}.json").read_text())

    def get(self, job_id: str) -> dict:
        with self._db() as db:
            row = db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None:
                raise NotFoundError("job_id", job_id)
            done = db.execute("SELECT COUNT(*), SUM(1 - ok) FROM frames WHERE job_id = ?", (job_id,)).fetchone()
        return {
            "id": row["id"], "state": row["state"], "created": row["created"], "updated": row["updated"],
            "frames": row["n_frames"], "frames_done": done[0], "frames_failed": done[1] or 0, "error": row["error"],
            "spec": json.loads(row["spec"]),
        }  # fmt: skip

    def list(self, limit: int = 100) -> list[dict]:
        with self._db() as db:
            ids = [r[0] for r in db.execute("SELECT id FROM jobs ORDER BY created DESC LIMIT ?", (limit,))]
        return [self.get(i) for i in ids]

    def results(self, job_id: str) -> list[dict]:
        self.get(job_id)
        with self._db() as db:
            rows = db.execute("SELECT idx, ok, result, seconds FROM frames WHERE job_id = ? ORDER BY idx", (job_id,)).fetchall()
        return [{"frame": r["idx"], "ok": bool(r["ok"]), "seconds": r["seconds"]} | json.loads(r["result"]) for r in rows]

    def done_frames(self, job_id: str) -> set[int]:
        with self._db() as db:
            return {r[0] for r in db.execute("SELECT idx FROM frames WHERE job_id = ?", (job_id,))}

    def record(self, job_id: str, idx: int, ok: bool, result: dict, seconds: float) -> None:
        """One frame's result, once: a second record of the same frame is ignored."""
        with self._db() as db:
            db.execute(
                "INSERT OR IGNORE INTO frames VALUES (?, ?, ?, ?, ?, ?)", (job_id, idx, int(ok), json.dumps(result), seconds, time.time())
            )
            db.execute("UPDATE jobs SET updated = ? WHERE id = ?", (time.time(), job_id))

    def begin_attempt(self, job_id: str, idx: int) -> int:
        """Count a start of frame ``idx``; returns how many starts it had before this one."""
        with self._db() as db:
            q = "INSERT INTO attempts VALUES (?, ?, 1) ON CONFLICT (job_id, idx) DO UPDATE SET n = n + 1 RETURNING n"
            return db.execute(q, (job_id, idx)).fetchone()[0] - 1

    def add_event(self, job_id: str, idx: int, kind: str, data: dict) -> None:
        with self._db() as db:
            db.execute(
                "INSERT INTO events (job_id, idx, kind, data, at) VALUES (?, ?, ?, ?, ?)",
                (job_id, idx, kind, json.dumps(data), time.time()),
            )

    def events(self, job_id: str, after: int = 0) -> list[dict]:
        """The job's events after sequence number ``after``: {seq, frame, kind, data}."""
        with self._db() as db:
            rows = db.execute(
                "SELECT seq, idx, kind, data FROM events WHERE job_id = ? AND seq > ? ORDER BY seq", (job_id, after)
            ).fetchall()
        return [{"seq": r["seq"], "frame": r["idx"], "kind": r["kind"], "data": json.loads(r["data"])} for r in rows]

    def set_state(self, job_id: str, state: str, error: str | None = None, only_from: tuple = ()) -> bool:
        """Set a job's state (only from the states ``only_from``, if given); whether it changed."""
        q = "UPDATE jobs SET state = ?, updated = ?, error = COALESCE(?, error) WHERE id = ?"
        args = [state, time.time(), error, job_id]
        if only_from:
            q += f" AND state IN ({','.join('?' * len(only_from))})"
            args += list(only_from)
        with self._db() as db:
            return db.execute(q, args).rowcount > 0

    def next_job(self) -> str | None:
        """The oldest job still to run (a running one first: it was interrupted)."""
        with self._db() as db:
            row = db.execute(
                "SELECT id FROM jobs WHERE state IN ('running', 'queued') ORDER BY state = 'queued', created LIMIT 1"
            ).fetchone()
        return None if row is None else row[0]

    def counts(self) -> dict:
        with self._db() as db:
            return {s: n for s, n in db.execute("SELECT state, COUNT(*) FROM jobs GROUP BY state")}


class Worker:
    """Runs the jobs of a store, one frame at a time, in a daemon thread.

    ``run_frame(spec, frame, emit) -> dict`` estimates one frame (the service's estimate);
    ``emit(kind, data)`` records an event of the frame. An InputError or other PerchError in a
    frame is that frame's failed result, not the job's; Busy (the device's queue is full) waits
    and tries the frame again.
    """

    def __init__(self, store: JobStore, run_frame, poll: float = 0.5):
        self.store, self.run_frame, self.poll = store, run_frame, poll
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.current: str | None = None
        self.thread = threading.Thread(target=self._loop, name="perch-jobs", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def wake(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def _loop(self) -> None:
        while not self._stop.is_set():
            jid = self.store.next_job()
            if jid is None:
                self._wake.wait(self.poll)
                self._wake.clear()
                continue
            self.current = jid
            try:
                self._run(jid)
            except Exception:  # the job, not the worker, fails
                self.store.set_state(jid, "failed", traceback.format_exc(limit=5), only_from=("queued", "running"))
            finally:
                self.current = None

    def _run(self, jid: str) -> None:
        if not self.store.set_state(jid, "running", only_from=("queued", "running")):
            return
        job = self.store.get(jid)
        done = self.store.done_frames(jid)
        for idx in range(job["frames"]):
            if idx in done:
                continue
            if self._stop.is_set() or self.store.get(jid)["state"] != "running":  # cancelled, or shutting down
                return
            before = self.store.begin_attempt(jid, idx)
            if before >= MAX_ATTEMPTS:
                msg = f"the server stopped {before} times while estimating this frame (out of memory?); not tried again"
                self.store.record(jid, idx, False, {"error": {"field": None, "message": msg}}, 0.0)
                continue
            t0 = time.perf_counter()

            def emit(kind, data, idx=idx):
                self.store.add_event(jid, idx, kind, data)

            while True:
                try:
                    result, ok = self.run_frame(job["spec"], self.store.frame(jid, idx), emit), True
                except Busy as e:
                    if self._stop.wait(e.retry_after):
                        return
                    continue
                except PerchError as e:
                    result, ok = {"error": {"field": getattr(e, "field", None), "message": str(e)}}, False
                break
            self.store.record(jid, idx, ok, result, time.perf_counter() - t0)
        self.store.set_state(jid, "done", only_from=("running",))


def check_state(state: str | None) -> None:
    if state is not None and state not in STATES:
        raise InputError("state", f"must be one of {STATES}, got {state!r}")
