"""The live gesture model: one holder object per app (``app.state.active_model``).

Streams read it once per frame::

    holder = app.state.active_model          # or request.app.state / websocket.app.state
    current = holder.current                  # ActiveModelRef | None (None: no model loaded)
    if current is not None and current.version != my_version:
        live.set_model(current.model, ...)       # switch at the next frame, keep the stream
        my_version = current.version

``activate`` replaces the reference atomically (one attribute assignment under a lock), so a reader
never sees half a switch, and no stream is dropped.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class ActiveModelRef:
    model_id: str
    name: str
    model: Any  # gesturelets.recognition.model_io.GestureModel
    version: int


class ActiveModel:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: ActiveModelRef | None = None
        self._version = 0
        self._listeners: list[Callable[[ActiveModelRef | None], None]] = []

    @property
    def current(self) -> ActiveModelRef | None:
        return self._current

    @property
    def model_id(self) -> str | None:
        cur = self._current
        return cur.model_id if cur else None

    def set(self, model_id: str, name: str, model: Any) -> ActiveModelRef:
        with self._lock:
            self._version += 1
            ref = ActiveModelRef(model_id=model_id, name=name, model=model, version=self._version)
            self._current = ref
            listeners = list(self._listeners)
        for fn in listeners:
            try:
                fn(ref)
            except Exception:  # a listener must never break activation
                pass
        return ref

    def clear(self) -> None:
        with self._lock:
            self._version += 1
            self._current = None

    def subscribe(self, fn: Callable[[ActiveModelRef | None], None]) -> None:
        """Optional push notification on every switch (the pull via ``current`` is enough)."""
        with self._lock:
            self._listeners.append(fn)
