"""Does a GPU execution provider give the CPU's skeletons, and how fast?

``check_providers`` runs each pose model twice over the same frames: once on the CPU (the
reference) and once on the providers asked for (e.g. TensorRT fp16, then CUDA). It reports the
providers the session really uses (onnxruntime drops one that fails to initialise without an
error), frames a second for both, and how far the keypoints of the two runs lie apart, person by
person. fp16 moves joints by a pixel or so; a wrong pre- or postprocessing on a provider moves
them by tens, or changes the number of people found.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["check_providers", "keypoint_deviation", "format_report", "read_frames"]

#: joints below this score in either run are left out of the comparison (their position is a guess)
SCORE_FLOOR = 0.3


def _centre(box) -> np.ndarray:
    x0, y0, x1, y1 = box
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])


def keypoint_deviation(reference: list, other: list) -> tuple[list[float], bool]:
    """Pixel distances between the confident joints of two runs' people in one frame, each
    reference person paired with the nearest unpaired other one by box centre; and whether both
    found as many people."""
    distances: list[float] = []
    free = list(range(len(other)))
    for person in reference:
        if not free:
            break
        c = _centre(person.box)
        k = min(free, key=lambda j: float(np.linalg.norm(_centre(other[j].box) - c)))
        free.remove(k)
        a, b = person.keypoints, other[k].keypoints
        both = (a[:, 2] >= SCORE_FLOOR) & (b[:, 2] >= SCORE_FLOOR)
        distances += np.linalg.norm(a[both, :2] - b[both, :2], axis=1).tolist()
    return distances, len(reference) == len(other)


def _timed(model, frame) -> tuple[list, float, float]:
    t0 = time.perf_counter()
    tensor, lb = model.preprocess(frame)
    t1 = time.perf_counter()
    raw = model.infer(tensor)
    t2 = time.perf_counter()
    people = model.postprocess(raw, lb)
    return people, time.perf_counter() - t0, t2 - t1


def _short(provider: str) -> str:
    return provider.replace("ExecutionProvider", "").lower()


def check_providers(load: Callable[[str, object], object], names: list[str], providers: list[str],
                    frames: list[np.ndarray], tolerance_px: float = 3.0, warmup: int = 5) -> dict:
    """Compare each pose model (``load(name, execution)``) on ``providers`` against the CPU.

    ``frames`` are the test frames (the first ``warmup`` also warm both sessions up, untimed and
    uncompared: a TensorRT engine is built on the first run). A model passes when the session uses
    the first provider asked for, the 99th percentile of the joint distances is at most
    ``tolerance_px`` and both runs find as many people in at least 95 % of the frames."""
    from gesturelets.inference.sessions import ExecutionConfig

    if len(frames) <= warmup:
        raise ValueError(f"need more than {warmup} frames (the first {warmup} warm up)")
    wanted = ExecutionConfig.from_names(providers)
    result: dict = {"providers": list(providers), "frames": len(frames) - warmup, "tolerance_px": tolerance_px,
                    "models": {}}
    for name in names:
        reference = load(name, ExecutionConfig.from_names(["cpu"]))
        device = load(name, wanted)
        in_use = [_short(p) for p in device.session.get_providers()]
        for frame in frames[:warmup]:
            reference(frame)
            device(frame)
        distances: list[float] = []
        same_count = 0
        total = {"cpu": [], "device": []}
        network = {"cpu": [], "device": []}
        for frame in frames[warmup:]:
            ref_people, ref_total, ref_net = _timed(reference, frame)
            dev_people, dev_total, dev_net = _timed(device, frame)
            d, same = keypoint_deviation(ref_people, dev_people)
            distances += d
            same_count += same
            total["cpu"].append(ref_total)
            total["device"].append(dev_total)
            network["cpu"].append(ref_net)
            network["device"].append(dev_net)
        n = len(frames) - warmup
        p99 = float(np.percentile(distances, 99)) if distances else 0.0
        row = {
            "size": f"{device.size[0]}x{device.size[1]}",
            "providers_in_use": in_use,
            "uses_first_choice": in_use[0] == providers[0],
            "fps": {k: round(1.0 / float(np.mean(v)), 1) for k, v in total.items()},
            "network_ms": {k: round(1e3 * float(np.median(v)), 2) for k, v in network.items()},
            "joints_compared": len(distances),
            "deviation_px": {"median": round(float(np.median(distances)), 3) if distances else 0.0,
                             "p99": round(p99, 3), "max": round(float(max(distances, default=0.0)), 3)},
            "same_people_count": round(same_count / n, 3),
        }
        row["passed"] = bool(row["uses_first_choice"] and p99 <= tolerance_px and row["same_people_count"] >= 0.95)
        result["models"][name] = row
    result["passed"] = all(r["passed"] for r in result["models"].values())
    return result


def format_report(result: dict) -> str:
    lines = [f"{'model':10} {'size':8} {'in use':22} {'fps cpu':>8} {'fps dev':>8} {'net ms cpu/dev':>15} "
             f"{'dev px p99':>10} {'same n':>7}  ok"]
    for name, r in result["models"].items():
        lines.append(f"{name:10} {r['size']:8} {' -> '.join(r['providers_in_use']):22} {r['fps']['cpu']:8.1f} "
                     f"{r['fps']['device']:8.1f} {r['network_ms']['cpu']:7.2f}/{r['network_ms']['device']:<7.2f} "
                     f"{r['deviation_px']['p99']:10.3f} {r['same_people_count']:7.3f}  {'yes' if r['passed'] else 'NO'}")
    return "\n".join(lines)


def read_frames(video: str | Path, count: int, size: tuple[int, int] | None = None) -> list[np.ndarray]:
    """``count`` frames of ``video`` (looping a short clip), optionally resized to ``size``."""
    import cv2

    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise ValueError(f"cannot open video {video}")
    out: list[np.ndarray] = []
    try:
        while len(out) < count:
            ok, frame = cap.read()
            if not ok:
                if not out:
                    raise ValueError(f"video {video} has no frames")
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                continue
            out.append(cv2.resize(frame, size) if size else frame)
    finally:
        cap.release()
    return out
