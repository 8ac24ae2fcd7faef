"""The scorer over HTTP: a search loop elsewhere (perch_jax_client.RemoteScorer) calls the
Scorer interface of a scorer here, one POST per call, in the wire form of perch_jax_client.wire.

Each client opens a session (its own Scorer: models, scenes and candidate sets of one search
loop; its scoring shares the device calls of the service's other searches); calls name a session and one method of perch_jax_client.wire.SCORER_METHODS. Models come from the model store:
``add_model`` takes a stored model's id and the id the client knows it by.
"""

from __future__ import annotations

import collections
import threading
import uuid

from perch_jax.errors import InputError, NotFoundError


class Sessions:
    """At most ``capacity`` open sessions, the least recently used closed first."""

    def __init__(self, capacity: int, models, new_scorer):
        self.capacity, self.models, self.new_scorer = capacity, models, new_scorer
        self._s: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()

    def open(self) -> str:
        sid = "r-" + uuid.uuid4().hex[:16]
        with self._lock:
            self._s[sid] = self.new_scorer()
            while len(self._s) > self.capacity:
                self._s.popitem(last=False)
        return sid

    def close(self, sid: str) -> None:
        with self._lock:
            if self._s.pop(sid, None) is None:
                raise NotFoundError("session", sid)

    def get(self, sid: str):
        with self._lock:
            if sid not in self._s:
                raise NotFoundError("session", sid)
            self._s.move_to_end(sid)
            return self._s[sid]

    def call(self, sid: str, method: str, body: dict, max_elements: int):
        """The wire form of ``scorer.method(*args, **kwargs)``; InputError for what does not decode."""
        from perch_jax_client import wire

        scorer = self.get(sid)
        try:
            args = wire.decode(body.get("args", []), max_elements)
            kwargs = wire.decode(body.get("kwargs", {}), max_elements)
        except (ValueError, TypeError, KeyError) as e:
            raise InputError("args", f"cannot decode: {e}") from None
        if not isinstance(args, list) or not isinstance(kwargs, dict):
            raise InputError("args", "args must be a list and kwargs an object")
        if method == "add_model":
            if len(args) != 2 or kwargs:
                raise InputError("args", "add_model takes (stored model id, the client's model id)")
            return scorer.add_model(self.models.get(args[0]), str(args[1]))
        if method not in wire.SCORER_METHODS:
            raise NotFoundError("method", method)
        try:
            out = getattr(scorer, method)(*args, **kwargs)
        except TypeError as e:  # wrong arguments for the method
            raise InputError("args", str(e)) from None
        return wire.encode(out)
