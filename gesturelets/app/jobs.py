"""Background jobs: a queue, a few runner threads, and one worker PROCESS per job (multiprocessing
"spawn"), so a crashing decoder or a runaway training run never takes the server down.

The runner thread reads progress from the worker's pipe, writes it to storage (throttled) and
publishes every change to :class:`JobHub` subscribers (``/ws/jobs``). Cancel sets an event the worker
polls; a worker that does not stop within the grace period is terminated.
"""
from __future__ import annotations

import asyncio
import logging
import multiprocessing as mp
import queue
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from gesturelets.app import metrics
from gesturelets.app.storage import JobRecord, Storage

log = logging.getLogger("gesturelets.jobs")
#: Worker processes come from a clean "forkserver" (never a fork of the threaded server) that has
#: imported the heavy libraries once, so a job starts in milliseconds instead of re-importing numpy,
#: OpenCV and onnxruntime; each job still gets its own process. "spawn" where there is no forkserver.
PRELOAD = ["gesturelets.app.worker", "gesturelets.app.streaming.reader", "numpy", "gesturelets.skeletons.sequence_file",
           "gesturelets.recognition.datasets",
           "gesturelets.recognition.training", "gesturelets.recognition.model_io", "gesturelets.inference.pipeline",
           "gesturelets.inference.models", "gesturelets.inference.sources"]


def _context(method: str | None = None):
    method = method or ("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    return ctx


_CTX = _context()
_DB_WRITE_INTERVAL_S = 0.25
SHUTDOWN = "interrupted: the server was shut down (SIGTERM or Ctrl-C) while it ran; start it again"


def worker_context():
    """The multiprocessing context every worker process comes from (also the sources' readers)."""
    return _CTX


class WorkerFailed(Exception):
    """A one-off worker task (:func:`run_in_worker`) failed; the message says why."""


def run_in_worker(task: str, payload: dict, timeout_s: float, memory_bytes: int | None = None) -> dict:
    """Run one task of ``app/worker.py`` in its own worker process and wait for its result (blocking:
    call it from a thread). The process may take ``memory_bytes`` more memory than it starts with and
    is killed after ``timeout_s``. Raises :class:`WorkerFailed`."""
    from gesturelets.app import worker

    parent, child = _CTX.Pipe(duplex=False)
    cancel = _CTX.Event()  # held until the end: the child unpickles it after start() dropped the args
    proc = _CTX.Process(target=worker.run, args=(task, payload, child, cancel, memory_bytes),
                        name=f"gesturelets-{task}", daemon=True)
    proc.start()
    child.close()
    deadline = time.monotonic() + timeout_s
    outcome = None
    try:
        while outcome is None and time.monotonic() < deadline:
            if parent.poll(min(0.5, max(0.0, deadline - time.monotonic()))):
                try:
                    msg = parent.recv()
                except (EOFError, OSError):
                    break
                if msg[0] != "progress":
                    outcome = msg
            elif not proc.is_alive() and not parent.poll(0):
                break
    finally:
        parent.close()
        proc.join(0 if outcome is None else 5)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
        del cancel
    if outcome is None:
        if proc.exitcode is None or time.monotonic() >= deadline:
            raise WorkerFailed(f"it took longer than {timeout_s:g} s")
        raise WorkerFailed(f"the worker process crashed ({_describe_exit(proc.exitcode)})")
    if outcome[0] == "done":
        return outcome[1]
    raise WorkerFailed(str(outcome[1]))


class JobHub:
    """Fan-out of job updates to asyncio subscribers (thread-safe publish)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = []

    def subscribe(self) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(maxsize=1000)
        with self._lock:
            self._subs.append((asyncio.get_running_loop(), q))
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        with self._lock:
            self._subs = [(lp, qq) for lp, qq in self._subs if qq is not q]

    def publish(self, job: JobRecord) -> None:
        with self._lock:
            subs = list(self._subs)
        for loop, q in subs:
            def put(q=q, job=job):
                if q.full():
                    try:
                        q.get_nowait()
                    except asyncio.QueueEmpty:
                        pass
                q.put_nowait(job)
            try:
                loop.call_soon_threadsafe(put)
            except RuntimeError:  # loop closed
                self.unsubscribe(q)


@dataclass
class JobSpec:
    job_id: str
    task: str
    payload: dict
    on_done: Callable[[dict], dict | None] | None = None  # runs in the runner thread; returns the job result
    on_fail: Callable[[str, str], None] | None = None       # (state, error) for failed / cancelled
    on_progress: Callable[[float, str], None] | None = None
    what: str = ""


@dataclass
class _Running:
    spec: JobSpec
    cancel: Any = None
    process: Any = None
    cancel_requested: bool = False
    cancel_time: float = 0.0


def lane_of(task: str) -> str:
    return "extract" if task in ("extract", "import") else "compute"


class JobManager:
    def __init__(self, storage: Storage, hub: JobHub, max_jobs: int = 1, cancel_grace_s: float = 5.0):
        self.storage, self.hub = storage, hub
        self.cancel_grace_s = cancel_grace_s
        # two lanes, so a long training run never holds up the extraction of a freshly uploaded clip
        self._queues: dict[str, queue.Queue[JobSpec | None]] = {"extract": queue.Queue(), "compute": queue.Queue()}
        self._lock = threading.Lock()
        self._running: dict[str, _Running] = {}
        self._queued: dict[str, JobSpec] = {}
        self._stopping = False
        self._threads = [threading.Thread(target=self._loop, args=(q,), name=f"job-{lane}-{i}", daemon=True)
                         for lane, q in self._queues.items() for i in range(max_jobs)]
        for t in self._threads:
            t.start()
        # the forkserver (one start, the heavy imports) comes up now, not when the first job waits for it
        # (a first training sat at "starting a worker process" for as long as that took)
        if _CTX.get_start_method() == "forkserver":
            threading.Thread(target=_start_forkserver, name="job-forkserver", daemon=True).start()

    # -- public ---------------------------------------------------------------------------------------
    def submit(self, spec: JobSpec) -> None:
        with self._lock:
            self._queued[spec.job_id] = spec
        self._queues[lane_of(spec.task)].put(spec)
        self._publish(self.storage.get_job(spec.job_id))

    def cancel(self, job_id: str) -> JobRecord:
        """Cancel a queued or running job; returns the job (state may still be 'running' for a
        moment while the worker stops)."""
        with self._lock:
            spec = self._queued.pop(job_id, None)
            run = self._running.get(job_id)
            if run is not None:
                run.cancel_requested = True
                run.cancel_time = time.monotonic()
                if run.cancel is not None:
                    run.cancel.set()
        if spec is not None:
            job = self.storage.update_job(job_id, state="cancelled", message="cancelled before it started",
                                          error="cancelled by the user")
            if spec.on_fail:
                spec.on_fail("cancelled", "cancelled by the user")
            self._publish(job)
            return job
        if run is not None:
            job = self.storage.update_job(job_id, message="cancelling")
            self._publish(job)
            return job
        return self.storage.get_job(job_id)

    def worker_pids(self) -> dict[str, int]:
        with self._lock:
            return {k: r.process.pid for k, r in self._running.items() if r.process is not None and r.process.pid}

    def shutdown(self, timeout: float = 5.0) -> None:
        self._stopping = True
        with self._lock:
            runs = list(self._running.values())
        for r in runs:
            if r.cancel is not None:
                r.cancel.set()
        for q in self._queues.values():
            for _ in range(len(self._threads)):
                q.put(None)
        deadline = time.monotonic() + timeout
        for r in runs:
            p = r.process
            if p is not None:
                p.join(max(0.0, deadline - time.monotonic()))
                if p.is_alive():
                    p.kill()
        for t in self._threads:
            t.join(max(0.1, deadline - time.monotonic()))

    # -- internals ------------------------------------------------------------------------------------
    def _publish(self, job: JobRecord) -> None:
        self.hub.publish(job)

    def _loop(self, q: "queue.Queue[JobSpec | None]") -> None:
        while True:
            spec = q.get()
            if spec is None or self._stopping:
                return
            with self._lock:
                if self._queued.pop(spec.job_id, None) is None:
                    continue  # cancelled while queued
                run = _Running(spec=spec)
                self._running[spec.job_id] = run
            try:
                self._run(run)
            except Exception as e:  # never let a runner thread die
                log.exception("job %s: runner failed", spec.job_id)
                self._finish(run, "failed", f"internal error while running the job: {type(e).__name__}: {e}")
            finally:
                with self._lock:
                    self._running.pop(spec.job_id, None)

    def _finish(self, run: _Running, state: str, error: str | None, result: dict | None = None,
                message: str | None = None) -> None:
        spec = run.spec
        if state != "succeeded" and spec.on_fail:
            try:
                spec.on_fail(state, error or state)
            except Exception:
                log.exception("job %s: on_fail failed", spec.job_id)
        fields: dict[str, Any] = {"state": state, "error": error, "message": message or state}
        if result is not None:
            fields["result"] = result
        if state == "succeeded":
            fields["progress"] = 1.0
        job = self.storage.update_job(spec.job_id, **fields)
        self._publish(job)

    def _run(self, run: _Running) -> None:
        spec = run.spec
        if self._stopping:
            return
        parent, child = _CTX.Pipe(duplex=False)
        cancel = _CTX.Event()
        from gesturelets.app import worker
        proc = _CTX.Process(target=worker.run, args=(spec.task, spec.payload, child, cancel),
                            name=f"gesturelets-{spec.task}-{spec.job_id}", daemon=True)
        with self._lock:
            run.cancel, run.process = cancel, proc
            if run.cancel_requested:
                cancel.set()
        job = self.storage.update_job(spec.job_id, state="running", message="starting a worker process", progress=0.0)
        self._publish(job)
        proc.start()
        child.close()
        outcome: tuple | None = None
        last_write = 0.0
        pending: tuple[float, str] | None = None
        try:
            while True:
                if parent.poll(0.2):
                    try:
                        msg = parent.recv()
                    except (EOFError, OSError):
                        msg = None
                    if msg is None:
                        break
                    if msg[0] == "progress":
                        pending = (float(msg[1]), str(msg[2] or "running"))
                    else:
                        outcome = msg
                        break
                elif not proc.is_alive():
                    # drain anything sent just before exit
                    if parent.poll(0):
                        continue
                    break
                if run.cancel_requested and time.monotonic() - run.cancel_time > self.cancel_grace_s:
                    proc.terminate()
                    outcome = ("cancelled", "cancelled by the user (worker stopped)")
                    break
                now = time.monotonic()
                if pending is not None and now - last_write >= _DB_WRITE_INTERVAL_S:
                    frac, message = pending
                    pending = None
                    last_write = now
                    job = self.storage.update_job(spec.job_id, progress=frac, message=message)
                    if spec.on_progress:
                        spec.on_progress(frac, message)
                    self._publish(job)
        finally:
            parent.close()
        proc.join(10)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
        if outcome is None:
            code = proc.exitcode
            if run.cancel_requested:
                outcome = ("cancelled", "cancelled by the user")
            elif self._stopping:
                outcome = ("error", SHUTDOWN)
            else:
                how = _describe_exit(code)
                outcome = ("error", f"the {spec.task} worker process crashed ({how}){' while ' + spec.what if spec.what else ''}; "
                                    f"the server is unaffected. If the file is damaged, re-encode or re-export it "
                                    f"and upload it again")
        kind = outcome[0]
        if kind == "done":
            result = outcome[1]
            try:
                final = spec.on_done(result) if spec.on_done else result
            except Exception as e:
                log.exception("job %s: finishing failed", spec.job_id)
                self._finish(run, "failed", f"could not store the job's result: {type(e).__name__}: {e}")
                return
            self._finish(run, "succeeded", None, result=final if final is not None else {}, message="done")
        elif kind == "cancelled" and self._stopping and not run.cancel_requested:
            self._finish(run, "failed", SHUTDOWN, message="interrupted")  # the worker obeyed the shutdown
        elif kind == "cancelled":
            self._finish(run, "cancelled", "cancelled by the user", message="cancelled")
        else:
            self._finish(run, "failed", str(outcome[1]), message="failed")


def _start_forkserver() -> None:
    from multiprocessing import forkserver
    try:
        forkserver.ensure_running()
    except Exception as e:  # noqa: BLE001 - the first job starts it then, and says why it cannot
        log.warning("could not start the job forkserver early: %s", e)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "it did not exit"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def refresh_job_metrics(storage: Storage) -> None:
    metrics.JOBS.clear()
    for kind in ("extract", "train", "evaluate"):
        for state in ("queued", "running", "succeeded", "failed", "cancelled"):
            metrics.JOBS.labels(kind=kind, state=state).set(0)
    for kind, state, n in storage.job_counts():
        metrics.JOBS.labels(kind=kind, state=state).set(n)
