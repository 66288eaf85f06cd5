"""Gesture models on disk: a folder with ``model.json`` (self-describing metadata) and
``arrays.npz`` (numbers only, loaded with ``allow_pickle=False``). No pickle anywhere.

``model.json``::

    {"format": "gesturelets-model/1", "name": ..., "created_at": ..., "labels": [...],
     "joint_set": "coco17", "params": {estimator parameters}, "state": {scalars of the fitted
     estimator}, "training": {data summary}, "metrics": {...}, "arrays": {name: [shape, dtype]}}

:func:`export_model_archive` zips the two files; :func:`import_model_archive` validates an archive
(names, sizes, the whole model) before it writes anything to its destination.
"""
from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gesturelets.recognition.codebook import Codebook
from gesturelets.recognition.descriptor import block_slices, weight_vector
from gesturelets.recognition.estimator import BagOfGesturelets
from gesturelets.skeletons.joints import UnknownJointSetError

__all__ = ["FORMAT", "GestureModel", "ModelFormatError", "save_model", "load_model", "export_model_archive",
           "import_model_archive", "default_model_dir", "load_default_model", "MAX_ARCHIVE_BYTES",
           "SHIPPED_MODELS", "DEFAULT_MODEL_NAME", "shipped_model_dir", "shipped_models", "default_model_name",
           "load_shipped_model", "open_model", "DEFAULT_LIVE_DEFAULTS", "check_live_defaults", "live_defaults_of",
           "estimator_of"]

FORMAT = "gesturelets-model/1"
MODEL_JSON = "model.json"
ARRAYS = "arrays.npz"
MAX_ARCHIVE_BYTES = 256 * 1024 * 1024
_ARRAY_NAMES = ("centres", "rms", "W", "b", "V", "c", "thresholds", "Wr", "br")
#: widest descriptor any parameters give (the paper's 3D one with angles is a few hundred), and the most
#: posture words: bounds for the size check that runs before any array is read
_MAX_FEATURES = 1024
_MAX_POSTURE_WORDS = 2000
_NPY_SLACK = 4096  # an .npy member's header (and zip padding) on top of its numbers


class ModelFormatError(ValueError):
    """A folder or archive that is not a valid gesturelets model; the message says what is wrong."""


@dataclass
class GestureModel:
    """A fitted estimator and what describes it."""

    estimator: BagOfGesturelets
    name: str = "model"
    training: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    created_at: float = field(default_factory=time.time)
    #: how the live detector runs this model unless a stream or source says otherwise (values measured
    #: when it was built): ``refractory_s`` per person and gesture, ``min_probability`` and per-gesture
    #: ``min_probabilities``; :func:`check_live_defaults` says what is allowed
    live_defaults: dict = field(default_factory=dict)

    @property
    def labels(self) -> list[str]:
        return [str(c) for c in self.estimator.classes_]

    @property
    def joint_set(self) -> str:
        return self.estimator.joint_set

    @property
    def params(self) -> dict:
        return _json_params(self.estimator)

    def detector(self, **kwargs):
        from gesturelets.recognition.online import OnlineDetector
        return OnlineDetector(self, **kwargs)

    def describe(self) -> dict:
        return {"format": FORMAT, "name": self.name, "created_at": self.created_at, "labels": self.labels,
                "joint_set": self.joint_set, "params": self.params, "training": self.training,
                "metrics": self.metrics, "live_defaults": live_defaults_of(self)}


#: live defaults of a model that names none: every event sent (no refractory time, no minimum)
DEFAULT_LIVE_DEFAULTS = {"refractory_s": 0.0, "min_probability": 0.0, "min_probabilities": {}}


def check_live_defaults(doc, labels) -> dict:
    """``live_defaults`` of a model, checked (ValueError naming the field): ``refractory_s`` 0-60 s,
    ``min_probability`` 0-1, ``min_probabilities`` {gesture of ``labels``: 0-1}; absent keys take
    :data:`DEFAULT_LIVE_DEFAULTS`. Returns the complete, normalised dict."""
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ValueError(f"live_defaults: expected an object, got {type(doc).__name__}")
    unknown = set(doc) - set(DEFAULT_LIVE_DEFAULTS)
    if unknown:
        raise ValueError(f"live_defaults: unknown key(s) {', '.join(sorted(unknown))}; known: "
                         f"{', '.join(DEFAULT_LIVE_DEFAULTS)}")

    def number(v, where, hi):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= float(v) <= hi):
            raise ValueError(f"live_defaults.{where}: expected a number within 0..{hi:g}, got {v!r}")
        return float(v)

    per = doc.get("min_probabilities", {})
    if not isinstance(per, dict):
        raise ValueError("live_defaults.min_probabilities: expected an object {gesture: probability}")
    bad = [k for k in per if k not in set(labels)]
    if bad:
        raise ValueError(f"live_defaults.min_probabilities: {', '.join(map(repr, bad))} not among the model's "
                         f"labels ({', '.join(labels)})")
    return {"refractory_s": number(doc.get("refractory_s", 0.0), "refractory_s", 60.0),
            "min_probability": number(doc.get("min_probability", 0.0), "min_probability", 1.0),
            "min_probabilities": {str(k): number(v, f"min_probabilities.{k}", 1.0) for k, v in per.items()}}


def estimator_of(model: "GestureModel | BagOfGesturelets") -> BagOfGesturelets:
    """The fitted estimator of a gesture model (an estimator is its own)."""
    est = model.estimator if isinstance(model, GestureModel) else model
    est._check_fitted()
    return est


def live_defaults_of(model) -> dict:
    """The model's live defaults, complete (:func:`check_live_defaults`); a bare estimator's are
    :data:`DEFAULT_LIVE_DEFAULTS`."""
    doc = getattr(model, "live_defaults", None)
    if not isinstance(model, GestureModel):
        return {**DEFAULT_LIVE_DEFAULTS, "min_probabilities": {}}
    return check_live_defaults(doc, model.labels)


def _json_params(est: BagOfGesturelets) -> dict:
    out = {}
    for k, v in est.get_params().items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


def _json_safe(obj):
    return json.loads(json.dumps(obj, default=lambda o: o.item() if isinstance(o, np.generic) else str(o)))


def save_model(model: GestureModel, directory: str | os.PathLike) -> Path:
    """Write ``model`` into ``directory`` (created; files replaced atomically)."""
    est = model.estimator
    est._check_fitted()
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    arrays = {"centres": est.codebook_.centres.astype(np.float32), "rms": np.asarray(est.rms_, np.float64),
              "W": est.W_.astype(np.float32), "b": np.asarray(est.b_, np.float64),
              "V": est.V_.astype(np.float32), "c": np.asarray(est.c_, np.float64),
              "thresholds": np.asarray(est.thresholds_, np.float64),
              "Wr": np.asarray(est.Wr_, np.float64), "br": np.asarray(est.br_, np.float64),
              "extend": np.asarray(getattr(est, "extend_", np.zeros((len(est.classes_), 2))), np.float64)}
    pc = getattr(est, "posture_codebook_", None)
    if pc is not None:
        arrays["posture_centres"] = pc.centres.astype(np.float32)
    state = {"classes": [str(c) for c in est.classes_], "lr_classes": [str(c) for c in est.lr_classes_],
             "dim": int(est.dim_), "negative_wait": int(est.negative_wait_),
             "neutral_index": int(est.neutral_index_), "hist_scale": float(est.hist_scale_),
             "sigma2": float(est.codebook_.sigma2), "rec_scale": float(est.rec_scale_),
             "summary": getattr(est, "training_summary_", {})}
    if pc is not None:
        state["posture_sigma2"] = float(pc.sigma2)
    doc = model.describe()
    doc["state"] = state
    doc["arrays"] = {k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()}
    doc = _json_safe(doc)
    tmp_npz = d / f".{ARRAYS}.tmp"
    with open(tmp_npz, "wb") as f:
        np.savez_compressed(f, **arrays)
    tmp_json = d / f".{MODEL_JSON}.tmp"
    tmp_json.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    os.replace(tmp_npz, d / ARRAYS)
    os.replace(tmp_json, d / MODEL_JSON)
    return d


def _fail(where, msg):
    raise ModelFormatError(f"{where}: {msg}")


def load_model(directory: str | os.PathLike) -> GestureModel:
    """Read and validate a model folder; :class:`ModelFormatError` names what is wrong."""
    d = Path(directory)
    if not d.is_dir():
        _fail(d, "no such model folder")
    mj = d / MODEL_JSON
    if not mj.is_file():
        _fail(d, f"not a gesturelets model folder (no {MODEL_JSON})")
    try:
        doc = json.loads(mj.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        _fail(mj, f"not valid JSON ({e})")
    except RecursionError:
        _fail(mj, "nested too deeply to be a model description")
    if not isinstance(doc, dict):
        _fail(mj, "must be a JSON object")
    if doc.get("format") != FORMAT:
        _fail(mj, f"format: expected {FORMAT!r}, got {doc.get('format')!r} (not a gesturelets model)")
    for key in ("params", "state", "labels", "joint_set"):
        if key not in doc:
            _fail(mj, f"{key}: missing")
    params, state = doc["params"], doc["state"]
    if not isinstance(params, dict) or not isinstance(state, dict):
        _fail(mj, "params and state must be objects")
    est = BagOfGesturelets()
    valid = set(est.get_params())
    unknown = set(params) - valid
    if unknown:
        _fail(mj, f"params: unknown parameter(s) {', '.join(sorted(unknown))}")
    try:
        # folders written before the arm block: their descriptor has none
        est.set_params(**{"arm_weight": 0.0, "posture_words": 0, **params})
        est._check_params()
    except (ValueError, TypeError, UnknownJointSetError) as e:
        _fail(mj, f"params: {e}")
    npz = d / ARRAYS
    if not npz.is_file():
        _fail(d, f"{ARRAYS} missing")
    _check_declared_arrays(npz, est, doc)
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile.BadZipFile, ValueError (pickled object arrays), OSError
        _fail(npz, f"cannot be read as numeric arrays ({type(e).__name__}: {e})")
    for k in _ARRAY_NAMES:
        if k not in arrays:
            _fail(npz, f"array {k!r} missing")
        a = arrays[k]
        if a.dtype.kind not in "fi" or not np.isfinite(a).all():
            _fail(npz, f"array {k!r} must be finite numbers")
    try:
        classes = [str(c) for c in state["classes"]]
        lr_classes = [str(c) for c in state["lr_classes"]]
        dim = int(state["dim"])
        wait = int(state["negative_wait"])
        neutral_index = int(state["neutral_index"])
        hist_scale = float(state["hist_scale"])
        sigma2 = float(state["sigma2"])
        rec_scale = float(state["rec_scale"])
    except (KeyError, TypeError, ValueError) as e:
        _fail(mj, f"state: missing or malformed field ({e})")
    C, L = len(classes), len(lr_classes)
    if C < 1 or doc["labels"] != classes:
        _fail(mj, "labels: must list the model's classes")
    if dim not in (2, 3):
        _fail(mj, f"state.dim: must be 2 or 3, got {dim}")
    cent = arrays["centres"]
    feat = len(weight_vector(dim, est.alpha, est.beta, est.gamma, "paper", None, est.use_angles, est.arm_weight)[0])
    if cent.ndim != 2 or cent.shape[1] != feat or cent.shape[0] < 1:
        _fail(npz, f"centres: expected shape (K, {feat}), got {cent.shape}")
    K = cent.shape[0]
    posture_codebook = None
    if int(est.posture_words) or "posture_centres" in arrays:
        pcent = arrays.get("posture_centres")
        if pcent is None:
            _fail(npz, f"array 'posture_centres' missing (params.posture_words is {est.posture_words})")
        if not int(est.posture_words):
            _fail(npz, "array 'posture_centres' present but params.posture_words is 0")
        if pcent.dtype.kind not in "fi" or not np.isfinite(pcent).all() or pcent.ndim != 2 \
                or pcent.shape[1] != dim or not 1 <= pcent.shape[0] <= int(est.posture_words):
            _fail(npz, f"posture_centres: expected shape (1..{est.posture_words}, {dim}) finite numbers, "
                       f"got {pcent.shape}")
        try:
            psigma2 = float(state["posture_sigma2"])
        except (KeyError, TypeError, ValueError) as e:
            _fail(mj, f"state: missing or malformed field ({e})")
        posture_codebook = Codebook(len(pcent)).set_centres(pcent, psigma2)
        K += len(pcent)
    if "extend" in arrays:  # models written before event widening have none: no widening
        a = arrays["extend"]
        if a.dtype.kind not in "fi" or not np.isfinite(a).all() or a.shape != (C, 2) or (a < 0).any():
            _fail(npz, f"extend: expected ({C}, 2) non-negative finite numbers, got shape {a.shape}")
    if arrays["rms"].shape == (4,):  # written before the arm block: its RMS is never used
        arrays["rms"] = np.r_[arrays["rms"], 1.0]
    expect = {"rms": (len(block_slices(dim)),), "W": (C, K), "b": (C,), "V": (L, K), "c": (L,), "thresholds": (C,), "Wr": (C, K),
              "br": (C,)}
    for k, shp in expect.items():
        if arrays[k].shape != shp:
            _fail(npz, f"{k}: expected shape {shp}, got {arrays[k].shape}")
    if not set(classes) <= set(lr_classes) or not -1 <= neutral_index < C:
        _fail(mj, "state: classes / lr_classes / neutral_index are inconsistent")
    est.descriptor_config_ = est._config()
    est.dim_ = dim
    est.rms_ = arrays["rms"].astype(np.float64)
    est.codebook_ = Codebook(len(cent)).set_centres(cent, sigma2)
    est.posture_codebook_ = posture_codebook
    est.classes_ = np.array(classes)
    est.lr_classes_ = np.array(lr_classes)
    est.W_ = arrays["W"].astype(np.float32)
    est.b_ = arrays["b"].astype(np.float64)
    est.V_ = arrays["V"].astype(np.float32)
    est.c_ = arrays["c"].astype(np.float64)
    est.thresholds_ = arrays["thresholds"].astype(np.float64)
    est.Wr_ = arrays["Wr"].astype(np.float64)
    est.br_ = arrays["br"].astype(np.float64)
    est.extend_ = arrays["extend"].astype(np.float64) if "extend" in arrays else np.zeros((C, 2))
    est.rec_scale_ = rec_scale
    est.negative_wait_ = wait
    est.neutral_index_ = neutral_index
    est.hist_scale_ = hist_scale
    est.training_summary_ = state.get("summary", {})
    est._prepare()
    try:
        live = check_live_defaults(doc.get("live_defaults"), classes)
    except ValueError as e:
        _fail(mj, str(e))
    return GestureModel(estimator=est, name=str(doc.get("name", d.name)), training=doc.get("training") or {},
                        metrics=doc.get("metrics") or {}, created_at=float(doc.get("created_at") or 0.0),
                        live_defaults=live)


def _check_declared_arrays(npz: Path, est: BagOfGesturelets, doc: dict) -> None:
    """Read only the .npy headers of ``arrays.npz`` and refuse the file unless every array is a plain
    numeric array no larger than a model with ``doc``'s labels and ``est``'s codebook sizes can hold: a
    small, highly compressed archive must not make the loader allocate gigabytes."""
    state = doc.get("state") if isinstance(doc.get("state"), dict) else {}
    lr = state.get("lr_classes")
    classes = max(len(doc["labels"]) if isinstance(doc["labels"], list) else 0,
                  len(lr) if isinstance(lr, list) else 0, 1)
    posture = max(int(est.posture_words), _MAX_POSTURE_WORDS)  # the exact checks come after loading
    words = int(est.codebook_size) + posture
    most = {"centres": int(est.codebook_size) * _MAX_FEATURES, "posture_centres": posture * 3,
            "W": classes * words, "V": classes * words, "Wr": classes * words, "extend": classes * 2, "rms": 64}
    default = max(classes, 64)  # b, c, thresholds, br, and any other vector
    try:
        with zipfile.ZipFile(npz) as zf:
            for info in zf.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                        np.lib.format.read_array_header_2_0
                    shape, _, dtype = read(f)
                if dtype.hasobject or dtype.kind not in "fiu" or len(shape) > 2:
                    _fail(npz, f"cannot be read as numeric arrays (array {name!r} is {dtype}, shape {shape})")
                count = int(np.prod(shape, dtype=object))
                if count > most.get(name, default):
                    _fail(npz, f"array {name!r}: shape {shape} is larger than a model of {classes} classes and "
                               f"{words} words can have")
                nbytes = count * dtype.itemsize
                if info.file_size > nbytes + _NPY_SLACK:
                    _fail(npz, f"array {name!r}: {info.file_size} bytes for a {shape} array")
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, zlib.error) as e:
        if isinstance(e, ModelFormatError):
            raise
        _fail(npz, f"cannot be read as numeric arrays ({type(e).__name__}: {e})")


def export_model_archive(directory: str | os.PathLike) -> bytes:
    """Zip a (validated) model folder's two files into bytes."""
    load_model(directory)
    d = Path(directory)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.write(d / MODEL_JSON, MODEL_JSON)
        zf.write(d / ARRAYS, ARRAYS)
    return buf.getvalue()


def import_model_archive(data: bytes, dest_dir: str | os.PathLike) -> GestureModel:
    """Validate a model archive and unpack it into ``dest_dir`` (which must not hold a model yet)."""
    if len(data) > MAX_ARCHIVE_BYTES:
        raise ModelFormatError(f"model archive: larger than {MAX_ARCHIVE_BYTES} bytes")
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        raise ModelFormatError("model archive: not a zip file") from None
    with zf:
        names = zf.namelist()
        if sorted(names) != sorted([MODEL_JSON, ARRAYS]):
            raise ModelFormatError(f"model archive: must contain exactly {MODEL_JSON} and {ARRAYS}, "
                                   f"found {names[:10]}")
        total = sum(i.file_size for i in zf.infolist())
        if total > MAX_ARCHIVE_BYTES:
            raise ModelFormatError("model archive: unpacks to more than the size limit")
        dest = Path(dest_dir)
        if (dest / MODEL_JSON).exists():
            raise ModelFormatError(f"{dest}: already holds a model")
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".import-", dir=dest.parent))
        try:
            for n in (MODEL_JSON, ARRAYS):
                try:
                    (tmp / n).write_bytes(zf.read(n))
                except (zipfile.BadZipFile, OSError, RuntimeError, zlib.error) as e:
                    raise ModelFormatError(f"model archive: cannot read {n} ({e})") from None
            load_model(tmp)  # validate completely before installing
            dest.mkdir(parents=True, exist_ok=True)
            for n in (MODEL_JSON, ARRAYS):
                os.replace(tmp / n, dest / n)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return load_model(dest)


#: the models shipped in the package (``recognition/NAME_model/``), by name: "research", the default,
#: learnt from real recordings under research-use terms (``default_model.build_research_model``);
#: "synthetic", from synthetic data only (no third-party data: for users who need a licence-clean
#: model; ``default_model.build_default_model``)
SHIPPED_MODELS = ("research", "synthetic")
#: the shipped model used when none is named, if it is there (else the next one that is)
DEFAULT_MODEL_NAME = "research"


def shipped_model_dir(name: str) -> Path:
    """The folder of the shipped model ``name`` (whether it exists or not); ValueError for a name
    that is not one of :data:`SHIPPED_MODELS`."""
    if name not in SHIPPED_MODELS:
        raise ValueError(f"no shipped gesture model named {name!r}; shipped: {', '.join(SHIPPED_MODELS)}")
    return Path(__file__).resolve().parent / f"{name}_model"


def shipped_models() -> list[str]:
    """The names of the shipped models present in this installation, the default first."""
    order = [DEFAULT_MODEL_NAME] + [n for n in SHIPPED_MODELS if n != DEFAULT_MODEL_NAME]
    return [n for n in order if (shipped_model_dir(n) / MODEL_JSON).is_file()]


def default_model_name() -> str:
    """:data:`DEFAULT_MODEL_NAME` when it is built, else the first shipped model present."""
    present = shipped_models()
    if not present:
        raise ModelFormatError(f"{shipped_model_dir(DEFAULT_MODEL_NAME).parent}: no shipped gesture model is there "
                               f"({', '.join(n + '_model/' for n in SHIPPED_MODELS)}); "
                               "rebuild one with `gesturelets build-default-model`")
    return present[0]


def default_model_dir() -> Path:
    """The folder of the default shipped model (:func:`default_model_name`)."""
    return shipped_model_dir(default_model_name())


def load_shipped_model(name: str | None = None) -> GestureModel:
    """The shipped model ``name`` (default: :func:`default_model_name`); :class:`ModelFormatError`
    when it is not built in this installation."""
    name = default_model_name() if name is None else name
    try:
        d = shipped_model_dir(name)
    except ValueError as e:
        raise ModelFormatError(str(e)) from None
    if not (d / MODEL_JSON).is_file():
        raise ModelFormatError(f"the shipped gesture model {name!r} is not built in this installation ({d} is "
                               f"missing); build it with `gesturelets build-default-model --recipe {name}`, or "
                               f"use one of: {', '.join(shipped_models()) or 'none'}")
    return load_model(d)


def load_default_model() -> GestureModel:
    return load_shipped_model()


def open_model(spec: str | os.PathLike | None = None) -> GestureModel:
    """A model by what a user types: nothing (the default shipped model), a shipped model's name
    (:data:`SHIPPED_MODELS`; a folder of that name in the working directory wins), or a model
    folder."""
    if spec is None or str(spec) == "":
        return load_shipped_model()
    if str(spec) in SHIPPED_MODELS and not Path(spec).is_dir():
        return load_shipped_model(str(spec))
    return load_model(spec)
