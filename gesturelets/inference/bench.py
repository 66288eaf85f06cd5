"""End-to-end pose timing: decode + preprocess + network + postprocess + tracking, per model,
all models in ONE run, interleaved frame by frame (each frame is decoded once and handed to every
model; which model goes first rotates every frame) so that a busy machine hurts all models alike.

A model's end-to-end time for a frame counts the decode too: a deployment running only that model
would decode every frame itself.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

STAGES = ("decode", "preprocess", "network", "postprocess", "tracking", "total")


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    return {"mean": round(float(a.mean()), 2), "p50": round(float(np.percentile(a, 50)), 2),
            "p95": round(float(np.percentile(a, 95)), 2)}


def _loadavg() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _tracker_for(joint_set: str):
    try:
        from gesturelets.inference.tracker import Tracker
    except ImportError:  # tracker module not present in this checkout
        return None
    return Tracker(joint_set=joint_set)


class _Video:
    """Decoded frames of a video file, looping when more frames are asked for than it has."""

    def __init__(self, path: Path, frame_size: tuple[int, int] | None):
        import cv2

        self._cv2 = cv2
        self.path = path
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise ValueError(f"cannot open video {path}")
        self.frame_size = frame_size

    def read(self) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        ok, frame = self.cap.read()
        if not ok:
            self.cap.release()
            self.cap = self._cv2.VideoCapture(str(self.path))
            t0 = time.perf_counter()
            ok, frame = self.cap.read()
            if not ok:
                raise ValueError(f"{self.path}: no decodable frames")
        if self.frame_size is not None and (frame.shape[1], frame.shape[0]) != self.frame_size:
            # a camera asked for this resolution; converting here is charged to decoding
            frame = self._cv2.resize(frame, self.frame_size, interpolation=self._cv2.INTER_AREA)
        return frame, (time.perf_counter() - t0) * 1000.0

    def close(self):
        self.cap.release()


def run_bench(models: list, video: str | Path, frames: int = 200, warmup: int = 10,
              frame_size: tuple[int, int] | None = None,
              progress: Callable[[int, int], None] | None = None, labels: list[str] | None = None) -> dict:
    """Time every model on the same frames; returns the JSON-able result (see module doc).

    ``labels`` name the models in the result (default: their names; give labels to run one
    model at two sizes).
    """
    if not models:
        raise ValueError("no models to benchmark")
    labels = list(labels) if labels else [m.name for m in models]
    if len(labels) != len(models) or len(set(labels)) != len(labels):
        raise ValueError("one distinct label per model needed")
    video = Path(video)
    if not video.is_file():
        raise FileNotFoundError(f"video not found: {video}")
    src = _Video(video, frame_size)
    trackers = [_tracker_for(m.joint_set) for m in models]
    times = [{s: [] for s in STAGES} for _ in models]
    people = [[] for _ in models]
    cpu = [[] for _ in models]      # process CPU ms per frame, preprocess..tracking (all threads)
    load_start = _loadavg()
    tensor = [None] * len(models)
    frame_shape = None
    try:
        for i in range(warmup + frames):
            frame, decode_ms = src.read()
            frame_shape = frame.shape
            n = len(models)
            for k in range(n):
                j = (i + k) % n
                model, tracker = models[j], trackers[j]
                c0 = time.process_time()
                t0 = time.perf_counter()
                x, lb = model.preprocess(frame)
                t1 = time.perf_counter()
                raw = model.infer(x)
                t2 = time.perf_counter()
                found = model.postprocess(raw, lb)
                t3 = time.perf_counter()
                if tracker is not None:
                    tracker.update(found, i)
                t4 = time.perf_counter()
                c4 = time.process_time()
                if i < warmup:
                    continue
                tensor[j] = (lb.tensor_width, lb.tensor_height)
                stage = {"decode": decode_ms, "preprocess": (t1 - t0) * 1e3, "network": (t2 - t1) * 1e3,
                         "postprocess": (t3 - t2) * 1e3, "tracking": (t4 - t3) * 1e3}
                stage["total"] = sum(stage.values())
                for s, v in stage.items():
                    times[j][s].append(v)
                people[j].append(len(found))
                cpu[j].append((c4 - c0) * 1e3)
            if progress:
                progress(i + 1, warmup + frames)
    finally:
        src.close()
    result: dict = {"video": str(video), "frames": frames, "frame": f"{frame_shape[1]}x{frame_shape[0]}",
                    "tracking": all(t is not None for t in trackers), "cores": os.cpu_count(),
                    "load": [load_start, _loadavg()], "models": {}}
    for j, model in enumerate(models):
        st = {s: _stats(times[j][s]) for s in STAGES}
        result["models"][labels[j]] = {
            "model": model.name,
            "size": f"{model.size[0]}x{model.size[1]}",
            "tensor": f"{tensor[j][0]}x{tensor[j][1]}",
            "fps": round(1000.0 / st["total"]["mean"], 2),
            "people": round(float(np.mean(people[j])), 2),
            "ms": st,
            # CPU time the process spent on this model per frame (decode excluded); wall time far
            # above it means the machine was busy with something else
            "cpu_ms": _stats(cpu[j]),
        }
    names = labels
    if len(names) > 1:
        base = result["models"][names[0]]["fps"]
        result["ratio"] = {f"{names[0]}/{n}": round(base / result["models"][n]["fps"], 2) for n in names[1:]}
    return result


def format_table(result: dict) -> str:
    """A plain-text table: one row per model and stage (ms mean / p50 / p95)."""
    width = max(10, *(len(n) for n in result["models"]))
    lines = [f"video {result['video']} ({result['frame']}), {result['frames']} frames, interleaved"
             + ("" if result.get("tracking") else " (no tracker available)"),
             f"{'model':<{width}} {'tensor':<9} {'stage':<12} {'mean':>8} {'p50':>8} {'p95':>8}"]
    for name, r in result["models"].items():
        for s in STAGES:
            m = r["ms"][s]
            lines.append(f"{name:<{width}} {r['tensor']:<9} {s:<12} {m['mean']:8.2f} {m['p50']:8.2f} {m['p95']:8.2f}")
        lines.append(f"{name:<{width}} {'':<9} {'fps':<12} {r['fps']:8.2f}   people/frame {r['people']:.2f}, "
                     f"CPU {r['cpu_ms']['p50']:.1f} ms/frame (p50, without decode)")
    for k, v in result.get("ratio", {}).items():
        lines.append(f"speed ratio {k}: {v:.2f}x")
    if result.get("load") and result["load"][0] is not None:
        lines.append(f"load average {result['load'][0]} -> {result['load'][1]} on {result['cores']} cores")
    return "\n".join(lines)
