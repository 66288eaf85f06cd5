"""Gesture commands: ``train``, ``detect``, ``evaluate``, ``search``, ``synth``, ``bench-detector``,
``build-default-model``. Heavy imports happen inside the command functions."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gesturelets.app.errors import UserError
from gesturelets.recognition.default_model import (DEFAULT_MODEL_CANDIDATES, DEFAULT_MODEL_NEUTRAL_RATIO,
                                                   DEFAULT_MODEL_PARAMS, DEFAULT_MODEL_PER_CLASS, DEFAULT_MODEL_SEED)


def _progress(prefix: str):
    """A progress callback for the terminal: a bar redrawn in place with the elapsed time on a
    terminal, a line per percent otherwise (a log keeps every step)."""
    state = {"last": -1, "t0": time.time()}
    tty = sys.stderr.isatty()

    def cb(done, total=1.0, msg=""):
        pct = int(100 * float(done) / float(total or 1))
        if pct == state["last"]:
            return
        state["last"] = pct
        elapsed = time.time() - state["t0"]
        if tty:
            bar = "#" * (pct * 30 // 100)
            end = "\n" if pct >= 100 else ""
            print(f"\r{prefix}: [{bar:<30s}] {pct:3d}% {elapsed / 60:5.1f} min", end=end, file=sys.stderr,
                  flush=True)
        else:
            print(f"{prefix}: {pct:3d}% ({elapsed:.0f} s)", file=sys.stderr, flush=True)
    return cb


def _load(specs, subjects=None):
    from gesturelets.recognition.datasets import load_data

    seqs = []
    for spec in specs:
        try:
            seqs += load_data(spec)
        except (ValueError, TypeError) as e:
            if isinstance(e, UserError):
                raise
            raise UserError(f"{spec}: {e}") from None
    if subjects:
        keep = {str(v).strip() for v in subjects.split(",") if v.strip()}
        seqs = [q for q in seqs if str(q.subject) in keep]
        if not seqs:
            raise UserError(f"--subjects {subjects}: no sequence of these subjects in the data")
    if not seqs:
        raise UserError("no sequences in the data given")
    return seqs


def _model_params(args) -> dict:
    params = {}
    for arg, name in (("variant", "variant"), ("alpha", "alpha"), ("beta", "beta"), ("gamma", "gamma"),
                      ("codebook", "codebook_size"), ("neighbours", "neighbours"),
                      ("weight_factor", "weight_factor"), ("normalisation", "normalisation"),
                      ("seed", "random_state"), ("negative_wait", "negative_wait"),
                      ("detector_tuning", "detector_tuning"), ("max_false_rate", "max_false_rate"),
                      ("arm_weight", "arm_weight"), ("tuning_repeats", "tuning_repeats"),
                      ("part_histograms", "part_histograms"), ("posture_words", "posture_words"),
                      ("posture_weight", "posture_weight"), ("fps", "fps")):
        v = getattr(args, arg, None)
        if v is not None:
            params[name] = v
    if getattr(args, "use_angles", None):
        params["use_angles"] = True
    if getattr(args, "no_mirror", None):
        params["mirror"] = False
    if getattr(args, "labels", None):
        params["labels"] = [l.strip() for l in args.labels.split(",") if l.strip()]
    return params


def print_result(doc: dict, out: str | None = None) -> int:
    """A command's result: one JSON line on stdout (its last line), and the same, indented, in ``out``
    when given. Returns the exit code 0."""
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    print(json.dumps(doc))
    return 0


def open_model_or_fail(spec):
    """``open_model``: a shipped model's name, a model folder, or nothing (the default shipped model);
    what is wrong with it as a UserError."""
    from gesturelets.recognition.model_io import ModelFormatError, open_model

    try:
        return open_model(spec)
    except ModelFormatError as e:
        raise UserError(str(e)) from None



def _add_model_options(p, defaults: bool = False):
    p.add_argument("--variant", choices=["neutral", "vanilla", "generated"], default=None)
    p.add_argument("--alpha", type=float, default=None, help="velocity weight (default 3.0 here, paper 0.8)")
    p.add_argument("--beta", type=float, default=None, help="acceleration weight (default 1.5 here, paper 0.4)")
    p.add_argument("--gamma", type=float, default=None, help="joint-angle velocity weight (with --use-angles)")
    p.add_argument("--arm-weight", type=float, default=None, dest="arm_weight",
                   help="weight of the arm block (elbows and wrists relative to their shoulder; default 1.5, "
                        "0 = the paper's descriptor)")
    p.add_argument("--codebook", type=int, default=None, help="codebook size K (default 1000)")
    p.add_argument("--neighbours", type=int, default=None, help="soft binning over m nearest words (default 2)")
    p.add_argument("--weight-factor", type=float, default=None, dest="weight_factor",
                   help="weight of a missed gesture against a false alarm when learning thresholds (default 3)")
    p.add_argument("--normalisation", choices=["rms", "paper"], default=None,
                   help="rms: blocks divided by their training RMS (default); paper: one unit norm")
    p.add_argument("--use-angles", action="store_true", default=None, help="add the joint-angle velocity block")
    p.add_argument("--no-mirror", action="store_true", default=None, dest="no_mirror",
                   help="no left/right mirror augmentation (for data where the side matters, e.g. MSR Action3D)")
    p.add_argument("--negative-wait", type=int, default=None, dest="negative_wait",
                   help="frames of negative score before an armed detection is emitted (variant default)")
    p.add_argument("--detector-tuning", choices=["segments", "events"], default=None, dest="detector_tuning",
                   help="segments (default): per-class frame-score shift, threshold and event widening chosen "
                        "by running the detector on held-out training streams (missed vs false-alarm time); "
                        "events: thresholds from hit / false-alarm counts only")
    p.add_argument("--max-false-rate", type=float, default=None, dest="max_false_rate",
                   help="segments tuning: the most false-alarm time (a fraction of the negative time of the "
                        "training streams) a class may add, over the untuned detector's, for more detected "
                        "gesture time (default 0.02)")
    p.add_argument("--tuning-repeats", type=int, default=None, dest="tuning_repeats",
                   help="segments tuning: draws of the training streams it is learned on, averaged (default 6)")
    p.add_argument("--part-histograms", type=int, default=None, dest="part_histograms",
                   help="histograms of short stretches (10-30%% of its frames) of each example the detector's "
                        "SVMs also train on, so frame scores rise over every part of a gesture (default 3; 0: "
                        "whole examples only, as the paper)")
    p.add_argument("--posture-words", type=int, default=None, dest="posture_words",
                   help="words of a second, small codebook of the body's shape alone (the neck over the "
                        "shoulder width), so a bow seen from the front has words of its own (default 128; "
                        "0: one codebook, as the paper)")
    p.add_argument("--posture-weight", type=float, default=None, dest="posture_weight",
                   help="the share of each frame's vote that goes to its posture words (default 0.15; the "
                        "shipped synthetic model 0.3)")
    p.add_argument("--labels", default=None, help="target gestures a,b,...; other labels become negatives")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--subjects", default=None, help="use only the sequences of these subjects a,b,... (meta subject)")


# --- train -----------------------------------------------------------------------------------

def _train(args) -> int:
    from gesturelets.recognition.model_io import save_model
    from gesturelets.recognition.training import train_model

    t0 = time.time()
    seqs = _load(args.data, args.subjects)
    negatives = _load(args.negatives) if args.negatives else []
    print(f"train: read {len(seqs)} recordings{f' and {len(negatives)} negative ones' if negatives else ''} "
          f"in {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    from gesturelets.recognition.estimator import PAPER_PARAMS

    params = {**(PAPER_PARAMS if args.paper_defaults else {}), **_model_params(args)}
    try:
        model = train_model(seqs, params, progress=_progress("train"), name=args.name or Path(args.out).name,
                            negatives=negatives, max_false_per_minute=args.max_false_per_minute,
                            hard_negative_rounds=args.hard_negative_rounds)
    except ValueError as e:
        raise UserError(str(e)) from None
    save_model(model, args.out)
    for w in model.training.get("warnings") or ():
        print(f"warning: {w}", file=sys.stderr)
    print(json.dumps({"model": str(args.out), "labels": model.labels, "joint_set": model.joint_set,
                      "training": model.training, "metrics": model.metrics}))
    return 0


# --- detect ----------------------------------------------------------------------------------

def _detect(args) -> int:
    from gesturelets.app.worker import VIDEO_EXTENSIONS
    from gesturelets.recognition.live import detect_sequence
    from gesturelets.skeletons.sequence_file import SkeletonFormatError, read_skeleton_file

    model = open_model_or_fail(args.model)
    if Path(args.file).suffix.lower() in VIDEO_EXTENSIONS:
        from gesturelets.app.commands.pose import extract_video

        print(f"detect: extracting skeletons from {Path(args.file).name} with {args.pose_model} at "
              f"{args.size[0]}x{args.size[1]} (gesturelets extract writes them to a file)", file=sys.stderr)
        seq = extract_video(args.file, args.pose_model, args.size)
    else:
        try:
            seq = read_skeleton_file(args.file)
        except SkeletonFormatError as e:
            raise UserError(f"{e}: detect takes a skeleton-sequence file (gesturelets extract VIDEO --out FILE "
                            f"makes one) or a video ({', '.join(VIDEO_EXTENSIONS)})") from None
    labels = [l.strip() for l in args.labels.split(",")] if args.labels else None
    try:
        events = detect_sequence(model, seq, labels, args.min_probability, refractory_s=args.refractory_s)
    except ValueError as e:
        raise UserError(str(e)) from None
    doc = {"events": [e.to_dict() for e in events]}
    for e in events:
        print(f"track {e.track} {e.label} frames [{e.start}, {e.end}) emitted {e.emitted} p={e.probability:.2f}",
              file=sys.stderr)
    return print_result(doc, args.out)


# --- evaluate --------------------------------------------------------------------------------

def _evaluate(args) -> int:
    from gesturelets.recognition.evaluation import (evaluate_continuous, evaluate_recognition, evaluate_streams,
                                                    format_annex_table, plot_pies)

    model = open_model_or_fail(args.model)
    seqs = _load(args.data, args.subjects)
    try:
        if args.protocol == "recognition":
            res = evaluate_recognition(model, seqs, progress=_progress("evaluate"))
        elif args.protocol == "continuous":
            res = evaluate_continuous(model, seqs, progress=_progress("evaluate"))
        else:
            res = evaluate_streams(model, seqs, repeats=args.repeats, seed=args.seed,
                                   progress=_progress("evaluate"))
    except ValueError as e:
        raise UserError(str(e)) from None
    for w in res.get("warnings") or ():
        print(f"warning: {w}", file=sys.stderr)
    if args.protocol == "recognition":
        print(f"accuracy {res['accuracy']:.4f} on {res['examples']} segments"
              + (f" ({res['skipped']} of labels the model does not know left out)" if res.get("skipped") else ""))
        for l, v in res["per_class"].items():
            print(f"  {l:24s} {v['accuracy']:.3f} ({v['support']})")
    else:
        print(format_annex_table(res))
        if args.plots:
            plot_pies(res, args.plots)
    print(json.dumps(res))
    return 0


# --- search ----------------------------------------------------------------------------------

def _parse_grid(text: str) -> dict:
    grid = {}
    names = {"codebook": "codebook_size", "weight-factor": "weight_factor", "weight_factor": "weight_factor",
             "neighbours": "neighbours", "alpha": "alpha", "beta": "beta", "gamma": "gamma", "variant": "variant",
             "codebook_size": "codebook_size", "use-angles": "use_angles", "use_angles": "use_angles",
             "mirror": "mirror", "arm-weight": "arm_weight", "arm_weight": "arm_weight",
             "posture-words": "posture_words", "posture_words": "posture_words"}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        if "=" not in part:
            raise UserError(f"--grid: expected name=v1,v2;... got {part!r}")
        k, vals = part.split("=", 1)
        k = k.strip()
        if k not in names:
            raise UserError(f"--grid: unknown parameter {k!r}; known: alpha, beta, gamma, arm-weight, codebook, "
                            f"neighbours, weight-factor, variant, use-angles, mirror, posture-words")
        out = []
        for v in vals.split(","):
            v = v.strip()
            try:
                if names[k] in ("use_angles", "mirror"):
                    if v.lower() not in ("true", "false", "1", "0"):
                        raise ValueError
                    out.append(v.lower() in ("true", "1"))
                    continue
                out.append(int(v) if names[k] in ("codebook_size", "neighbours", "posture_words") else
                           v if names[k] == "variant" else float(v))
            except ValueError:
                raise UserError(f"--grid: {k}: not a valid value: {v!r}") from None
        grid[names[k]] = out
    return grid


def _search(args) -> int:
    import numpy as np
    from sklearn.model_selection import GridSearchCV, GroupKFold, StratifiedKFold

    from gesturelets.recognition.datasets import labelled_examples
    from gesturelets.recognition.estimator import BagOfGesturelets

    seqs = _load(args.data, args.subjects)
    X, y, groups = labelled_examples(seqs)
    if not X:
        raise UserError("no labelled segments in the data")
    grid = _parse_grid(args.grid) if args.grid else {
        "alpha": [1.5, 3.0], "beta": [0.8, 1.5], "codebook_size": [500, 1000]}
    base = {**DEFAULT_MODEL_PARAMS, **_model_params(args), "joint_set": seqs[0].joint_set}
    est = BagOfGesturelets(**base)
    n_groups = len(set(groups.tolist()))
    if n_groups >= args.folds and n_groups < len(X):
        cv, fit_groups = GroupKFold(n_splits=args.folds), groups
    else:
        cv, fit_groups = StratifiedKFold(n_splits=args.folds, shuffle=True, random_state=0), None
    gs = GridSearchCV(est, grid, cv=cv, n_jobs=args.jobs, verbose=1 if args.verbose_search else 0,
                      error_score="raise")
    t0 = time.time()
    try:
        gs.fit(X, list(y), groups=fit_groups)
    except ValueError as e:
        raise UserError(str(e)) from None
    rows = sorted(zip(gs.cv_results_["mean_test_score"], gs.cv_results_["params"]), key=lambda r: -r[0])
    for score, params in rows:
        print(f"{score:.4f}  {params}")
    best = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in gs.best_params_.items()}
    print(json.dumps({"best_params": best, "best_score": round(float(gs.best_score_), 4), "folds": args.folds,
                      "grid": grid, "seconds": round(time.time() - t0, 1)}))
    return 0


# --- synth -----------------------------------------------------------------------------------

def _synth(args) -> int:
    from gesturelets.skeletons.sequence_file import write_skeleton_file
    from gesturelets.recognition.synthetic import generate_clips, generate_streams

    out = Path(args.out)
    labels = [l.strip() for l in args.labels.split(",")] if args.labels else None
    try:
        clips = generate_clips(args.per_class, seed=args.seed, labels=labels) if args.per_class else []
        streams = generate_streams(args.streams, seed=args.seed) if args.streams else []
    except ValueError as e:
        raise UserError(str(e)) from None
    counts = {}
    for i, seq in enumerate(clips):
        label = seq.segments[0].label if seq.segments else "clip"
        safe = label.replace(":", "-")
        counts[label] = counts.get(label, 0) + 1
        write_skeleton_file(seq, out / "clips" / f"{safe}_{counts[label] - 1:04d}.json")
    for i, seq in enumerate(streams):
        write_skeleton_file(seq, out / "streams" / f"stream_{i:04d}.json")
    print(json.dumps({"out": str(out), "clips": len(clips), "streams": len(streams), "per_label": counts,
                      "seed": args.seed}))
    return 0


# --- bench-detector --------------------------------------------------------------------------

def _tile_examples(X, y, n_descriptors: int, mirror: bool, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    per = 2 if mirror else 1
    out_x, out_y, total, i = [], [], 0, 0
    while total < n_descriptors:
        x = X[i % len(X)].copy()
        if i >= len(X):
            x[..., :2] += rng.normal(0, 1.0, size=x[..., :2].shape).astype(x.dtype)
        out_x.append(x)
        out_y.append(y[i % len(X)])
        total += per * len(x)
        i += 1
    return out_x, out_y


def _bench(args) -> int:
    from gesturelets.recognition.estimator import BagOfGesturelets
    import numpy as np

    from gesturelets.recognition.online import OnlineDetector
    from gesturelets.recognition.synthetic import generate_clips, generate_streams

    K = args.codebook
    clips = generate_clips(args.per_class, seed=1)
    X = [kp for s in clips for _, kp in s.labelled_segments()]
    y = [seg.label for s in clips for seg, _ in s.labelled_segments()]
    print(f"bench-detector: training a K={K} model on {len(X)} synthetic clips", file=sys.stderr)
    params = {**DEFAULT_MODEL_PARAMS, "codebook_size": K,
              **({"neighbours": args.neighbours} if args.neighbours else {})}
    est = BagOfGesturelets(**params).fit(X, y)
    full = generate_streams(1, seed=3)[0].tracks[0].keypoints[: args.frames]
    close_up = full.copy()
    close_up[:, 11:, 2] = 0  # a person a robot sees from up close: hips, knees and ankles out of the frame
    per_people, ratios = {}, {}
    for key, n, stream in [*((str(n), n, full) for n in args.people), ("close-up", 1, close_up)]:
        det = OnlineDetector(est)
        for f in range(5):  # warm-up
            det.update(f, {i: stream[f] for i in range(n)})
        online, batch = [], []
        # five passes, each followed by the batch scoring of the same frames (the baseline, on the same
        # machine a moment later): medians, and the median of the per-pass ratios, which a busy
        # neighbour moves far less than the times themselves
        for _ in range(5):
            det.reset()
            t0 = time.perf_counter()
            for f in range(len(stream)):
                det.update(f, {i: stream[f] for i in range(n)})
            online.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for _ in range(n):
                est.frame_scores(stream)
            batch.append(time.perf_counter() - t0)
        el = float(np.median(online))
        per_people[key] = round(el / (len(stream) * n) * 1e6, 1)
        ratios[key] = round(float(np.median(np.array(online) / np.array(batch))), 2)
        who = "1 person, close-up (no hips or legs)" if key == "close-up" else f"{n} people"
        print(f"bench-detector: {who}: {per_people[key]} us per person-frame online "
              f"({ratios[key]}x the batch scoring of the same frames, "
              f"{np.median(batch) / (len(stream) * n) * 1e6:.1f} us per frame)", file=sys.stderr)
    train_s = {}
    for size in (s for s in args.train_sizes if s > 0):  # 0: no training timing
        tx, ty = _tile_examples(X, y, size, True, 0)
        t0 = time.perf_counter()
        BagOfGesturelets(**params).fit(tx, ty)
        train_s[str(size)] = round(time.perf_counter() - t0, 2)
        print(f"bench-detector: fit on {size} descriptors: {train_s[str(size)]} s", file=sys.stderr)
    close_us, close_ratio = per_people.pop("close-up"), ratios.pop("close-up")
    print(json.dumps({"us_per_person_frame": per_people[str(args.people[0])], "us_per_person_frame_by_people": per_people,
                      "online_to_batch_ratio_by_people": ratios,
                      "us_per_person_frame_close_up": close_us, "online_to_batch_ratio_close_up": close_ratio,
                      "codebook_size": K, "neighbours": int(est.neighbours), "frames": int(len(full)),
                      "train_s": train_s,
                      "classes": len(est.classes_)}))
    return 0


# --- build-default-model ---------------------------------------------------------------------

def _build_default(args) -> int:
    from gesturelets.recognition.default_model import build_default_model, build_research_model

    if args.recipe != "synthetic":
        try:
            model, out = build_research_model(args.out, args.data, progress=_progress("build"),
                                              synthetic_only=args.recipe == "research-synthetic")
        except (FileNotFoundError, ValueError) as e:
            raise UserError(str(e)) from None
        print(json.dumps({"model": str(out), "labels": model.labels, "training": {
            k: model.training[k] for k in ("examples", "parts", "terms", "fit_seconds")}}))
        return 0
    try:
        model, out = build_default_model(args.out, args.seed, args.per_class, args.repeats, _progress("build"),
                                         args.candidates, args.neutral_ratio)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps({"model": str(out), "labels": model.labels, "metrics": model.metrics}))
    return 0


# --- registration ----------------------------------------------------------------------------

def _ints(text: str) -> list[int]:
    try:
        return [int(float(v)) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _pose_size(text: str) -> tuple[int, int]:
    from gesturelets.app.commands.pose import _size
    return _size(text)


def register(sub) -> None:
    p = sub.add_parser("train", help="train a gesture model from labelled skeleton data",
                       description="Train a bag-of-gesturelets model. DATA: skeleton-sequence files/folders, "
                                   "msr-action3d:PATH, ntu:PATH, pku-mmd:PATH, openpose-json:PATH.")
    p.add_argument("data", nargs="+", metavar="DATA")
    p.add_argument("--out", required=True, help="model folder to write")
    p.add_argument("--name", default=None)
    p.add_argument("--paper-defaults", action="store_true",
                   help="start from the paper's parameters (unit norm, angles, alpha 0.8, beta 0.4, K 2000) "
                        "instead of the measured-best defaults (rms blocks, alpha 3, beta 1.5, K 1000)")
    p.add_argument("--negatives", nargs="+", default=None, metavar="DATA",
                   help="continuous recordings whose time outside every target segment (other actions, idling, "
                        "transitions, other people) becomes neutral examples; their target segments are not used")
    p.add_argument("--max-false-per-minute", type=float, default=None, dest="max_false_per_minute",
                   help="raise each gesture's threshold until it gives at most this many false events a minute "
                        "on negative recordings held out of the fit (every 4th subject)")
    p.add_argument("--hard-negative-rounds", type=int, default=0, dest="hard_negative_rounds",
                   help="rounds of hard-negative mining: run the detector over the negative time, add what "
                        "fires as negatives, fit again")
    p.add_argument("--fps", type=float, default=None,
                   help="the model's own frame rate: every recording is re-timed to it for training and every "
                        "track live and offline (default: none, frames taken as they come)")
    _add_model_options(p)
    p.set_defaults(func=_train)

    p = sub.add_parser("detect", help="run the online gesture detector over a skeleton-sequence file or a video")
    p.add_argument("file", metavar="FILE", help="a skeleton-sequence file (gesturelets extract), or a video whose "
                                                "skeletons are extracted first")
    p.add_argument("--pose-model", default="movenet", dest="pose_model",
                   help="a video's pose model (default movenet)")
    p.add_argument("--size", type=_pose_size, default=(320, 240), help="a video's processing size (default 320x240)")
    p.add_argument("--model", default=None, metavar="NAME|FOLDER",
                   help="a shipped model's name (research, synthetic) or a model folder (default: the default "
                        "shipped model)")
    p.add_argument("--out", default=None, help="also write {\"events\": [...]} to this file")
    p.add_argument("--labels", default=None, help="report only these labels a,b,...")
    p.add_argument("--min-probability", type=float, default=None, dest="min_probability",
                   help="events below are not reported (default: the model's own live default)")
    p.add_argument("--refractory-s", type=float, default=None, dest="refractory_s",
                   help="no second event of one gesture for one person within this many seconds (0: off; "
                        "default: the model's own live default)")
    p.set_defaults(func=_detect)

    p = sub.add_parser("evaluate", help="evaluate a gesture model (trimmed recognition, the paper's streams "
                                        "protocol, or labelled recordings as they are)")
    p.add_argument("data", nargs="+", metavar="DATA")
    p.add_argument("--model", default=None, metavar="NAME|FOLDER",
                   help="a shipped model's name (research, synthetic) or a model folder (default: the default "
                        "shipped model)")
    p.add_argument("--protocol", choices=["recognition", "streams", "continuous"], default="recognition",
                   help="recognition: each segment classified alone; streams: the paper's protocol (test "
                        "segments joined at random, --repeats times); continuous: each labelled track run "
                        "as recorded, time outside segments negative")
    p.add_argument("--repeats", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plots", default=None, help="folder for the per-class pie charts (streams, continuous)")
    p.add_argument("--subjects", default=None, help="use only the sequences of these subjects a,b,... (meta subject)")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("search", help="cross-validated grid search over the model's parameters (joblib parallel)")
    p.add_argument("data", nargs="+", metavar="DATA")
    p.add_argument("--grid", default=None,
                   help="e.g. 'alpha=0.8,1.5,3;beta=0.4,1.5;codebook=500,1000;neighbours=1,2;weight-factor=1,3;gamma=1'")
    p.add_argument("--folds", type=int, default=3)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--verbose-search", action="store_true")
    _add_model_options(p)
    p.set_defaults(func=_search)

    p = sub.add_parser("synth", help="generate labelled synthetic skeleton clips and streams")
    p.add_argument("--out", required=True)
    p.add_argument("--per-class", type=int, default=20, dest="per_class")
    p.add_argument("--streams", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--labels", default=None)
    p.set_defaults(func=_synth)

    p = sub.add_parser("bench-detector", help="online detector cost per person-frame and training time")
    p.add_argument("--codebook", type=int, default=2000)
    p.add_argument("--neighbours", type=int, default=None,
                   help="soft binning over m nearest words (default: the shipped model's, 2)")
    p.add_argument("--people", type=_ints, default=[1, 4])
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--per-class", type=int, default=12, dest="per_class")
    p.add_argument("--train-sizes", type=_ints, default=[100_000, 1_000_000], dest="train_sizes")
    p.set_defaults(func=_bench)

    p = sub.add_parser("build-default-model", help="rebuild a shipped model: the synthetic one (default) or, with "
                       "--recipe research, the research model from the real recordings")
    p.add_argument("--out", default=None, help="default: the recipe's shipped folder (recognition/synthetic_model/, "
                                               "recognition/research_model/)")
    p.add_argument("--seed", type=int, default=DEFAULT_MODEL_SEED)
    p.add_argument("--per-class", type=int, default=DEFAULT_MODEL_PER_CLASS, dest="per_class")
    p.add_argument("--repeats", type=int, default=5, help="streams repeats for the stored held-out metrics")
    p.add_argument("--candidates", type=int, default=DEFAULT_MODEL_CANDIDATES,
                   help="models trained (one per seed); the best on validation streams ships")
    p.add_argument("--neutral-ratio", type=int, default=DEFAULT_MODEL_NEUTRAL_RATIO, dest="neutral_ratio",
                   help="neutral standing clips per clips of each other label in the training set")
    p.add_argument("--recipe", choices=["synthetic", "research", "research-synthetic"], default="synthetic",
                   help="synthetic: the licence-clean shipped model (default); research: real recordings of "
                        "../shared/data (research use only; recognition/training_sets.py) into "
                        "recognition/research_model/; research-synthetic: the research model's parameters "
                        "on its synthetic clips alone")
    p.add_argument("--data", default="../shared/data", help="the real recordings' folder (--recipe research)")
    p.set_defaults(func=_build_default)
