"""Benchmark commands on real data: ``bench-gestures`` (a gesture model on real recordings of people
it never saw; the measurement itself is :mod:`gesturelets.recognition.benchmark`). Heavy imports
happen inside the command functions."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from gesturelets.app.errors import UserError

PKU_ARCHIVE = "pku_mmd/pku_mmd_train.tar.xz"
MSR_SCREEN = "msr_action3d/MSRAction3DSkeleton_20joints_screen.tar.gz"
NTU_SAMPLE = "ntu_rgbd/S001C001P001R001A001.skeleton"
VIDEOS = "videos"
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")
PARTS = ("pku", "msr", "ntu", "videos")
# the long side of the pose model's processing size for the "full size" video cell (the videos are
# 1280-1920 px wide; MoveNet at their own size would take minutes a clip on two cores)
FULL_SIDE = 640


def _default_data() -> Path:
    shared = os.environ.get("GESTURE_SHARED_DIR")
    return Path(shared) / "data" if shared else Path("..") / "shared" / "data"


def _processing_size(width: int, height: int, key: str) -> tuple[int, int]:
    """The pose model's processing size for a frame: 320x240 (``key`` "320x240") or FULL_SIDE on the
    long side, the frame's aspect kept (the pose model turns it to the frame's orientation)."""
    if key == "320x240":
        return 320, 240
    return FULL_SIDE, int(round(FULL_SIDE * min(width, height) / max(width, height)))


def video_skeletons(video: Path, key: str, cache: Path, pose_model: str = "movenet"):
    """The skeletons of a video through the live pose model at the size of ``key``, cached in
    ``cache`` under the video's name, size and modification time."""
    import cv2

    from gesturelets.skeletons.sequence_file import read_skeleton_file, write_skeleton_file

    cap = cv2.VideoCapture(str(video))
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    cap.release()
    if width <= 0 or height <= 0:
        raise UserError(f"{video}: not a readable video")
    size = _processing_size(width, height, key)
    st = video.stat()
    path = cache / "videos" / f"{video.stem}.{pose_model}.{size[0]}x{size[1]}.{st.st_size}-{int(st.st_mtime)}.json"
    if path.is_file():
        return read_skeleton_file(path)
    from gesturelets.inference.models import load_pose_model
    from gesturelets.inference.pipeline import extract_sequence

    print(f"bench-gestures: extracting {video.name} at {size[0]}x{size[1]} ({pose_model})", file=sys.stderr, flush=True)
    seq = extract_sequence(str(video), load_pose_model(pose_model, size=size))
    seq.meta["video"] = video.name
    path.parent.mkdir(parents=True, exist_ok=True)
    write_skeleton_file(seq, path)
    return seq


def _bench_gestures(args) -> int:
    from gesturelets.recognition import benchmark as B
    from gesturelets.recognition.datasets import load_msr_action3d, load_ntu_skeleton, load_pku_mmd
    from gesturelets.app.commands.gestures import open_model_or_fail, print_result

    data = Path(args.data) if args.data else _default_data()
    if not data.is_dir():
        raise UserError(f"--data {data}: no such folder (the real recordings: see the data README)")
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise UserError(f"--parts: unknown {', '.join(sorted(unknown))}; known: {', '.join(PARTS)}")
    model = open_model_or_fail(args.model)
    cache = Path(args.cache)

    def need(rel: str) -> Path:
        p = data / rel
        if not p.exists():
            raise UserError(f"{p}: missing (drop the part from --parts, or point --data at the real recordings)")
        return p

    loaders: dict = {}
    if "pku" in parts:
        archive = need(PKU_ARCHIVE)
        keep = [r for r in range(10_000) if B.pku_split(r) == args.split]
        loaders["pku"] = lambda: load_pku_mmd(archive, space="camera", recordings=keep)
    if "msr" in parts:
        msr = need(MSR_SCREEN)
        loaders["msr"] = lambda: load_msr_action3d(msr, mirror=True)
    if "ntu" in parts:
        ntu = need(NTU_SAMPLE)
        loaders["ntu"] = lambda: load_ntu_skeleton(ntu, space="camera")
    if "videos" in parts:
        folder = need(VIDEOS)
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES)
        if not files:
            raise UserError(f"{folder}: no videos ({', '.join(VIDEO_SUFFIXES)})")
        loaders["videos"] = {key: (lambda key=key: [video_skeletons(f, key, cache) for f in files])
                             for key in ("320x240", str(FULL_SIDE))}
    fps = [float(v) for v in args.fps.split(",") if v.strip()]
    conditions = B.benchmark_conditions(**loaders, split=args.split, fps_steps=fps, main_fps=args.main_fps)
    t0 = time.perf_counter()
    detect = B.model_detector(model)
    model_fps = None
    if args.at_model_rate:
        rates = (model.training or {}).get("fps") or []
        if len(rates) != 1:
            raise UserError(f"--at-model-rate: the model does not say the one frame rate it was trained at "
                            f"(training.fps: {rates!r})")
        model_fps = float(rates[0])
        detect = B.at_model_rate(detect, model_fps)

    def say(what):
        print(f"bench-gestures: {what} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    results = B.run_benchmark(detect, conditions, progress=say)
    for name, axes in results.items():
        for axis, cells in axes.items():
            for value, c in cells.items():
                rec = "-" if c["recall"] is None else f"{c['recall']:.2f} of {c['gestures']}"
                fpm = "-" if c["false_per_min"] is None else f"{c['false_per_min']:.2f}"
                lat = "-" if c["latency_s"] is None else f"{c['latency_s']:+.2f} s"
                print(f"  {name:13s} {axis:4s} {value:8s} recall {rec:12s} latency {lat:9s} false/min {fpm:6s} "
                      f"({c['negative_minutes']:.1f} min)", file=sys.stderr)
    doc = {"model": str(args.model or "default"), "model_name": model.name, "split": args.split,
           "at_model_rate": model_fps,
           "main_fps": args.main_fps, "headline": B.headline(results, args.main_fps), "results": results,
           "seconds": round(time.perf_counter() - t0, 1)}
    return print_result(doc, args.out)


def register(sub) -> None:
    p = sub.add_parser(
        "bench-gestures",
        help="a gesture model on real recordings of people it never saw (false events a minute, recall, latency)",
        description="Measure a gesture model on the real recordings (PKU-MMD, MSR Action3D, the NTU sample, real "
                    "videos through MoveNet) with fixed held-out splits, at several frame rates and image sizes. "
                    "The splits and the event rule are documented in gesturelets.recognition.benchmark. "
                    "The last line is one JSON object.")
    p.add_argument("--model", default=None, metavar="NAME|FOLDER",
                   help="a shipped model's name (research, synthetic) or a model folder (default: the default "
                        "shipped model)")
    p.add_argument("--data", default=None, help="the real recordings' folder (default: $GESTURE_SHARED_DIR/data "
                                                "or ../shared/data)")
    p.add_argument("--cache", default=".cache/bench-gestures",
                   help="folder for the skeletons extracted from the videos (reruns read them)")
    p.add_argument("--split", choices=["test", "validation"], default="test",
                   help="test: the held-out part (never tune on it); validation: the part to tune on")
    p.add_argument("--parts", default=",".join(PARTS), help=f"datasets to run (default {','.join(PARTS)})")
    p.add_argument("--fps", default="30,15,10,5", help="frame rates of the fps sweep")
    p.add_argument("--main-fps", type=float, default=15.0, dest="main_fps",
                   help="the frame rate of the size cells and the headline (default 15)")
    p.add_argument("--at-model-rate", action="store_true", dest="at_model_rate",
                   help="re-time every track to the frame rate the model was trained at before detection "
                        "(recognition.frame_rate; what the live detector should do)")
    p.add_argument("--out", default=None, help="also write the JSON result to this file")
    p.set_defaults(func=_bench_gestures)

