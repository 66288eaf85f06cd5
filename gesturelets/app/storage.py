"""Storage: SQLite (WAL mode, every write in a transaction) plus files under ``data_dir``.

Layout::

    data_dir/gesturelets.sqlite3     rows: clips, jobs, datasets, models, evaluations, events
    data_dir/clips/<id>/             upload.<ext> (the file as uploaded), skeletons.json
    data_dir/models/<id>/            a saved GestureModel (recognition.model_io: npz + JSON)
    data_dir/tmp/                    uploads and jobs in progress; emptied at every start
    data_dir/media/                  videos that file sources may read (GESTURE_SOURCE_ROOTS adds folders)
    data_dir/server.lock             held by the running server (:class:`DataDirLock`)

Files are written under ``tmp/`` (or as ``.name.tmp``) and renamed into place, so nothing
half-written is ever visible; a restart empties ``tmp/`` and marks interrupted jobs failed.

Reads return frozen records (:class:`JobRecord`, :class:`ClipRecord`, :class:`DatasetRecord`,
:class:`ModelRecord`, :class:`EvaluationRecord`, :class:`EventRecord`): a row's columns, JSON columns
decoded. The REST API's request and response models (``app/schemas.py``) are made from them.

The streaming side writes detections through :meth:`Storage.add_events`.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import sqlite3
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from gesturelets.app.errors import UserError

SCHEMA_VERSION = 1
ACTIVE_JOB_STATES = ("queued", "running")
FINISHED_JOB_STATES = ("succeeded", "failed", "cancelled")
INTERRUPTED = "interrupted by a server restart; start it again"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, state TEXT NOT NULL, progress REAL NOT NULL DEFAULT 0,
    message TEXT NOT NULL DEFAULT '', error TEXT, result TEXT, params TEXT NOT NULL DEFAULT '{}',
    target_id TEXT, created_at REAL NOT NULL, updated_at REAL NOT NULL);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE TABLE IF NOT EXISTS clips (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, kind TEXT NOT NULL, state TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0, error TEXT, frames INTEGER, fps REAL, width INTEGER, height INTEGER,
    joint_set TEXT, space TEXT, tracks TEXT NOT NULL DEFAULT '[]', has_video INTEGER NOT NULL DEFAULT 0,
    upload_file TEXT, upload_format TEXT, segments TEXT NOT NULL DEFAULT '[]', job_id TEXT,
    meta TEXT NOT NULL DEFAULT '{}', created_at REAL NOT NULL, fully_labelled INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS datasets (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, created_at REAL NOT NULL, updated_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS dataset_clips (
    dataset_id TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    clip_id TEXT NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
    split TEXT NOT NULL, position INTEGER NOT NULL, PRIMARY KEY (dataset_id, clip_id));
CREATE TABLE IF NOT EXISTS models (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, origin TEXT NOT NULL, labels TEXT NOT NULL DEFAULT '[]',
    joint_set TEXT, params TEXT NOT NULL DEFAULT '{}', summary TEXT NOT NULL DEFAULT '{}',
    metrics TEXT NOT NULL DEFAULT '{}', dataset_id TEXT, job_id TEXT, active INTEGER NOT NULL DEFAULT 0,
    created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS evaluations (
    id TEXT PRIMARY KEY, model_id TEXT NOT NULL, dataset_id TEXT NOT NULL, protocol TEXT NOT NULL,
    params TEXT NOT NULL DEFAULT '{}', job_id TEXT NOT NULL, result TEXT, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, time REAL NOT NULL, source TEXT, model_id TEXT,
    track INTEGER NOT NULL, label TEXT NOT NULL, start INTEGER NOT NULL, "end" INTEGER NOT NULL,
    emitted INTEGER NOT NULL, score REAL, probability REAL);
CREATE INDEX IF NOT EXISTS events_time ON events(time);
"""

# columns added after a table was first released: (table, column, declaration)
_ADDED_COLUMNS = (("clips", "fully_labelled", "INTEGER NOT NULL DEFAULT 0"),)

_JSON_COLUMNS = {"result", "params", "tracks", "segments", "meta", "labels", "summary", "metrics"}


class NotFound(KeyError):
    """No row with that id."""

    def __init__(self, what: str, ident: Any):
        super().__init__(f"no {what} with id {ident!r}")
        self.what, self.ident = what, ident

    def __str__(self) -> str:
        return self.args[0]


@dataclass(frozen=True)
class JobRecord:
    id: str
    kind: str
    state: str
    progress: float
    message: str
    error: str | None
    result: dict | None
    params: dict
    target_id: str | None
    created_at: float
    updated_at: float


@dataclass(frozen=True)
class ClipRecord:
    id: str
    name: str
    kind: str
    state: str
    progress: float
    error: str | None
    frames: int | None
    fps: float | None
    width: int | None
    height: int | None
    joint_set: str | None
    space: str | None
    tracks: list[dict]  # [{id, start, end}]
    has_video: bool
    upload_file: str | None
    upload_format: str | None
    segments: list[dict]  # [{track, label, start, end}]
    job_id: str | None
    meta: dict
    created_at: float
    # every gesture in the clip is labelled: its unlabelled time is negative (training, evaluation)
    fully_labelled: bool = False

    @classmethod
    def of(cls, row: dict) -> "ClipRecord":
        return cls(**{**row, "has_video": bool(row["has_video"]), "fully_labelled": bool(row["fully_labelled"])})


@dataclass(frozen=True)
class DatasetClipRecord:
    clip_id: str
    split: str


@dataclass(frozen=True)
class DatasetRecord:
    id: str
    name: str
    clips: tuple[DatasetClipRecord, ...]
    created_at: float
    updated_at: float


@dataclass(frozen=True)
class ModelRecord:
    id: str
    name: str
    origin: str
    labels: list[str]
    joint_set: str | None
    params: dict
    summary: dict
    metrics: dict
    dataset_id: str | None
    job_id: str | None
    active: bool
    created_at: float

    @classmethod
    def of(cls, row: dict) -> "ModelRecord":
        return cls(**{**row, "active": bool(row["active"])})


@dataclass(frozen=True)
class EvaluationRecord:
    id: str
    model_id: str
    dataset_id: str
    protocol: str
    params: dict
    job_id: str
    result: dict | None
    created_at: float
    state: str  # of its job
    progress: float
    error: str | None


@dataclass(frozen=True)
class EventRecord:
    id: int
    time: float
    source: str | None
    model_id: str | None
    track: int
    label: str
    start: int
    end: int
    emitted: int
    score: float | None
    probability: float | None


def new_id(prefix: str = "") -> str:
    return prefix + secrets.token_hex(6)


def _row(row: sqlite3.Row | None) -> dict | None:
    if row is None:
        return None
    out = dict(row)
    for k in _JSON_COLUMNS & out.keys():
        if out[k] is not None:
            out[k] = json.loads(out[k])
    return out


def dump_json(v: Any) -> str:
    """Compact JSON (no NaN) that also takes numpy scalars and arrays and paths."""
    return json.dumps(v, separators=(",", ":"), allow_nan=False, default=_json_default)


def _json_default(o: Any) -> Any:
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def clean_json(v: Any) -> Any:
    """Round-trip through JSON: numpy scalars become numbers, NaN/inf become null."""
    import math

    def fix(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {str(k): fix(val) for k, val in x.items()}
        if isinstance(x, (list, tuple)):
            return [fix(i) for i in x]
        return x
    return fix(json.loads(json.dumps(v, default=_json_default, allow_nan=True)))


class Storage:
    def __init__(self, data_dir: str | os.PathLike):
        self.data_dir = Path(data_dir).expanduser().resolve()
        self.clips_dir = self.data_dir / "clips"
        self.models_dir = self.data_dir / "models"
        self.tmp_dir = self.data_dir / "tmp"
        self.import_dir = self.data_dir / "import"
        self.media_dir = self.data_dir / "media"
        for d in (self.data_dir, self.clips_dir, self.models_dir, self.tmp_dir, self.import_dir, self.media_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.db_path = self.data_dir / "gesturelets.sqlite3"
        self._lock = threading.RLock()
        self._conn = sqlite3.connect(self.db_path, check_same_thread=False, isolation_level=None, timeout=30)
        self._conn.row_factory = sqlite3.Row
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=NORMAL")
        self._conn.execute("PRAGMA foreign_keys=ON")
        with self.tx() as c:
            for stmt in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
                c.execute(stmt)
            # a data folder from before a column existed gets it, with its default
            for table, column, decl in _ADDED_COLUMNS:
                if column not in {r[1] for r in c.execute(f"PRAGMA table_info({table})")}:
                    c.execute(f"ALTER TABLE {table} ADD COLUMN {column} {decl}")
            c.execute("INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))

    # -- plumbing -------------------------------------------------------------------------------------
    @contextmanager
    def tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (BEGIN IMMEDIATE ... COMMIT, ROLLBACK on any error)."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            else:
                self._conn.execute("COMMIT")

    def _one(self, sql: str, args: Iterable = ()) -> dict | None:
        with self._lock:
            return _row(self._conn.execute(sql, tuple(args)).fetchone())

    def _all(self, sql: str, args: Iterable = ()) -> list[dict]:
        with self._lock:
            return [_row(r) for r in self._conn.execute(sql, tuple(args)).fetchall()]

    def close(self) -> None:
        with self._lock:
            try:
                self._conn.close()
            except sqlite3.Error:
                pass

    def new_tmp_dir(self, prefix: str = "") -> Path:
        return Path(_mkdtemp(self.tmp_dir, prefix))

    def startup_recovery(self) -> dict:
        """After a restart: interrupted jobs (and the clips they were extracting) become failed; the
        temporary folder is emptied. Finished clips, labels and models stay."""
        now = time.time()
        with self.tx() as c:
            jobs = c.execute("UPDATE jobs SET state='failed', error=?, updated_at=? WHERE state IN ('queued','running')",
                             (INTERRUPTED, now)).rowcount
            clips = c.execute("UPDATE clips SET state='failed', error=? WHERE state IN ('pending','extracting')",
                              (INTERRUPTED,)).rowcount
        shutil.rmtree(self.tmp_dir, ignore_errors=True)
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        # a folder without a row (a crash between the rename and the insert) is half-registered: drop it
        for folder, table in ((self.models_dir, "models"), (self.clips_dir, "clips")):
            known = {r["id"] for r in self._all(f"SELECT id FROM {table}")}
            for d in folder.iterdir():
                if d.name not in known:
                    if d.is_dir():
                        shutil.rmtree(d, ignore_errors=True)
                    else:
                        d.unlink(missing_ok=True)
        return {"jobs_failed": jobs, "clips_failed": clips}

    # -- jobs -----------------------------------------------------------------------------------------
    def create_job(self, kind: str, params: dict | None = None, target_id: str | None = None,
                   message: str = "queued", c: sqlite3.Connection | None = None) -> str:
        """A queued job (in transaction ``c`` when given); returns its id."""
        now = time.time()
        job_id = new_id("j")
        sql = ("INSERT INTO jobs(id, kind, state, progress, message, params, target_id, created_at, updated_at) "
               "VALUES (?,?,?,?,?,?,?,?,?)")
        args = (job_id, kind, "queued", 0.0, message, dump_json(params or {}), target_id, now, now)
        if c is not None:
            c.execute(sql, args)
        else:
            with self.tx() as cc:
                cc.execute(sql, args)
        return job_id

    def get_job(self, job_id: str) -> JobRecord:
        row = self._one("SELECT * FROM jobs WHERE id=?", (job_id,))
        if row is None:
            raise NotFound("job", job_id)
        return JobRecord(**row)

    def list_jobs(self, state: str | None = None, kind: str | None = None, limit: int = 200) -> list[JobRecord]:
        sql, args = "SELECT * FROM jobs WHERE 1=1", []
        if state:
            sql += " AND state=?"
            args.append(state)
        if kind:
            sql += " AND kind=?"
            args.append(kind)
        sql += " ORDER BY created_at DESC, id LIMIT ?"
        args.append(limit)
        return [JobRecord(**r) for r in self._all(sql, args)]

    def update_job(self, job_id: str, **fields: Any) -> JobRecord:
        if not fields:
            return self.get_job(job_id)
        fields["updated_at"] = time.time()
        cols = ", ".join(f"{k}=?" for k in fields)
        vals = [(dump_json(v) if k in _JSON_COLUMNS and v is not None else v) for k, v in fields.items()]
        with self.tx() as c:
            c.execute(f"UPDATE jobs SET {cols} WHERE id=?", (*vals, job_id))
        return self.get_job(job_id)

    def job_counts(self) -> list[tuple[str, str, int]]:
        with self._lock:
            return [tuple(r) for r in self._conn.execute(
                "SELECT kind, state, COUNT(*) FROM jobs GROUP BY kind, state").fetchall()]

    # -- clips ----------------------------------------------------------------------------------------
    def clip_dir(self, clip_id: str) -> Path:
        return self.clips_dir / clip_id

    def create_clip_with_job(self, clip_id: str, name: str, kind: str, upload_file: str, upload_format: str,
                             job_params: dict) -> tuple[ClipRecord, JobRecord]:
        now = time.time()
        with self.tx() as c:
            job_id = self.create_job("extract", job_params, target_id=clip_id, c=c)
            c.execute("INSERT INTO clips(id, name, kind, state, progress, has_video, upload_file, upload_format, "
                      "job_id, created_at) VALUES (?,?,?,?,?,?,?,?,?,?)",
                      (clip_id, name, kind, "pending", 0.0, int(kind == "video"), upload_file, upload_format,
                       job_id, now))
        return self.get_clip(clip_id), self.get_job(job_id)

    def insert_ready_clip(self, c: sqlite3.Connection, clip_id: str, name: str, summary: dict,
                          segments: list[dict], meta: dict | None = None, upload_format: str = "skeleton-sequence",
                          job_id: str | None = None) -> None:
        c.execute("INSERT INTO clips(id, name, kind, state, progress, frames, fps, width, height, joint_set, space, "
                  "tracks, has_video, upload_file, upload_format, segments, job_id, meta, created_at) "
                  "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                  (clip_id, name, "skeletons", "ready", 1.0, summary["frames"], summary["fps"], summary.get("width"),
                   summary.get("height"), summary["joint_set"], summary.get("space", "image"),
                   dump_json(summary["tracks"]), 0, None, upload_format, dump_json(segments), job_id, dump_json(meta or {}),
                   time.time()))

    def get_clip(self, clip_id: str) -> ClipRecord:
        row = self._one("SELECT * FROM clips WHERE id=?", (clip_id,))
        if row is None:
            raise NotFound("clip", clip_id)
        return ClipRecord.of(row)

    def list_clips(self, state: str | None = None, limit: int = 1000, offset: int = 0) -> list[ClipRecord]:
        sql, args = "SELECT * FROM clips", []
        if state:
            sql += " WHERE state=?"
            args.append(state)
        sql += " ORDER BY created_at DESC, id LIMIT ? OFFSET ?"
        args += [limit, offset]
        return [ClipRecord.of(r) for r in self._all(sql, args)]

    def clips_exist(self, clip_ids: Iterable[str]) -> list[str]:
        """The ids among ``clip_ids`` that have no clip."""
        ids = list(dict.fromkeys(clip_ids))
        if not ids:
            return []
        found = set()
        with self._lock:
            for i in range(0, len(ids), 500):
                chunk = ids[i:i + 500]
                q = ",".join("?" * len(chunk))
                found |= {r[0] for r in self._conn.execute(f"SELECT id FROM clips WHERE id IN ({q})", chunk)}
        return [i for i in ids if i not in found]

    def update_clip(self, clip_id: str, **fields: Any) -> None:
        if not fields:
            return
        cols = ", ".join(f"{k}=?" for k in fields)
        vals = [(dump_json(v) if k in _JSON_COLUMNS and v is not None else v) for k, v in fields.items()]
        with self.tx() as c:
            c.execute(f"UPDATE clips SET {cols} WHERE id=?", (*vals, clip_id))

    def set_segments(self, clip_id: str, segments: list[dict]) -> None:
        with self.tx() as c:
            n = c.execute("UPDATE clips SET segments=? WHERE id=?", (dump_json(segments), clip_id)).rowcount
        if not n:
            raise NotFound("clip", clip_id)

    def set_fully_labelled(self, clip_id: str, value: bool) -> None:
        with self.tx() as c:
            n = c.execute("UPDATE clips SET fully_labelled=? WHERE id=?", (int(bool(value)), clip_id)).rowcount
        if not n:
            raise NotFound("clip", clip_id)

    def delete_clip(self, clip_id: str) -> None:
        with self.tx() as c:
            n = c.execute("DELETE FROM clips WHERE id=?", (clip_id,)).rowcount
        if not n:
            raise NotFound("clip", clip_id)
        _remove_tree(self.clip_dir(clip_id), self.tmp_dir)

    # -- datasets -------------------------------------------------------------------------------------
    def _dataset(self, row: dict) -> DatasetRecord:
        clips = self._all("SELECT clip_id, split FROM dataset_clips WHERE dataset_id=? ORDER BY position",
                          (row["id"],))
        return DatasetRecord(**row, clips=tuple(DatasetClipRecord(**c) for c in clips))

    def get_dataset(self, dataset_id: str) -> DatasetRecord:
        row = self._one("SELECT * FROM datasets WHERE id=?", (dataset_id,))
        if row is None:
            raise NotFound("dataset", dataset_id)
        return self._dataset(row)

    def list_datasets(self) -> list[DatasetRecord]:
        return [self._dataset(r) for r in self._all("SELECT * FROM datasets ORDER BY created_at DESC, id")]

    def _write_dataset_clips(self, c: sqlite3.Connection, dataset_id: str, clips: list[dict]) -> None:
        c.execute("DELETE FROM dataset_clips WHERE dataset_id=?", (dataset_id,))
        c.executemany("INSERT INTO dataset_clips(dataset_id, clip_id, split, position) VALUES (?,?,?,?)",
                      [(dataset_id, x["clip_id"], x["split"], i) for i, x in enumerate(clips)])

    def create_dataset(self, name: str, clips: list[dict], c: sqlite3.Connection | None = None,
                       dataset_id: str | None = None) -> str:
        dataset_id = dataset_id or new_id("d")
        now = time.time()

        def run(cc: sqlite3.Connection) -> None:
            cc.execute("INSERT INTO datasets(id, name, created_at, updated_at) VALUES (?,?,?,?)",
                       (dataset_id, name, now, now))
            self._write_dataset_clips(cc, dataset_id, clips)
        if c is not None:
            run(c)
        else:
            with self.tx() as cc:
                run(cc)
        return dataset_id

    def replace_dataset(self, dataset_id: str, name: str | None, clips: list[dict] | None) -> DatasetRecord:
        with self.tx() as c:
            if c.execute("SELECT 1 FROM datasets WHERE id=?", (dataset_id,)).fetchone() is None:
                raise NotFound("dataset", dataset_id)
            if name is not None:
                c.execute("UPDATE datasets SET name=? WHERE id=?", (name, dataset_id))
            if clips is not None:
                self._write_dataset_clips(c, dataset_id, clips)
            c.execute("UPDATE datasets SET updated_at=? WHERE id=?", (time.time(), dataset_id))
        return self.get_dataset(dataset_id)

    def delete_dataset(self, dataset_id: str) -> None:
        with self.tx() as c:
            if not c.execute("DELETE FROM datasets WHERE id=?", (dataset_id,)).rowcount:
                raise NotFound("dataset", dataset_id)

    # -- models ---------------------------------------------------------------------------------------
    def model_dir(self, model_id: str) -> Path:
        return self.models_dir / model_id

    def insert_model(self, model_id: str, name: str, origin: str, info: dict, dataset_id: str | None = None,
                     job_id: str | None = None, c: sqlite3.Connection | None = None) -> None:
        sql = ("INSERT INTO models(id, name, origin, labels, joint_set, params, summary, metrics, dataset_id, job_id, "
               "active, created_at) VALUES (?,?,?,?,?,?,?,?,?,?,0,?)")
        args = (model_id, name, origin, dump_json(info.get("labels", [])), info.get("joint_set"),
                dump_json(clean_json(info.get("params", {}))), dump_json(clean_json(info.get("summary", {}))),
                dump_json(clean_json(info.get("metrics", {}))), dataset_id, job_id, time.time())
        if c is not None:
            c.execute(sql, args)
        else:
            with self.tx() as cc:
                cc.execute(sql, args)

    def get_model(self, model_id: str) -> ModelRecord:
        row = self._one("SELECT * FROM models WHERE id=?", (model_id,))
        if row is None:
            raise NotFound("model", model_id)
        return ModelRecord.of(row)

    def list_models(self) -> list[ModelRecord]:
        return [ModelRecord.of(r) for r in self._all("SELECT * FROM models ORDER BY created_at DESC, id")]

    def active_model(self) -> ModelRecord | None:
        row = self._one("SELECT * FROM models WHERE active=1")
        return None if row is None else ModelRecord.of(row)

    def set_active_model(self, model_id: str) -> None:
        with self.tx() as c:
            if c.execute("SELECT 1 FROM models WHERE id=?", (model_id,)).fetchone() is None:
                raise NotFound("model", model_id)
            c.execute("UPDATE models SET active=0 WHERE active=1")
            c.execute("UPDATE models SET active=1 WHERE id=?", (model_id,))

    def update_model_metrics(self, model_id: str, metrics: dict) -> None:
        with self.tx() as c:
            c.execute("UPDATE models SET metrics=? WHERE id=?", (dump_json(clean_json(metrics)), model_id))

    def delete_model(self, model_id: str) -> None:
        """Deletes the row and folder; the caller checks it is not the active one (409)."""
        with self.tx() as c:
            row = c.execute("SELECT active FROM models WHERE id=?", (model_id,)).fetchone()
            if row is None:
                raise NotFound("model", model_id)
            if row[0]:
                raise ValueError("active")
            c.execute("DELETE FROM models WHERE id=?", (model_id,))
        _remove_tree(self.model_dir(model_id), self.tmp_dir)

    # -- evaluations ----------------------------------------------------------------------------------
    def create_evaluation_with_job(self, model_id: str, dataset_id: str, protocol: str, params: dict,
                                   job_params: dict) -> tuple[EvaluationRecord, JobRecord]:
        ev_id = new_id("e")
        with self.tx() as c:
            job_id = self.create_job("evaluate", {**job_params, "evaluation_id": ev_id}, target_id=ev_id, c=c)
            c.execute("INSERT INTO evaluations(id, model_id, dataset_id, protocol, params, job_id, created_at) "
                      "VALUES (?,?,?,?,?,?,?)", (ev_id, model_id, dataset_id, protocol, dump_json(params), job_id,
                                                 time.time()))
        return self.get_evaluation(ev_id), self.get_job(job_id)

    _EVAL_SQL = ("SELECT e.*, j.state AS state, j.progress AS progress, j.error AS error FROM evaluations e "
                 "JOIN jobs j ON j.id = e.job_id")

    def get_evaluation(self, ev_id: str) -> EvaluationRecord:
        row = self._one(self._EVAL_SQL + " WHERE e.id=?", (ev_id,))
        if row is None:
            raise NotFound("evaluation", ev_id)
        return EvaluationRecord(**row)

    def list_evaluations(self, model_id: str | None = None, dataset_id: str | None = None) -> list[EvaluationRecord]:
        sql, args = self._EVAL_SQL + " WHERE 1=1", []
        if model_id:
            sql += " AND e.model_id=?"
            args.append(model_id)
        if dataset_id:
            sql += " AND e.dataset_id=?"
            args.append(dataset_id)
        return [EvaluationRecord(**r) for r in self._all(sql + " ORDER BY e.created_at DESC, e.id", args)]

    def set_evaluation_result(self, ev_id: str, result: dict) -> None:
        with self.tx() as c:
            c.execute("UPDATE evaluations SET result=? WHERE id=?", (dump_json(clean_json(result)), ev_id))

    # -- events ---------------------------------------------------------------------------------------
    def add_events(self, events: Iterable[Any], source: str | None = None, model_id: str | None = None,
                   time_s: float | None = None) -> list[int]:
        """Store gesture detections (``Detection`` objects or their ``to_dict()`` dicts:
        track, label, start, end, emitted, score, probability). ``source`` names the stream
        (e.g. ``"ws:<client>"`` or ``"source:<id>"``); ``time_s`` defaults to now. Returns the new ids."""
        now = time.time() if time_s is None else float(time_s)
        rows = []
        for e in events:
            d = e.to_dict() if hasattr(e, "to_dict") else dict(e)
            rows.append((float(d.get("time", now)), source, model_id, int(d["track"]), str(d["label"]),
                         int(d["start"]), int(d["end"]), int(d.get("emitted", d["end"])),
                         None if d.get("score") is None else float(d["score"]),
                         None if d.get("probability") is None else float(d["probability"])))
        if not rows:
            return []
        ids = []
        with self.tx() as c:
            for r in rows:
                ids.append(c.execute('INSERT INTO events(time, source, model_id, track, label, start, "end", emitted, '
                                     'score, probability) VALUES (?,?,?,?,?,?,?,?,?,?)', r).lastrowid)
        return ids

    def list_events(self, since: float | None = None, until: float | None = None, track: int | None = None,
                    label: str | None = None, source: str | None = None, after_id: int | None = None,
                    limit: int = 100) -> list[EventRecord]:
        sql, args = "SELECT * FROM events WHERE 1=1", []
        for cond, val in (("time >= ?", since), ("time < ?", until), ("track = ?", track), ("label = ?", label),
                          ("source = ?", source), ("id > ?", after_id)):
            if val is not None:
                sql += f" AND {cond}"
                args.append(val)
        sql += " ORDER BY id DESC LIMIT ?"
        args.append(limit)
        return [EventRecord(**r) for r in self._all(sql, args)]


def _mkdtemp(parent: Path, prefix: str) -> str:
    import tempfile
    parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkdtemp(prefix=prefix or "t", dir=parent)


def _remove_tree(path: Path, tmp_dir: Path) -> None:
    """Move the folder into tmp/ first (atomic), then delete it, so a crash never leaves half of it."""
    if not path.exists():
        return
    trash = tmp_dir / f"trash-{path.name}-{secrets.token_hex(3)}"
    try:
        os.replace(path, trash)
    except OSError:
        trash = path
    shutil.rmtree(trash, ignore_errors=True)


class DataDirInUse(UserError):
    """Another server holds the data folder."""


class DataDirLock:
    """An exclusive lock on ``data_dir/server.lock`` for as long as a server uses the folder: a second
    server on the same folder would mark the first one's running jobs failed and empty its tmp/. The
    kernel drops the lock when the process dies (a kill -9 included), so a restart never finds it stale."""

    FILE = "server.lock"

    def __init__(self, data_dir: str | os.PathLike):
        self.path = Path(data_dir).expanduser().resolve() / self.FILE
        self._fd: int | None = None

    def acquire(self) -> "DataDirLock":
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise DataDirInUse(f"another gesturelets server (pid {holder}) is using the data folder "
                               f"{self.path.parent}; stop it first, or give this one its own GESTURE_DATA_DIR") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the lock
            self._fd = None
