"""The pose workers every stream's frames run on, and the order they run in.

A :class:`FrameScheduler` owns N worker threads (``GESTURE_STREAM_WORKERS``, default one per CPU
core). Frames of different streams run on them truly at once: onnxruntime, OpenCV and numpy's
heavy parts release the GIL. When frames wait for a worker, the stream service runs the pose
network in a session with one worker's share of the cores as intra-op threads, so N frames at once
fill N cores without their threads waiting on each other; otherwise in one with the default threads
(a lone stream's frame gets every core).

Each stream (a tablet connection or a server-side source) holds a :class:`Lane` on its
:class:`~gesturelets.app.streaming.slot.LatestSlot`. ``await lane.next(fn)`` waits until the slot
holds a frame and queues the lane; when a worker is free, the scheduler takes the slot's frame
*then* (the newest one: frames that arrived while the lane waited for a worker replaced it and are
counted as dropped) and runs ``fn(frame, crowded)`` on that worker, ``crowded`` saying that
frames of other lanes were still waiting for a worker then. Lanes are served first come, first
served, and a lane has at most one frame queued or running until its owner asks for the next, so
the workers go round the streams that have a frame: no stream waits behind another's backlog, a
stream's frames are processed one at a time and in order (its tracker and gesture detector see them
in order), and no frame is processed twice. The bookkeeping runs on the event loop; the worker
threads only run ``fn``.
"""
from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from gesturelets.app import metrics

if TYPE_CHECKING:
    from gesturelets.app.streaming.slot import LatestSlot

log = logging.getLogger("gesturelets.app.streaming")


@dataclass
class Processed:
    """A frame a worker ran ``fn`` on: what ``fn`` returned, or the exception it raised."""

    item: Any
    value: Any = None
    error: BaseException | None = None
    worker: int = 0  # which worker ran it
    crowded: bool = False  # frames of other lanes were waiting for a worker when it started

    def result(self) -> Any:
        """``fn``'s return value; raises what ``fn`` raised."""
        if self.error is not None:
            raise self.error
        return self.value


@dataclass
class _Request:
    lane: Lane
    fn: Callable[[Any, bool], Any]  # fn(item, crowded)
    future: asyncio.Future
    loop: asyncio.AbstractEventLoop


class Lane:
    """One stream's place in the scheduler's queue: its slot, and at most one frame at a time."""

    def __init__(self, scheduler: FrameScheduler, slot: LatestSlot) -> None:
        self.scheduler = scheduler
        self.slot = slot

    async def next(self, fn: Callable[[Any, bool], Any]) -> Processed | None:
        """The slot's next frame, run through ``fn(frame, crowded)`` on a free worker; None once the
        slot or the scheduler is closed. Cancelling the caller gives the lane's turn up (a frame already
        running finishes, its result is dropped)."""
        if not await self.slot.wait():
            return None
        return await self.scheduler._submit(self, fn)


class FrameScheduler:
    """N worker threads running the frames of every :class:`Lane`, round the lanes that have one."""

    def __init__(self, workers: int, name: str = "gesturelets-pose") -> None:
        if workers < 1:
            raise ValueError(f"a frame scheduler needs at least one worker, not {workers}")
        self.workers = workers
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._ready: deque[_Request] = deque()
        self._idle = workers
        self._closed = False
        self._threads = [threading.Thread(target=self._work, args=(i,), name=f"{name}-{i}", daemon=True)
                         for i in range(workers)]
        for t in self._threads:
            t.start()

    def lane(self, slot: LatestSlot) -> Lane:
        return Lane(self, slot)

    @property
    def busy(self) -> int:
        """Workers running a frame now."""
        return self.workers - self._idle

    @property
    def waiting(self) -> int:
        """Lanes with a frame, waiting for a worker."""
        return sum(1 for r in self._ready if not r.future.done())

    # -- event loop side ----------------------------------------------------------------------------
    async def _submit(self, lane: Lane, fn: Callable[[Any, bool], Any]) -> Processed | None:
        if self._closed:
            return None
        loop = asyncio.get_running_loop()
        request = _Request(lane, fn, loop.create_future(), loop)
        self._ready.append(request)
        self._dispatch()
        return await request.future

    def _dispatch(self) -> None:
        while self._idle and self._ready:
            request = self._ready.popleft()
            if request.future.done():  # its owner stopped waiting
                continue
            item = request.lane.slot.take()  # the newest frame, taken now
            if item is None:  # the slot was closed meanwhile
                request.future.set_result(None)
                continue
            crowded = any(not r.future.done() for r in self._ready)
            self._idle -= 1
            self._jobs.put((request, item, crowded))

    def _finished(self, request: _Request, done: Processed) -> None:
        self._idle += 1
        if not request.future.done():
            request.future.set_result(done)
        if not self._closed:
            self._dispatch()

    # -- worker threads -------------------------------------------------------------------------------
    def _work(self, index: int) -> None:
        frames = metrics.POSE_WORKER_FRAMES.labels(worker=str(index))
        while True:
            job = self._jobs.get()
            if job is None:
                return
            request, item, crowded = job
            try:
                done = Processed(item, request.fn(item, crowded), worker=index, crowded=crowded)
            except BaseException as e:  # noqa: BLE001 - handed to the lane's owner, who reports it
                done = Processed(item, error=e, worker=index)
            frames.inc()
            try:
                request.loop.call_soon_threadsafe(self._finished, request, done)
            except RuntimeError:  # the event loop is gone (shutdown)
                log.debug("frame finished after its event loop closed")

    # -- lifecycle --------------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop taking frames: waiting lanes get None, each worker ends after its current frame."""
        if self._closed:
            return
        self._closed = True
        while self._ready:
            request = self._ready.popleft()
            if not request.future.done():
                request.future.set_result(None)
        for _ in self._threads:
            self._jobs.put(None)

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the workers to end (after :meth:`close`); True if they all did."""
        deadline = None if timeout is None else time.monotonic() + timeout
        for t in self._threads:
            t.join(None if deadline is None else max(0.0, deadline - time.monotonic()))
        return not any(t.is_alive() for t in self._threads)

    @property
    def closed(self) -> bool:
        return self._closed
