"""Multi-person tracker: stable ids for the people a pose model finds frame after frame.

Per frame (``Tracker.update``):

1. every track predicts where it is now (last pose + its translation velocity, extrapolated for at
   most ``max_predict`` frames);
2. similarity track x detection = ``oks_weight`` * OKS (COCO keypoint similarity, per-joint sigmas,
   scale = the predicted box area) + (1 - ``oks_weight``) * box IoU; the search area of a track
   grows by ``lost_growth`` per missed frame so a person who left for a moment can be found again;
3. Hungarian assignment (``scipy.optimize.linear_sum_assignment``) on cost = 1 - similarity, first
   for the tracks seen in the previous frame, then for the lost ones (a lost track cannot steal a
   detection from a track that was just seen); pairs costlier than ``max_cost`` stay unmatched;
4. an unmatched detection starts a tentative track unless it is a second detection of a body
   already taken in this frame (OKS over their common joints, at the larger one's scale, above
   ``birth_suppression``, with a detection matched or starting a track, best score first: at large
   processing sizes MoveNet can give one body two slots, and both would otherwise start tracks in
   the same frame); it is confirmed (and gets the next id, from 0
   upward) after ``min_hits`` consecutive hits; a tentative track that misses a frame is dropped;
   a confirmed track dies after ``max_age`` frames without a match (until then, a person who
   comes back keeps the id);
5. keypoints of each track are smoothed with a One-Euro filter (Casiez et al., CHI 2012): an
   adaptive low-pass whose cutoff rises with speed, so still joints stop jittering, here with a
   trend term so that a joint moving steadily is not trailed at all. It only looks at the past:
   no frame is delayed. The defaults favour fast wrists over stillness: on synthetic joints
   (body 250 px, 30 fps) a still joint jitters 37 % less (3 px noise) to 56 % less (1.5 px); at
   constant speed the lag is ~0.1 px; a 40 px, 2-3 Hz wave keeps within 10 % of the raw error at
   3 px noise (up to 40 % worse at 1.5 px). Lower ``beta`` smooths more and lags waves more.

Only confirmed tracks matched in this frame are returned. The cost is a few numpy operations on
(tracks x detections x joints) arrays per frame: tens of microseconds for a handful of people.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment

from gesturelets.skeletons.joints import get_joint_set
from gesturelets.inference.types import Person, TrackedPerson

__all__ = ["TrackerConfig", "Tracker", "OneEuroFilter", "keypoint_sigmas", "oks_matrix", "iou_matrix"]

# COCO keypoint sigmas (cocoapi), by joint name; joints of other sets fall back to their
# closest equivalent or DEFAULT_SIGMA.
_COCO_SIGMAS = {
    "nose": 0.026, "l_eye": 0.025, "r_eye": 0.025, "l_ear": 0.035, "r_ear": 0.035,
    "l_shoulder": 0.079, "r_shoulder": 0.079, "l_elbow": 0.072, "r_elbow": 0.072,
    "l_wrist": 0.062, "r_wrist": 0.062, "l_hip": 0.107, "r_hip": 0.107,
    "l_knee": 0.087, "r_knee": 0.087, "l_ankle": 0.089, "r_ankle": 0.089,
    "neck": 0.079, "head": 0.035, "hip_centre": 0.107,
}
DEFAULT_SIGMA = 0.08


def keypoint_sigmas(joint_set: str) -> np.ndarray:
    """Per-joint OKS sigmas for a joint set (COCO's values by joint name)."""
    js = get_joint_set(joint_set)
    return np.array([_COCO_SIGMAS.get(n, DEFAULT_SIGMA) for n in js.joints], dtype=np.float64)


class TrackerConfig(BaseModel):
    """Tracker parameters; frame counts are in frames of the source."""

    model_config = ConfigDict(extra="forbid")

    min_hits: int = Field(3, ge=1, description="consecutive matches before a track is confirmed and output")
    max_age: int = Field(30, ge=0, description="frames a confirmed track survives without a match")
    max_cost: float = Field(0.8, gt=0, le=1, description="1 - similarity above which a pair is not matched")
    oks_weight: float = Field(0.7, ge=0, le=1, description="weight of OKS in the similarity (IoU gets the rest)")
    keypoint_threshold: float = Field(0.2, ge=0, lt=1, description="joints scoring at or below are ignored")
    min_keypoints: int = Field(3, ge=1, description="joints a detection needs to start a track")
    lost_growth: float = Field(0.15, ge=0, description="search-area growth (side length) per missed frame")
    max_growth: float = Field(3.0, ge=1, description="the search area grows to at most this many times its size")
    max_predict: int = Field(5, ge=0, description="at most this many frames of velocity extrapolation")
    lost_search: bool = Field(True, description="lost tracks match people inside their grown search area "
                                                "(of similar size, any pose) instead of by IoU")
    birth_suppression: float = Field(0.6, ge=0, le=1, description="no new track from a detection whose OKS "
                                                                  "(common joints, larger one's scale) with "
                                                                  "one matched or born in the same frame is "
                                                                  "above this: the same body twice")
    smoothing: bool = True
    fps: float = Field(30.0, gt=0, description="nominal frame rate: time base of the smoothing filter")
    min_cutoff: float = Field(1.0, gt=0, description="One-Euro cutoff (Hz) of a still joint")
    beta: float = Field(60.0, ge=0, description="One-Euro cutoff increase (Hz) per body size per second")
    d_cutoff: float = Field(10.0, gt=0, description="One-Euro cutoff (Hz) of the velocity estimate")


def _alpha(te: np.ndarray | float, cutoff: np.ndarray | float) -> np.ndarray:
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff, dtype=np.float64))
    return 1.0 / (1.0 + tau / np.asarray(te, dtype=np.float64))


class OneEuroFilter:
    """One-Euro filter (speed-adaptive low-pass) with a trend term, over (J, 2) points.

    Plain One-Euro trails a joint moving at constant speed by speed / (2 pi cutoff); here the
    low-pass pulls towards the PREDICTED position (previous estimate + filtered velocity x dt, as
    in Holt's double exponential smoothing), which removes that steady-state lag. The cutoff is
    ``min_cutoff + beta * speed`` with speed in body sizes (``scale`` px) per second, so the
    filter behaves the same at any resolution.

    ``__call__(points, valid, dt, scale)``: points (J, 2), valid (J,) bool, dt seconds since the
    previous call. Invalid joints keep their state; a joint unseen for longer than ``reset_after``
    seconds restarts from its new raw value.
    """

    def __init__(self, joints: int, min_cutoff: float = 1.0, beta: float = 60.0, d_cutoff: float = 10.0,
                 reset_after: float = 0.2):
        self.min_cutoff, self.beta, self.d_cutoff, self.reset_after = min_cutoff, beta, d_cutoff, reset_after
        self.x = np.full((joints, 2), np.nan)
        self.dx = np.zeros((joints, 2))
        self.age = np.full(joints, np.inf)  # seconds since each joint was last updated

    def __call__(self, points: np.ndarray, valid: np.ndarray, dt: float, scale: float) -> np.ndarray:
        dt = max(float(dt), 1e-6)
        self.age += dt
        points = np.asarray(points, dtype=np.float64)
        fresh = valid & (~np.isfinite(self.x[:, 0]) | (self.age > self.reset_after + 1e-9))
        upd = (valid & ~fresh)[:, None]
        # Computed for every joint (cheaper than masking 17 rows), then kept where it applies.
        te = np.maximum(self.age, 1e-6)[:, None]
        speed = np.sqrt((self.dx ** 2).sum(1, keepdims=True)) / max(scale, 1e-6)
        a = _alpha(te, self.min_cutoff + self.beta * speed)
        with np.errstate(invalid="ignore"):
            x_hat = a * points + (1 - a) * (self.x + self.dx * te)
            ad = _alpha(te, self.d_cutoff)
            dx_new = ad * (x_hat - self.x) / te + (1 - ad) * self.dx
        self.x = np.where(upd, x_hat, np.where(fresh[:, None], points, self.x))
        self.dx = np.where(upd, dx_new, np.where(fresh[:, None], 0.0, self.dx))
        self.age[valid] = 0.0
        return np.where(upd, x_hat, points)


def intersection_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of boxes a (N, 4) with b (M, 4), (x0, y0, x1, y1)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    return np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)


def _areas(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return (boxes[:, 2] - boxes[:, 0]).clip(0) * (boxes[:, 3] - boxes[:, 1]).clip(0)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes a (N, 4) against b (M, 4), (x0, y0, x1, y1)."""
    inter = intersection_matrix(a, b)
    union = _areas(a)[:, None] + _areas(b)[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def oks_matrix(a: np.ndarray, a_valid: np.ndarray, area: np.ndarray, b: np.ndarray, b_valid: np.ndarray,
               sigmas: np.ndarray) -> np.ndarray:
    """OKS of poses a (N, J, 2) against b (M, J, 2) over joints valid in both; ``area`` (N,) is the
    squared scale of each pose of a. Pairs with no joint in common get 0."""
    d2 = ((a[:, None] - b[None, :]) ** 2).sum(-1)  # (N, M, J)
    k2 = (2.0 * sigmas) ** 2
    both = a_valid[:, None, :] & b_valid[None, :, :]
    with np.errstate(invalid="ignore", over="ignore"):
        e = np.exp(-d2 / (2.0 * np.maximum(area, 1.0)[:, None, None] * k2[None, None, :]))
    e = np.where(both, e, 0.0)
    n = both.sum(-1)
    return np.where(n > 0, e.sum(-1) / np.maximum(n, 1), 0.0)


def _box_of(person: Person, valid: np.ndarray) -> np.ndarray:
    box = np.asarray(person.box, dtype=np.float64).reshape(-1)
    if box.size == 4 and np.isfinite(box).all() and box[2] > box[0] and box[3] > box[1]:
        return box
    pts = np.asarray(person.keypoints, dtype=np.float64)[valid, :2]
    if len(pts) == 0:
        return np.array([0.0, 0.0, 0.0, 0.0])
    x0, y0 = pts.min(0)
    x1, y1 = pts.max(0)
    pad = 0.1 * max(x1 - x0, y1 - y0, 1.0)
    return np.array([x0 - pad, y0 - pad, x1 + pad, y1 + pad])


@dataclass
class _Track:
    uid: int                      # internal, also for tentative tracks
    keypoints: np.ndarray         # (J, 3) last raw detection
    valid: np.ndarray             # (J,) bool
    box: np.ndarray               # (4,)
    last_frame: int
    filter: OneEuroFilter | None
    hits: int = 1
    track_id: int | None = None   # public id once confirmed
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # px per frame
    history: list = field(default_factory=list)  # (frame, Person) before confirmation
    score: float = 0.0

    @property
    def confirmed(self) -> bool:
        return self.track_id is not None


class Tracker:
    """Gives each person a stable integer id across frames. See the module docstring."""

    def __init__(self, config: TrackerConfig | dict | None = None, joint_set: str = "coco17"):
        if isinstance(config, dict):
            config = TrackerConfig(**config)
        self.config = config or TrackerConfig()
        self.joint_set = get_joint_set(joint_set).name
        self.sigmas = keypoint_sigmas(self.joint_set)
        self.joints = len(self.sigmas)
        self.reset()

    def reset(self) -> None:
        """Forget every track; ids start again from 0."""
        self._tracks: list[_Track] = []
        self._next_uid = 0
        self._next_id = 0
        self._last_frame: int | None = None
        #: ids of confirmed tracks that died in the last update (hand them to OnlineDetector.drop_track)
        self.ended: list[int] = []
        #: for tracks confirmed in the last update: id -> [(frame, Person)] of their tentative frames
        #: (before confirmation, not returned by update then; offline extraction backfills them)
        self.births: dict[int, list[tuple[int, Person]]] = {}

    @property
    def active_ids(self) -> list[int]:
        return [t.track_id for t in self._tracks if t.confirmed]

    # ---------------------------------------------------------------------------------------------
    def _prepare(self, people: list[Person]):
        c = self.config
        kps, valid, boxes, keep = [], [], [], []
        for p in people:
            k = np.asarray(p.keypoints, dtype=np.float64)
            if k.shape != (self.joints, 3):
                raise ValueError(f"tracker for {self.joint_set} expects keypoints ({self.joints}, 3), "
                                 f"got {k.shape}")
            v = (k[:, 2] > c.keypoint_threshold) & np.isfinite(k[:, :2]).all(1)
            if not v.any():
                continue
            keep.append(p)
            kps.append(k)
            valid.append(v)
            boxes.append(_box_of(p, v))
        if not keep:
            return [], np.zeros((0, self.joints, 3)), np.zeros((0, self.joints), bool), np.zeros((0, 4))
        return keep, np.stack(kps), np.stack(valid), np.stack(boxes)

    def _similarity(self, tracks: list[_Track], frame: int, kps, valid, boxes, lost: bool = False) -> np.ndarray:
        c = self.config
        steps = np.array([min(frame - t.last_frame, c.max_predict) for t in tracks], dtype=np.float64)
        grow = np.array([min(1.0 + c.lost_growth * max(frame - t.last_frame - 1, 0), c.max_growth) for t in tracks])
        shift = np.stack([t.velocity for t in tracks]) * steps[:, None]  # (T, 2)
        t_kp = np.stack([t.keypoints[:, :2] for t in tracks]) + shift[:, None, :]
        t_valid = np.stack([t.valid for t in tracks])
        t_box = np.stack([t.box for t in tracks]) + np.concatenate([shift, shift], 1)
        wh = (t_box[:, 2:] - t_box[:, :2]).clip(1.0)
        area = wh[:, 0] * wh[:, 1] * grow ** 2
        centre = (t_box[:, :2] + t_box[:, 2:]) / 2
        half = wh / 2 * grow[:, None]
        grown = np.concatenate([centre - half, centre + half], 1)
        oks = oks_matrix(t_kp, t_valid, area, kps[:, :, :2], valid, self.sigmas)
        if lost and c.lost_search:
            # A lost track looks for a person INSIDE its grown search area (IoU with the grown box
            # would shrink as the area grows), of a similar size, whatever the pose.
            det_area = _areas(boxes).clip(1.0)
            inside = intersection_matrix(grown, boxes) / det_area[None, :]
            own = (wh[:, 0] * wh[:, 1])[:, None]
            ratio = np.minimum(own, det_area[None, :]) / np.maximum(own, det_area[None, :])
            box_term = inside * np.sqrt(ratio)
        else:
            box_term = iou_matrix(grown, boxes)
        return c.oks_weight * oks + (1 - c.oks_weight) * box_term

    def _assign(self, tracks: list[_Track], det_idx: list[int], frame: int, kps, valid, boxes, lost=False):
        if not tracks or not det_idx:
            return []
        d = np.array(det_idx)
        cost = 1.0 - self._similarity(tracks, frame, kps[d], valid[d], boxes[d], lost)
        rows, cols = linear_sum_assignment(cost)
        return [(tracks[r], int(d[c_])) for r, c_ in zip(rows, cols) if cost[r, c_] <= self.config.max_cost]

    def _duplicate_oks(self, d: int, others: list[int], kps, valid, boxes) -> float:
        """The highest OKS of detection ``d`` with any of ``others`` (their common joints, at the
        larger box's scale, so that a partial second detection of a body counts too)."""
        o = np.asarray(others)
        area = np.maximum(_areas(boxes[o]), _areas(boxes[d:d + 1])).clip(1.0)
        return float(oks_matrix(kps[o, :, :2], valid[o], area, kps[d:d + 1, :, :2], valid[d:d + 1], self.sigmas).max())

    def _smooth(self, track: _Track, frame: int, kp: np.ndarray, v: np.ndarray, box: np.ndarray) -> np.ndarray:
        out = kp.astype(np.float32, copy=True)
        out[~v, :2] = np.nan
        out[~v, 2] = 0.0
        if track.filter is None:
            return out
        dt = max(frame - track.last_frame, 1) / self.config.fps
        scale = float(np.hypot(box[2] - box[0], box[3] - box[1]))
        out[:, :2] = np.where(v[:, None], track.filter(kp[:, :2], v, dt, scale), np.nan)
        return out

    def _new_filter(self) -> OneEuroFilter | None:
        c = self.config
        if not c.smoothing:
            return None
        return OneEuroFilter(self.joints, c.min_cutoff, c.beta, c.d_cutoff, reset_after=6.0 / c.fps)

    def update(self, people: list[Person], frame_index: int) -> list[TrackedPerson]:
        """Match this frame's people to the tracks; returns the confirmed ones seen in this frame,
        with smoothed keypoints, sorted by id."""
        frame = int(frame_index)
        c = self.config
        self.ended = []
        self.births = {}
        if self._last_frame is not None and frame <= self._last_frame:
            raise ValueError(f"frame_index must increase: got {frame} after {self._last_frame}")
        self._last_frame = frame
        people, kps, valid, boxes = self._prepare(people)
        remaining = list(range(len(people)))

        recent = [t for t in self._tracks if frame - t.last_frame == 1]
        lost = [t for t in self._tracks if frame - t.last_frame > 1]
        matches = self._assign(recent, remaining, frame, kps, valid, boxes)
        used = {d for _, d in matches}
        remaining = [d for d in remaining if d not in used]
        matches2 = self._assign([t for t in lost if t.confirmed], remaining, frame, kps, valid, boxes, lost=True)
        used |= {d for _, d in matches2}
        remaining = [d for d in remaining if d not in used]
        matches += matches2

        out: list[TrackedPerson] = []
        matched_uids = set()
        for t, d in matches:
            gap = frame - t.last_frame
            common = t.valid & valid[d]
            if common.any():
                diff = np.sort(kps[d, common, :2] - t.keypoints[common, :2], axis=0)
                move = diff[len(diff) // 2] / gap  # (upper) median joint displacement
                t.velocity = move if gap > 1 else 0.5 * t.velocity + 0.5 * move
            smoothed = self._smooth(t, frame, kps[d], valid[d], boxes[d])
            t.keypoints, t.valid, t.box, t.last_frame = kps[d], valid[d], boxes[d], frame
            t.hits = t.hits + 1 if (gap == 1 or t.confirmed) else 1
            t.score = float(people[d].score)
            person = Person(keypoints=smoothed, box=tuple(float(v) for v in boxes[d]), score=t.score)
            matched_uids.add(t.uid)
            if not t.confirmed:
                if t.hits >= c.min_hits:
                    t.track_id = self._next_id
                    self._next_id += 1
                    self.births[t.track_id] = t.history
                    t.history = []
                else:
                    t.history.append((frame, person))
            if t.confirmed:
                out.append(TrackedPerson(t.track_id, person))

        # Births: unmatched detections with enough joints, best first, unless they duplicate a
        # person matched or born in this frame.
        taken = sorted(used)
        for d in sorted(remaining, key=lambda d: -people[d].score):
            if valid[d].sum() < c.min_keypoints:
                continue
            if taken and c.birth_suppression < 1 and \
                    self._duplicate_oks(d, taken, kps, valid, boxes) > c.birth_suppression:
                continue
            taken.append(d)
            t = _Track(uid=self._next_uid, keypoints=kps[d], valid=valid[d], box=boxes[d], last_frame=frame,
                       filter=self._new_filter(), score=float(people[d].score))
            self._next_uid += 1
            smoothed = self._smooth(t, frame, kps[d], valid[d], boxes[d])
            person = Person(keypoints=smoothed, box=tuple(float(v) for v in boxes[d]), score=t.score)
            if c.min_hits <= 1:
                t.track_id = self._next_id
                self._next_id += 1
                self.births[t.track_id] = []
                out.append(TrackedPerson(t.track_id, person))
            else:
                t.history.append((frame, person))
            self._tracks.append(t)
            matched_uids.add(t.uid)

        # Deaths: tentative tracks that missed this frame, confirmed ones past max_age.
        alive = []
        for t in self._tracks:
            if t.uid in matched_uids:
                alive.append(t)
            elif t.confirmed and frame - t.last_frame <= c.max_age:
                alive.append(t)
            elif t.confirmed:
                self.ended.append(t.track_id)
        self._tracks = alive
        out.sort(key=lambda tp: tp.track_id)
        return out
