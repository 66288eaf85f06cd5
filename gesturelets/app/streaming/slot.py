"""Latest frame wins: the one-item slot between a stream's reader and its processing."""
from __future__ import annotations

import asyncio
from typing import Any, Callable


class LatestSlot:
    """At most one pending item: :meth:`put` replaces a waiting item (counted in :attr:`dropped`).

    Event-loop only; a thread hands items over with ``loop.call_soon_threadsafe(slot.put, item)``.
    ``merge(old, new)`` may carry something of a replaced item into its replacement.
    """

    def __init__(self, merge: Callable[[Any, Any], Any] | None = None,
                 on_drop: Callable[[], None] | None = None) -> None:
        self._item: Any = None
        self._closed = False
        self._event = asyncio.Event()
        self._merge = merge
        self._on_drop = on_drop
        self.dropped = 0

    def put(self, item: Any) -> bool:
        if self._closed:
            return False
        replaced = self._item is not None
        if replaced:
            self.dropped += 1
            if self._merge is not None:
                item = self._merge(self._item, item)
            if self._on_drop is not None:
                self._on_drop()
        self._item = item
        self._event.set()
        return replaced

    async def wait(self) -> bool:
        """Until an item waits (True) or the slot is closed (False); the item stays in the slot."""
        while self._item is None:
            if self._closed:
                return False
            self._event.clear()
            await self._event.wait()
        return True

    def take(self) -> Any:
        """The waiting item (None if there is none), taken out of the slot."""
        item, self._item = self._item, None
        return item

    async def get(self) -> Any:
        """The next item, or None once closed."""
        return self.take() if await self.wait() else None

    def close(self) -> None:
        self._closed = True
        self._item = None
        self._event.set()

    @property
    def closed(self) -> bool:
        return self._closed
