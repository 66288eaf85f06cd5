"""Code that runs inside the job worker processes (multiprocessing "spawn"): clip extraction,
folder import, training, evaluation, and the check of an uploaded model archive (under a memory limit). Nothing here imports FastAPI; heavy libraries are imported
inside the tasks. A task talks to the server only through its pipe:

    ("progress", fraction 0..1, message)     any number of times
    ("done", result_dict)                    once, on success
    ("error", message)                       once, on a failure a person can act on
    ("cancelled", message)                   once, when the cancel event was honoured

A task that crashes the interpreter (a decoder segfault, the OOM killer) sends nothing; the server
sees the process exit and fails the job with a readable message.
"""
from __future__ import annotations

import json
import logging
import os
import re
import shutil
import sys
import time
import traceback
import zipfile
import zlib
from pathlib import Path
from typing import Any, Callable

from gesturelets.recognition.cancellation import Cancelled

log = logging.getLogger("gesturelets.worker")

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm")
SKELETON_FORMATS = {
    "skeleton-sequence": "skeleton-sequence JSON (.json)",
    "ntu": "NTU RGB+D .skeleton",
    "msr": "MSR Action3D *_skeleton.txt",
    "openpose-zip": "zip of an OpenPose *_keypoints.json folder",
}
MAX_ZIP_MEMBERS = 100_000
MAX_ZIP_UNPACKED = 2 * 1024 ** 3


class TaskError(Exception):
    """A failure with a message for the person who started the job."""


def upload_format(filename: str) -> str | None:
    """Which importer handles an uploaded file, from its name; None when it is not one we take."""
    n = filename.lower()
    if n.endswith(VIDEO_EXTENSIONS):
        return "video"
    if n.endswith(".json"):
        return "skeleton-sequence"
    if n.endswith(".skeleton"):
        return "ntu"
    if n.endswith(".txt"):
        return "msr"
    if n.endswith(".zip"):
        return "openpose-zip"
    return None


class Reporter:
    def __init__(self, conn, cancel_event, lo: float = 0.0, hi: float = 1.0):
        self.conn, self.cancel_event, self.lo, self.hi = conn, cancel_event, lo, hi
        self._last = 0.0

    def cancelled(self) -> bool:
        return self.cancel_event is not None and self.cancel_event.is_set()

    def check(self) -> None:
        if self.cancelled():
            raise Cancelled()

    def __call__(self, done: float, total: float | None = None, message: str = "") -> None:
        self.check()
        frac = float(done) if total is None else (float(done) / total if total else 0.0)
        frac = self.lo + (self.hi - self.lo) * min(max(frac, 0.0), 1.0)
        now = time.monotonic()
        if now - self._last >= 0.1 or frac >= self.hi:
            self._last = now
            self.conn.send(("progress", frac, message))

    def sub(self, lo: float, hi: float) -> "Reporter":
        r = Reporter(self.conn, self.cancel_event, self.lo + (self.hi - self.lo) * lo,
                     self.lo + (self.hi - self.lo) * hi)
        return r

    def progress_fn(self, message: str = "") -> Callable:
        """A ``progress(done, total)`` callback for library functions."""
        return lambda done, total=None: self(done, total, message)


# -- helpers -----------------------------------------------------------------------------------------
def summarise(seq) -> dict:
    return {
        "frames": int(seq.num_frames), "fps": float(seq.fps), "width": seq.width, "height": seq.height,
        "joint_set": seq.joint_set, "space": seq.space,
        "tracks": [{"id": int(t.id), "start": int(t.start), "end": int(t.end)} for t in seq.tracks],
        "segments": [s.to_dict() for s in seq.segments],
    }


def _safe_extract_zip(path: Path, dest: Path) -> None:
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise TaskError("not a zip archive (expected a zip of an OpenPose *_keypoints.json folder)") from None
    with zf:
        members = zf.infolist()
        if len(members) > MAX_ZIP_MEMBERS:
            raise TaskError(f"zip has {len(members)} entries; at most {MAX_ZIP_MEMBERS} are accepted")
        if sum(m.file_size for m in members) > MAX_ZIP_UNPACKED:
            raise TaskError("zip unpacks to more than 2 GiB; split it")
        root = dest.resolve()
        for m in members:
            try:
                target = (dest / m.filename).resolve()
            except (ValueError, OSError):  # a NUL or an impossible name
                raise TaskError(f"zip entry {m.filename!r} is not a usable file name") from None
            if not str(target).startswith(str(root) + os.sep) and target != root:
                raise TaskError(f"zip entry {m.filename!r} points outside the archive; refusing it")
        try:
            zf.extractall(dest)
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError) as e:
            raise TaskError(f"the zip is damaged ({e}); zip the folder again") from None


def _keypoint_folder(root: Path) -> Path:
    """The folder inside an unpacked zip that holds the *_keypoints.json files."""
    hits = sorted({p.parent for p in root.rglob("*_keypoints.json") if "__MACOSX" not in p.parts})
    if not hits:
        raise TaskError("the zip holds no OpenPose *_keypoints.json files")
    if len(hits) > 1:
        raise TaskError(f"the zip holds {len(hits)} folders of *_keypoints.json files; upload one folder per clip")
    return hits[0]


def load_skeleton_upload(path: Path, fmt: str, work: Path):
    """Parse an uploaded skeleton file of any supported format into one SkeletonSequence."""
    from gesturelets.skeletons.sequence_file import read_skeleton_file

    if fmt == "skeleton-sequence":
        return read_skeleton_file(path)
    from gesturelets.recognition import datasets
    if fmt == "ntu":
        return _one(datasets.load_ntu_skeleton(path), path.name)
    if fmt == "msr":
        folder = work / "msr"
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, folder / path.name)
        return _one(datasets.load_msr_action3d(folder, skip_bad=False), path.name)
    if fmt == "openpose-zip":
        unpacked = work / "unzipped"
        unpacked.mkdir(parents=True, exist_ok=True)
        _safe_extract_zip(path, unpacked)
        return _one(datasets.load_openpose_json(_keypoint_folder(unpacked)), path.name)
    raise TaskError(f"unknown skeleton format {fmt!r}")


def _one(result: Any, name: str):
    if isinstance(result, (list, tuple)):
        if len(result) != 1:
            raise TaskError(f"{name}: expected one recording, found {len(result)}")
        return result[0]
    return result


# -- tasks -------------------------------------------------------------------------------------------
def task_extract(p: dict, rep: Reporter) -> dict:
    from gesturelets.skeletons.sequence_file import write_skeleton_file

    upload = Path(p["upload_path"])
    out = Path(p["skeletons_path"])
    work = Path(p["work_dir"])
    fmt = p["format"]
    if fmt == "video":
        from gesturelets.inference.models import load_pose_model
        from gesturelets.inference.pipeline import extract_sequence
        from gesturelets.inference.sources import open_source

        rep(0.0, None, "loading the pose model")
        model = load_pose_model(p["pose_model"])
        rep(0.02, None, "decoding video")
        with open_source(str(upload)) as source:
            total = source.frame_count
            prog = rep.sub(0.02, 0.98)

            def progress(done, total_=None):
                prog(done, total_ if total_ else (total or max(done, 1) * 2), "extracting skeletons")
            seq = extract_sequence(source, model, progress=progress)
    else:
        rep(0.1, None, f"reading {SKELETON_FORMATS.get(fmt, fmt)}")
        seq = load_skeleton_upload(upload, fmt, work)
    rep.check()
    if seq.num_frames > p.get("max_frames", 10 ** 9):
        raise TaskError(f"{seq.num_frames} frames is more than the limit of {p['max_frames']}")
    if not seq.tracks:
        raise TaskError("no person was found in the clip" if fmt == "video" else "the file has no tracks")
    write_skeleton_file(seq, out)
    rep(1.0, None, "done")
    return summarise(seq)


def task_import(p: dict, rep: Reporter) -> dict:
    """Load a server folder (any loader spec of recognition.datasets.load_data), write one clip per
    sequence into ``out_dir/<n>/skeletons.json``."""
    from gesturelets.recognition import datasets
    from gesturelets.skeletons.sequence_file import write_skeleton_file

    rep(0.0, None, f"reading {p['spec']}")
    seqs = datasets.load_data(p["spec"])
    if not seqs:
        raise TaskError(f"no skeleton files found in {p['path']}")
    out_dir = Path(p["out_dir"])
    items = []
    for i, seq in enumerate(seqs):
        rep(0.1 + 0.9 * i / len(seqs), None, f"writing clip {i + 1} of {len(seqs)}")
        meta = getattr(seq, "meta", None) or {}
        name = meta.get("name") or meta.get("file") or f"clip {i + 1}"
        name = str(name).rsplit("/", 1)[-1]
        for suffix in (".json", ".skeleton", "_skeleton.txt", "_skeleton3D.txt"):
            if name.endswith(suffix) and len(name) > len(suffix):
                name = name[:-len(suffix)]
        subject = meta.get("subject")
        write_skeleton_file(seq, out_dir / str(i) / "skeletons.json")
        items.append({"dir": str(i), "name": str(name), "subject": subject, "summary": summarise(seq)})
    rep(1.0, None, "done")
    return {"items": items}


def _load_labelled(items: list[dict], rep: Reporter | None = None) -> list:
    from gesturelets.skeletons.sequence_file import Segment, read_skeleton_file

    seqs = []
    for i, it in enumerate(items):
        seq = read_skeleton_file(it["path"])
        seq.segments = [Segment(int(s["track"]), str(s["label"]), int(s["start"]), int(s["end"]))
                        for s in it["segments"]]
        seq.meta = {**(seq.meta or {}), "fully_labelled": bool(it.get("fully_labelled", False))}
        seq.validate()
        seqs.append(seq)
        if rep is not None:
            rep(i + 1, len(items), "reading clips")
    return seqs


def task_train(p: dict, rep: Reporter) -> dict:
    from gesturelets.recognition.model_io import save_model
    from gesturelets.recognition.training import train_model

    seqs = _load_labelled(p["clips"], rep.sub(0.0, 0.05))
    prog = rep.sub(0.05, 0.95)
    params = dict(p["params"])
    if "seed" in params:
        params["random_state"] = params.pop("seed")
    model = train_model(seqs, params, progress=prog.progress_fn("training"), cancelled=rep.cancelled,
                        name=p.get("name", "model"))
    rep.check()
    out = Path(p["out_dir"])
    save_model(model, out)
    from gesturelets.recognition.model_io import load_model
    load_model(out)  # a model that cannot be read back is a failed training, not a broken model later
    rep(1.0, None, "saved")
    return {"model_dir": str(out), "info": model_info(model)}


def model_info(model) -> dict:
    """labels, joint_set, params, summary (training facts) and metrics of a GestureModel, as JSON."""
    if hasattr(model, "describe"):
        d = dict(model.describe())
    else:
        d = {k: getattr(model, k) for k in ("labels", "joint_set", "params", "training", "metrics")
             if getattr(model, k, None) is not None}
    info = {"labels": [str(x) for x in d.get("labels") or []], "joint_set": d.get("joint_set"),
            "params": d.get("params") or {}, "summary": d.get("training") or d.get("summary") or {},
            "metrics": d.get("metrics") or {}}
    return json.loads(json.dumps(info, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def task_evaluate(p: dict, rep: Reporter) -> dict:
    from gesturelets.recognition import evaluation
    from gesturelets.recognition.model_io import load_model

    model = load_model(p["model_dir"])
    seqs = _load_labelled(p["clips"], rep.sub(0.0, 0.05))
    prog = rep.sub(0.05, 1.0)
    if p["protocol"] == "recognition":
        result = evaluation.evaluate_recognition(model, seqs, progress=prog.progress_fn("classifying"),
                                                 cancelled=rep.cancelled)
    else:
        if p["protocol"] == "continuous":
            result = evaluation.evaluate_continuous(model, seqs, progress=prog.progress_fn("recordings"),
                                                    cancelled=rep.cancelled)
        else:
            result = evaluation.evaluate_streams(model, seqs, repeats=int(p["repeats"]), seed=int(p["seed"]),
                                                 progress=prog.progress_fn("streams"), cancelled=rep.cancelled)
        try:
            result["table"] = evaluation.format_annex_table(result)
        except Exception as e:  # the table is a view of the numbers; keep the numbers
            log.warning("format_annex_table failed: %s", e)
    rep.check()
    return result


def task_import_model(p: dict, rep: Reporter) -> dict:
    """Validate an uploaded model archive and unpack it into ``dest_dir`` (the server moves it into
    models/ after): the declared array sizes are checked against model.json before any array is read,
    and this process runs under the import's memory limit."""
    from gesturelets.recognition.model_io import MAX_ARCHIVE_BYTES, import_model_archive

    archive = Path(p["archive_path"])
    if archive.stat().st_size > MAX_ARCHIVE_BYTES:
        raise TaskError(f"larger than {MAX_ARCHIVE_BYTES} bytes")
    model = import_model_archive(archive.read_bytes(), p["dest_dir"])
    return {"info": model_info(model)}


TASKS = {"extract": task_extract, "import": task_import, "train": task_train, "evaluate": task_evaluate,
         "import_model": task_import_model}


def _user_message(e: BaseException) -> str | None:
    """The message of an exception a person can act on, or None for an internal bug."""
    from gesturelets.app.errors import UserError
    from gesturelets.inference.sources import SourceError
    from gesturelets.recognition.model_io import ModelFormatError
    from gesturelets.skeletons.sequence_file import SkeletonFormatError
    kinds = (UserError, SkeletonFormatError, TaskError, FileNotFoundError, SourceError, ModelFormatError)
    if isinstance(e, kinds) or type(e) is ValueError:
        return str(e) or type(e).__name__
    if isinstance(e, RecursionError):
        return "the file is nested too deeply to be one this service reads"
    if isinstance(e, MemoryError):
        return "it needs more memory than this worker may take"
    if isinstance(e, (zipfile.BadZipFile, zlib.error)):
        return f"a damaged zip archive ({e})"
    return None


def _hide_server_paths(msg: str, payload: dict) -> str:
    """Users see file names, not the server's folders: a path under one of the payload's folders becomes
    its last part, the folder itself 'the job folder', an input file its name."""
    items = sorted(((k, v) for k, v in payload.items() if isinstance(v, str) and k.endswith(("_path", "_dir"))
                    and "/" in v), key=lambda kv: len(kv[1]), reverse=True)
    for k, v in items:
        if k.endswith("_path"):
            msg = msg.replace(v, Path(v).name)
        else:
            msg = re.sub(re.escape(v.rstrip("/")) + r"(/[^\s:'\"]*)?",
                         lambda m: m.group(1).rstrip("/").rsplit("/", 1)[-1] if m.group(1) else "the job folder",
                         msg)
    return msg


def _limit_memory(extra_bytes: int) -> None:
    """Let this process grow by ``extra_bytes`` of address space beyond what it maps now (the preloaded
    libraries): an allocation past it raises MemoryError here instead of swapping the robot."""
    import resource

    try:
        with open("/proc/self/statm") as f:
            mapped = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        mapped = 0
    soft = mapped + int(extra_bytes)
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def run(task: str, payload: dict, conn, cancel_event, memory_bytes: int | None = None) -> None:
    """Entry point of a worker process (``memory_bytes``: how much more memory it may take)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s worker %(name)s: %(message)s")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if memory_bytes:
        _limit_memory(memory_bytes)
    rep = Reporter(conn, cancel_event)
    try:
        result = TASKS[task](payload, rep)
        conn.send(("done", result))
    except BaseException as e:  # noqa: BLE001 - everything goes back to the server as a message
        if isinstance(e, Cancelled):
            conn.send(("cancelled", "cancelled"))
            return
        msg = _user_message(e)
        if msg is None:
            traceback.print_exc(file=sys.stderr)
            msg = f"internal error in the {task} worker: {type(e).__name__}: {e}"
        msg = _hide_server_paths(msg, payload)
        try:
            conn.send(("error", msg))
        except Exception:
            pass
    finally:
        try:
            conn.close()
        except Exception:
            pass
