"""The frame scheduler of live streams: real worker threads, real latest-frame slots on a real event
loop. The worker function holds a frame back on a threading event where a test needs a worker busy,
so the order checked is the scheduler's, never a race of timings. (The same on a real server, with
real frames and MoveNet: tests/test_streaming.py.)"""
from __future__ import annotations

import asyncio
import threading

import pytest

from gesturelets.app.streaming.scheduler import FrameScheduler
from gesturelets.app.streaming.slot import LatestSlot

GUARD_S = 30.0  # a failure guard for waits that must end at once; never a timing assertion


async def until(predicate) -> None:
    """Let the event loop and the workers run until ``predicate()`` holds."""
    for _ in range(int(GUARD_S / 0.002)):
        if predicate():
            return
        await asyncio.sleep(0.002)
    raise AssertionError("the scheduler never got there")


def test_workers_go_round_the_streams_that_have_a_frame():
    """One worker, three streams that always have a frame (one of them flooding): a strict rotation,
    the flooding stream gets no more turns than the others, its extra frames are dropped; every
    frame but the first started with another stream waiting (crowded)."""
    async def main():
        sched = FrameScheduler(1)
        slots = {name: LatestSlot() for name in "ABC"}
        order: list[str] = []
        crowded_flags: list[bool] = []

        async def stream(name: str) -> None:
            lane = sched.lane(slots[name])
            i = 0
            while len(order) < 30:
                for _ in range(6 if name == "A" else 1):  # A sends six frames for each of the others' one
                    slots[name].put((name, i))
                    i += 1
                done = await lane.next(lambda item, crowded: crowded_flags.append(crowded) or
                                       order.append(item[0]) or item)
                if done is None:
                    return
            slots[name].close()

        await asyncio.wait_for(asyncio.gather(*(stream(n) for n in "ABC")), GUARD_S)
        sched.close()
        assert sched.join(GUARD_S)
        return order, slots, crowded_flags

    order, slots, crowded = asyncio.run(main())
    assert order[:3] == ["A", "B", "C"]
    assert all(order[i] == order[i % 3] for i in range(len(order))), order
    assert slots["A"].dropped == 5 * order.count("A")
    assert crowded[0] is False and all(crowded[1:27]), crowded


def test_the_frame_taken_is_the_newest_when_a_worker_frees():
    """Two workers held by X and Y; Z's frames 0..4 arrive meanwhile (Z queued at frame 0): when a
    worker frees it runs Z's frame 4, and 0..3 are counted dropped."""
    async def main():
        sched = FrameScheduler(2)
        gates = {"X": threading.Event(), "Y": threading.Event()}
        started: list = []
        ran: list = []

        def work(item, crowded):
            started.append(item)
            if item[0] in gates:
                assert gates[item[0]].wait(GUARD_S)
            ran.append(item)
            return item

        slots = {name: LatestSlot() for name in "XYZ"}
        lanes = {name: sched.lane(slot) for name, slot in slots.items()}
        slots["X"].put(("X", 0))
        slots["Y"].put(("Y", 0))
        x = asyncio.ensure_future(lanes["X"].next(work))
        y = asyncio.ensure_future(lanes["Y"].next(work))
        await until(lambda: len(started) == 2)  # both workers busy
        slots["Z"].put(("Z", 0))
        z = asyncio.ensure_future(lanes["Z"].next(work))
        await until(lambda: sched.waiting == 1)  # Z queued, holding frame 0 in its slot
        for i in range(1, 5):
            slots["Z"].put(("Z", i))
        assert sched.busy == 2 and not z.done()
        gates["X"].set()
        done_z = await asyncio.wait_for(z, GUARD_S)
        gates["Y"].set()
        done_x, done_y = await asyncio.wait_for(asyncio.gather(x, y), GUARD_S)
        sched.close()
        assert sched.join(GUARD_S)
        return done_x, done_y, done_z, slots["Z"].dropped, ran

    done_x, done_y, done_z, dropped, ran = asyncio.run(main())
    assert done_z.item == ("Z", 4) and done_z.result() == ("Z", 4)
    assert dropped == 4
    assert ran.count(("Z", 4)) == 1 and not any(item[0] == "Z" and item[1] < 4 for item in ran)
    assert {done_x.worker, done_y.worker} == {0, 1}
    # nothing else waited for a worker when X, Y, Z started (Z was the only one waiting)
    assert (done_x.crowded, done_y.crowded, done_z.crowded) == (False, False, False)


def test_frames_of_two_streams_run_at_once():
    """Two workers: two streams' frames are inside the worker function together (a barrier of two
    that one worker alone could never pass)."""
    async def main():
        sched = FrameScheduler(2)
        barrier = threading.Barrier(2, timeout=GUARD_S)
        slots = [LatestSlot(), LatestSlot()]
        for i, slot in enumerate(slots):
            slot.put(i)

        def work(item, crowded):
            barrier.wait()  # raises BrokenBarrierError unless the other frame gets here too
            return item

        results = await asyncio.gather(*(sched.lane(s).next(work) for s in slots))
        sched.close()
        assert sched.join(GUARD_S)
        return results

    results = asyncio.run(main())
    assert [r.error for r in results] == [None, None]
    assert sorted(r.worker for r in results) == [0, 1]
    assert [r.crowded for r in results] == [False, False]  # a worker was free for each


def test_each_stream_in_order_one_frame_at_a_time_none_twice():
    """Three workers, five streams sending 60 frames each as fast as the loop runs: per stream the
    processed frames are increasing, never two at once, no frame runs twice, and every frame is
    either processed or counted dropped."""
    async def main():
        sched = FrameScheduler(3)
        lock = threading.Lock()
        running: dict[int, int] = {}
        overlaps: list = []
        ran: list = []

        def work(item, crowded):
            stream, i = item
            with lock:
                running[stream] = running.get(stream, 0) + 1
                if running[stream] > 1:
                    overlaps.append(item)
            sum(range(2000))  # a little work, GIL held and released as in real frames
            with lock:
                running[stream] -= 1
                ran.append(item)
            return i

        slots = [LatestSlot() for _ in range(5)]

        async def sender(k: int) -> None:
            for i in range(60):
                slots[k].put((k, i))
                await asyncio.sleep(0)

        async def consumer(k: int) -> list[int]:
            lane = sched.lane(slots[k])
            got = []
            while True:
                done = await lane.next(work)
                if done is None:
                    return got
                got.append(done.result())
                if got[-1] == 59:
                    slots[k].close()

        senders = [asyncio.ensure_future(sender(k)) for k in range(5)]
        got = await asyncio.wait_for(asyncio.gather(*(consumer(k) for k in range(5))), GUARD_S)
        await asyncio.gather(*senders)
        sched.close()
        assert sched.join(GUARD_S)
        return got, [s.dropped for s in slots], ran, overlaps

    got, dropped, ran, overlaps = asyncio.run(main())
    assert overlaps == []
    assert len(ran) == len(set(ran))
    for k in range(5):
        assert got[k] == sorted(set(got[k])) and got[k][-1] == 59, got[k]
        assert len(got[k]) + dropped[k] == 60


def test_an_error_reaches_its_stream_and_the_worker_goes_on():
    async def main():
        sched = FrameScheduler(1)
        slot = LatestSlot()
        lane = sched.lane(slot)

        def work(item, crowded):
            if item == "bad":
                raise ValueError("a malformed frame")
            return item.upper()

        slot.put("bad")
        first = await lane.next(work)
        slot.put("good")
        second = await lane.next(work)
        sched.close()
        assert sched.join(GUARD_S)
        return first, second

    first, second = asyncio.run(main())
    assert first.item == "bad" and isinstance(first.error, ValueError)
    with pytest.raises(ValueError, match="malformed"):
        first.result()
    assert second.result() == "GOOD"


def test_close_answers_the_waiting_streams_and_the_workers_end():
    """Closing: a stream waiting for a worker gets None, the frame running finishes and is delivered,
    the workers end, a closed slot or scheduler ends a lane at once."""
    async def main():
        sched = FrameScheduler(1)
        gate = threading.Event()
        slots = [LatestSlot() for _ in range(3)]
        for i, slot in enumerate(slots):
            slot.put(i)

        def work(item, crowded):
            if item == 0:
                assert gate.wait(GUARD_S)
            return item

        running = asyncio.ensure_future(sched.lane(slots[0]).next(work))
        await until(lambda: sched.busy == 1)
        waiting = asyncio.ensure_future(sched.lane(slots[1]).next(work))
        await until(lambda: sched.waiting == 1)
        cancelled = asyncio.ensure_future(sched.lane(slots[2]).next(work))
        await until(lambda: sched.waiting == 2)
        cancelled.cancel()  # a stream that went away while queued gives its turn up
        await asyncio.gather(cancelled, return_exceptions=True)
        assert sched.waiting == 1
        sched.close()
        assert await asyncio.wait_for(waiting, GUARD_S) is None
        gate.set()
        done = await asyncio.wait_for(running, GUARD_S)
        ended = await asyncio.to_thread(sched.join, GUARD_S)
        after_close = await sched.lane(slots[2]).next(work)
        other = FrameScheduler(1)
        closed_slot = LatestSlot()
        closed_slot.close()
        closed_slot_result = await other.lane(closed_slot).next(work)
        other.close()
        assert other.join(GUARD_S)
        return done, ended, after_close, closed_slot_result, sched

    done, ended, after_close, closed_slot_result, sched = asyncio.run(main())
    assert done.result() == 0
    assert ended and not any(t.is_alive() for t in sched._threads)
    assert after_close is None and closed_slot_result is None
    with pytest.raises(ValueError, match="at least one worker"):
        FrameScheduler(0)
