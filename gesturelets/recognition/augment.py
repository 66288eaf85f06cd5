"""Training skeletons that look like the live camera's: 3D recordings through random robot cameras,
and a pose network's errors on any image-space skeleton.

A gesture model trained on positives from one source and negatives from another learns the source
(``docs/method.md``, "Augmentation"). Two transforms make every source look alike, each a
scikit-learn-style object (``__init__`` stores the parameters; ``transform(sequences)`` returns new
sequences and leaves its input alone), deterministic given ``random_state``: sequence ``i``'s
draws depend only on ``(random_state, i)`` (and the copy number), not on the other sequences.

:class:`VirtualCameras`
    Camera-space recordings (Kinect convention: x toward the recording camera's left, y up, z away
    from it, metres; ``load_pku_mmd(space="camera")``, MSR Action3D Real3D, ``load_ntu_skeleton(
    space="camera")``) seen by random robot cameras: around the body's vertical axis by up to
    ``yaw_deg`` from the recording camera's direction, at a height of ``camera_height`` above the
    floor and a horizontal ``distance`` from the person, aimed at the body like a robot looks at
    someone, with a pinhole (or, with probability ``fisheye``, an equidistant / Kannala-Brandt
    fish-eye: OpenCV's fisheye model written in numpy, ``project_fisheye``) of a random field of
    view onto one of ``sizes``. Image-space sequences like the loaders', un-mirrored (a live
    camera's view); joints outside the image, or behind or too close to the camera, missing.
:class:`PoseNetworkNoise`
    A pose network's errors, measured on MoveNet MultiPose Lightning (the shipped pose model) at
    320x240: per-joint white jitter in pixels of the processing size, a slow pose error in torso
    lengths, scores, joints that drop out for a frame or two, and whole-person dropouts; a
    per-track ``difficulty`` scales them (1: a near, unoccluded person; 2: a crowd). Any joint
    set: each joint takes the parameters of its kind (:func:`joint_kind`).

The figures behind :data:`MOVENET` (how they were measured) are in ``docs/method.md``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from gesturelets.skeletons.joints import CANONICAL, get_joint_set, to_canonical
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track

__all__ = ["CameraView", "VirtualCameras", "PoseNetworkNoise", "MOVENET", "JOINT_KINDS", "joint_kind",
           "project_pinhole", "project_fisheye"]

_C = {name: i for i, name in enumerate(CANONICAL.joints)}
_MIN_DEPTH = 0.1   # metres: closer joints are not seen


# --------------------------------------------------------------------------------------------
# Projection

def project_pinhole(xyz: np.ndarray, focal: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera coordinates ``(..., 3)`` (x left, y up, z forward, as Kinect's) -> pixels ``(..., 2)``
    (u right, v down) and whether each point is in front of the camera."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    front = z > _MIN_DEPTH
    zs = np.where(front, z, 1.0)
    uv = np.stack([cx - focal * x / zs, cy - focal * y / zs], -1)
    return uv, front


def project_fisheye(xyz: np.ndarray, focal: float, cx: float, cy: float,
                    distortion=(0.0, 0.0, 0.0, 0.0), max_angle_deg: float = 90.0) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's fisheye (Kannala-Brandt) model in numpy: the angle ``theta`` off the optical axis
    becomes ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`` and the
    point lands ``focal * theta_d`` pixels from the principal point (``distortion`` all zero: the
    equidistant lens). Same coordinates as :func:`project_pinhole`; ``cv2.fisheye.projectPoints``
    with ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` gives the same pixels for points given to it
    as ``(-x, -y, z)``. Points more than ``max_angle_deg`` off the axis are not seen."""
    k1, k2, k3, k4 = (float(v) for v in distortion)
    x, y, z = -xyz[..., 0], -xyz[..., 1], xyz[..., 2]   # x right, y down
    r = np.hypot(x, y)
    theta = np.arctan2(r, z)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    scale = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 0.0)
    uv = np.stack([cx + focal * x * scale, cy + focal * y * scale], -1)
    front = (theta < math.radians(max_angle_deg)) & (np.linalg.norm(xyz, axis=-1) > _MIN_DEPTH)
    return uv, front


# --------------------------------------------------------------------------------------------
# Virtual cameras

@dataclass(frozen=True)
class CameraView:
    """One camera, in the recording's camera coordinates (Kinect convention, metres).

    ``rotation`` rows are the camera's left, up and forward axes; ``position`` its centre. The
    image is ``size`` (width, height) pixels with ``focal`` length (pixels) and the principal point
    at the centre; ``fisheye`` selects :func:`project_fisheye` with ``distortion``. ``info`` keeps
    how the view was drawn (for ``meta``)."""

    rotation: np.ndarray
    position: np.ndarray
    size: tuple[int, int]
    focal: float
    fisheye: bool = False
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    info: dict = field(default_factory=dict)

    def to_camera(self, xyz: np.ndarray) -> np.ndarray:
        return (np.asarray(xyz, np.float64) - self.position) @ np.asarray(self.rotation, np.float64).T

    def project(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Recording coordinates ``(..., 3)`` -> pixels ``(..., 2)`` and whether each is seen
        (in front of the camera and inside the image)."""
        cam = self.to_camera(xyz)
        w, h = self.size
        if self.fisheye:
            uv, ok = project_fisheye(cam, self.focal, w / 2, h / 2, self.distortion)
        else:
            uv, ok = project_pinhole(cam, self.focal, w / 2, h / 2)
        ok &= np.isfinite(uv).all(-1) & (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
        return uv, ok


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:   # opposite: half a turn about any perpendicular axis
        p = _unit(np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 0.0, 1.0]))
        return 2 * np.outer(p, p) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = _unit(np.asarray(axis, np.float64))
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


@dataclass
class _Scene:
    level: np.ndarray            # rotation: recording coordinates -> levelled (y along the bodies' up)
    floor: float                 # levelled y of the floor
    ground: dict                 # track id -> levelled (x, z) of its median hip centre
    stature: dict                # track id -> body height (m), head joint to floor plus the head's top
    seen: dict                   # track id -> frames with a hip centre


def _scene(seq: SkeletonSequence) -> _Scene:
    """Where the floor and the people are: the bodies' vertical axis is the mean direction from the
    ankles' midpoint to the neck over the most upright half of the frames (robust to bows; the
    recording camera may be tilted; the hip centre is not used, as Kinect v1 places it up to 20 cm
    behind the shoulders), the hip-centre-to-neck line where the legs are never seen, the recording
    camera's y axis where neither is; the floor lies 7 cm under the lower ankle's median height."""
    can = {t.id: to_canonical(t.keypoints, seq.joint_set)[..., :3].astype(np.float64) for t in seq.tracks}

    def directions(lower):
        out = []
        for c in can.values():
            s = c[:, _C["neck"]] - lower(c)
            s = s[np.isfinite(s).all(1) & (np.linalg.norm(s, axis=1) > 0.05)]
            out.append(_unit(s))
        return np.concatenate(out) if out else np.zeros((0, 3))

    up = np.array([0.0, 1.0, 0.0])
    lines = directions(lambda c: 0.5 * (c[:, _C["l_ankle"]] + c[:, _C["r_ankle"]]))
    if len(lines) < 10:
        lines = directions(lambda c: c[:, _C["hip_centre"]])
    if len(lines):
        cos = lines @ up
        upright = lines[cos >= np.median(cos)]
        est = _unit(upright.mean(0))
        if np.isfinite(est).all() and est @ up > 0.5:   # more than 60 degrees off: keep the camera's
            up = est
    level = _rotation_between(up, np.array([0.0, 1.0, 0.0]))
    lows, ground, heads, seen = [], {}, {}, {}
    for tid, c in can.items():
        lc = c @ level.T
        hip = lc[:, _C["hip_centre"]]
        ok = np.isfinite(hip).all(1)
        seen[tid] = int(ok.sum())
        if not ok.any():
            continue
        ground[tid] = np.median(hip[ok][:, [0, 2]], axis=0)
        ankles = np.fmin(lc[:, _C["l_ankle"], 1], lc[:, _C["r_ankle"], 1])
        if np.isfinite(ankles).any():
            lows.append(np.nanmedian(ankles) - 0.07)      # feet are on the floor most of the time, ankles ~7 cm up
        else:   # legs never seen: a hip centre is about half the stature above the floor
            torso = np.nanmedian(np.linalg.norm(lc[:, _C["neck"]] - hip, axis=1))
            lows.append(np.nanmedian(hip[:, 1]) - 1.6 * (torso if np.isfinite(torso) else 0.5))
        heads[tid] = np.nanpercentile(lc[:, _C["head"], 1], 75) if np.isfinite(lc[:, _C["head"], 1]).any() else np.nan
    floor = float(np.median(lows)) if lows else -1.0
    stature = {tid: (h - floor + 0.1) if np.isfinite(h) and h - floor > 0.5 else 1.7 for tid, h in heads.items()}
    return _Scene(level=level, floor=floor, ground=ground, stature=stature, seen=seen)


class VirtualCameras:
    """Random robot cameras for camera-space recordings (module doc).

    Parameters
    ----------
    n_views : int, default=1
        Renders of each sequence, each through its own camera.
    yaw_deg : float, default=45.0
        The camera moves around the reference person's vertical axis by up to this angle either way
        from the recording camera's direction (the people keep their placement in the scene).
    camera_height : (float, float), default=(0.8, 1.5)
        Camera height above the floor (m), uniform.
    distance : (float, float), default=(0.5, 4.0)
        Horizontal distance from the reference person's median hip centre (m): ``lo + (hi - lo) b``
        with ``b ~ Beta(1.6, 1.3)`` (the synthetic camera's; fewer very close views).
    sizes : sequence of (int, int), default=((320, 240), (640, 480))
        Image sizes (width, height), one drawn per view.
    hfov_deg : (float, float), default=(55.0, 75.0)
        Horizontal field of view of the pinhole, uniform.
    fisheye : float, default=0.0
        Probability of a fish-eye view instead.
    fisheye_hfov_deg : (float, float), default=(110.0, 150.0)
        Horizontal field of view of a fish-eye view (equidistant focal length ``(w / 2) / (fov / 2)``).
    fisheye_distortion : (float, float, float, float), default=(0, 0, 0, 0)
        OpenCV fisheye coefficients k1..k4 of a fish-eye view (a calibration's ``D``).
    aim : (float, float), default=(0.5, 0.9)
        The camera looks at this fraction of the person's stature above the floor, uniform (raised
        by up to a quarter when the person is closer than 2 m: a robot looks at the face of
        someone close), then turns by ``pitch_deg`` noise.
    pan : float, default=0.3
        The camera turns sideways by up to this fraction of half its field of view, so the person
        is not always in the middle.
    pitch_deg, roll_deg : float, default=3.0, 2.0
        Standard deviations of the camera's tilt beyond the aim and of its roll.
    random_state : int or None, default=0
        View ``k`` of sequence ``i`` draws from ``default_rng([random_state, i, k])``.
    """

    def __init__(self, n_views: int = 1, yaw_deg: float = 45.0, camera_height=(0.8, 1.5), distance=(0.5, 4.0),
                 sizes=((320, 240), (640, 480)), hfov_deg=(55.0, 75.0), fisheye: float = 0.0,
                 fisheye_hfov_deg=(110.0, 150.0), fisheye_distortion=(0.0, 0.0, 0.0, 0.0), aim=(0.5, 0.9),
                 pan: float = 0.3, pitch_deg: float = 3.0, roll_deg: float = 2.0, random_state: int | None = 0):
        self.n_views = n_views
        self.yaw_deg = yaw_deg
        self.camera_height = camera_height
        self.distance = distance
        self.sizes = sizes
        self.hfov_deg = hfov_deg
        self.fisheye = fisheye
        self.fisheye_hfov_deg = fisheye_hfov_deg
        self.fisheye_distortion = fisheye_distortion
        self.aim = aim
        self.pan = pan
        self.pitch_deg = pitch_deg
        self.roll_deg = roll_deg
        self.random_state = random_state

    def get_params(self) -> dict:
        return {k: getattr(self, k) for k in ("n_views", "yaw_deg", "camera_height", "distance", "sizes", "hfov_deg",
                                              "fisheye", "fisheye_hfov_deg", "fisheye_distortion", "aim", "pan",
                                              "pitch_deg", "roll_deg", "random_state")}

    def _check(self) -> None:
        def pair(name, lo_min=0.0):
            v = getattr(self, name)
            try:
                lo, hi = (float(x) for x in v)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a (low, high) pair of numbers, got {v!r}") from None
            if not (lo_min <= lo <= hi and math.isfinite(hi)):
                raise ValueError(f"{name} must satisfy {lo_min:g} <= low <= high, got {v!r}")
        for name in ("camera_height", "distance", "hfov_deg", "fisheye_hfov_deg", "aim"):
            pair(name)
        if not (isinstance(self.n_views, (int, np.integer)) and self.n_views >= 1):
            raise ValueError(f"n_views must be a positive integer, got {self.n_views!r}")
        if float(self.distance[0]) <= 0:
            raise ValueError(f"distance must be positive, got {self.distance!r}")
        if not (0 < float(self.hfov_deg[1]) < 180):
            raise ValueError(f"hfov_deg must lie in (0, 180) degrees, got {self.hfov_deg!r}")
        if not (0.0 <= float(self.fisheye) <= 1.0):
            raise ValueError(f"fisheye is a probability in [0, 1], got {self.fisheye!r}")
        sizes = list(self.sizes)
        if not sizes or any(len(s) != 2 or int(s[0]) < 16 or int(s[1]) < 16 for s in sizes):
            raise ValueError(f"sizes must be (width, height) pairs of at least 16 pixels, got {self.sizes!r}")
        if len(tuple(self.fisheye_distortion)) != 4:
            raise ValueError(f"fisheye_distortion must be 4 coefficients k1..k4, got {self.fisheye_distortion!r}")

    def sample_view(self, seq: SkeletonSequence, rng: np.random.Generator, scene: _Scene | None = None) -> CameraView:
        """A random camera for ``seq`` (camera space), drawn from ``rng``."""
        scene = _scene(seq) if scene is None else scene
        ids = [tid for tid in scene.ground]
        if not ids:
            raise ValueError("sequence has no track with a hip centre in any frame: nothing to aim a camera at")
        weights = np.array([scene.seen[t] for t in ids], float)
        ref = ids[int(rng.choice(len(ids), p=weights / weights.sum()))]
        gx, gz = scene.ground[ref]
        stature = scene.stature[ref]
        toward = math.atan2(-gx, -gz)     # azimuth from the person toward the recording camera
        yaw = math.radians(rng.uniform(-self.yaw_deg, self.yaw_deg))
        lo, hi = (float(v) for v in self.distance)
        d = lo + (hi - lo) * rng.beta(1.6, 1.3)
        h = rng.uniform(*self.camera_height)
        w_px, h_px = (int(v) for v in self.sizes[int(rng.integers(len(self.sizes)))])
        fish = bool(rng.random() < self.fisheye)
        if fish:
            hfov = math.radians(rng.uniform(*self.fisheye_hfov_deg))
            focal = (w_px / 2) / (hfov / 2)
        else:
            hfov = math.radians(rng.uniform(*self.hfov_deg))
            focal = (w_px / 2) / math.tan(hfov / 2)
        close = float(np.clip((2.0 - d) / 1.5, 0, 1))
        a_lo, a_hi = (float(v) for v in self.aim)
        aim = stature * rng.uniform(a_lo + 0.25 * close, a_hi + 0.05 * close)
        az = toward + yaw
        level_pos = np.array([gx + d * math.sin(az), scene.floor + h, gz + d * math.cos(az)])
        target = np.array([gx, scene.floor + aim, gz])
        fwd = _unit(target - level_pos)
        up_w = np.array([0.0, 1.0, 0.0])
        pan = rng.uniform(-self.pan, self.pan) * hfov / 2
        fwd = _axis_rotation(up_w, pan) @ fwd
        left = _unit(np.cross(up_w, fwd))
        fwd = _axis_rotation(left, -math.radians(rng.normal(0, self.pitch_deg))) @ fwd
        left = _unit(np.cross(up_w, fwd))
        up = np.cross(fwd, left)
        roll = math.radians(rng.normal(0, self.roll_deg))
        r = _axis_rotation(fwd, roll)
        rot_level = np.stack([r @ left, r @ up, fwd])          # rows: camera axes in levelled coordinates
        rotation = rot_level @ scene.level                       # recording -> camera
        position = scene.level.T @ level_pos
        info = {"reference_track": int(ref), "yaw_deg": round(math.degrees(yaw), 1), "distance_m": round(d, 2),
                "camera_height_m": round(h, 2), "hfov_deg": round(math.degrees(hfov), 1), "fisheye": fish,
                "size": [w_px, h_px]}
        return CameraView(rotation=rotation, position=position, size=(w_px, h_px), focal=float(focal), fisheye=fish,
                          distortion=tuple(float(v) for v in self.fisheye_distortion) if fish else (0.0, 0.0, 0.0, 0.0),
                          info=info)

    @staticmethod
    def render(seq: SkeletonSequence, view: CameraView) -> SkeletonSequence:
        """``seq`` (camera space) through ``view``: an image-space sequence of the same joint set,
        frames and segments; a joint keeps its score where it is seen, else it is missing. Tracks
        never seen lose their segments too."""
        if seq.space != "camera":
            raise ValueError(f"virtual cameras take camera-space sequences (x, y, z in metres), got {seq.space!r} "
                             "space; load 3D recordings with space='camera' (PKU-MMD, NTU) or MSR Action3D's "
                             "Real3D variant")
        tracks = []
        for t in seq.tracks:
            kp = np.asarray(t.keypoints, np.float64)
            uv, ok = view.project(kp[..., :3])
            ok &= np.isfinite(kp[..., :3]).all(-1) & (kp[..., 3] > 0)
            out = np.concatenate([uv, kp[..., 3:4]], -1).astype(np.float32)
            out[~ok] = (np.nan, np.nan, 0.0)
            if ok.any():
                tracks.append(Track(t.id, t.start, out))
        kept = {t.id for t in tracks}
        w, h = view.size
        return SkeletonSequence(joint_set=seq.joint_set, space="image", fps=seq.fps, width=int(w), height=int(h),
                                tracks=tracks, segments=[Segment(s.track, s.label, s.start, s.end)
                                                         for s in seq.segments if s.track in kept],
                                meta={**seq.meta, "mirrored": False, "camera": dict(view.info)})

    def transform(self, sequences) -> list[SkeletonSequence]:
        """``n_views`` renders of every sequence, in order (sequence 0's views first)."""
        self._check()
        out = []
        for i, seq in enumerate(sequences):
            if seq.space != "camera":
                raise ValueError(f"sequence {i}: virtual cameras take camera-space sequences (x, y, z in metres), "
                                 f"got {seq.space!r} space; load 3D recordings with space='camera' (PKU-MMD, NTU) "
                                 "or MSR Action3D's Real3D variant")
            scene = _scene(seq)
            if not scene.ground:
                continue
            for k in range(int(self.n_views)):
                rng = np.random.default_rng(_seed(self.random_state, i, k))
                out.append(self.render(seq, self.sample_view(seq, rng, scene)))
        return out


def _seed(random_state, *keys) -> list[int] | None:
    if random_state is None:
        return None
    return [int(random_state) & 0xFFFFFFFF, *(int(k) for k in keys)]


# --------------------------------------------------------------------------------------------
# Pose-network noise

JOINT_KINDS = ("head", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "torso")


def joint_kind(name: str) -> str:
    """The kind of a joint by its name (any joint set): ``head`` (head, nose, eyes, ears),
    ``shoulder``, ``elbow``, ``wrist`` (wrists, hands, thumbs, hand tips), ``hip``, ``knee``,
    ``ankle`` (ankles, feet), ``torso`` (necks, spines, the hip centre)."""
    n = name.lower()
    for kind, words in (("wrist", ("wrist", "hand", "thumb")), ("elbow", ("elbow",)), ("knee", ("knee",)),
                        ("ankle", ("ankle", "foot")), ("torso", ("spine", "neck", "hip_centre")),
                        ("shoulder", ("shoulder",)), ("hip", ("hip",)), ("head", ("head", "nose", "eye", "ear"))):
        if any(w in n for w in words):
            return kind
    return "torso"


# Measured on MoveNet MultiPose Lightning at 320x240 (docs/method.md, "Augmentation"): near,
# unoccluded people (difficulty 1). jitter_px: white jitter, sd per axis in pixels of the processing
# size; error: slow pose error, sd per axis in torso lengths; score_mean / score_sd: scores of the
# joints found; dropout: share of frames a joint is missing while its person is found.
MOVENET = {
    "jitter_px": {"head": 0.62, "shoulder": 0.675, "elbow": 0.84, "wrist": 1.11, "hip": 0.584, "knee": 0.66,
                  "ankle": 0.59, "torso": 0.48},
    "error": {"head": 0.03, "shoulder": 0.04, "elbow": 0.05, "wrist": 0.06, "hip": 0.04, "knee": 0.05,
              "ankle": 0.06, "torso": 0.03},
    "score_mean": {"head": 0.51, "shoulder": 0.68, "elbow": 0.54, "wrist": 0.47, "hip": 0.72, "knee": 0.59,
                   "ankle": 0.56, "torso": 0.68},
    "score_sd": {"head": 0.08, "shoulder": 0.11, "elbow": 0.12, "wrist": 0.15, "hip": 0.07, "knee": 0.12,
                 "ankle": 0.13, "torso": 0.08},
    "dropout": {"head": 0.005, "shoulder": 0.002, "elbow": 0.025, "wrist": 0.035, "hip": 0.001, "knee": 0.007,
                "ankle": 0.04, "torso": 0.002},
}


class PoseNetworkNoise:
    """A pose network's errors on image-space skeletons (module doc; figures: :data:`MOVENET`).

    Per track, a ``difficulty`` ``d`` is drawn; per joint (of kind ``k``):

    * jitter, autoregressive with time constant ``jitter_tau_s`` (nearly white), sd per axis
      ``jitter_px[k] * sqrt(d)`` pixels of the processing size and, above difficulty 1,
      ``crowd_jitter * (d - 1)`` torso lengths on every joint alike (people in a crowd jitter as
      their boxes overlap), the two added in quadrature;
    * a slow error, a first-order autoregressive process with time constant ``error_tau_s``,
      sd ``error[k] * d`` torso lengths per axis, twice as large where the joint scores 0.3
      (three times at the keypoint threshold; low-scoring joints are the badly placed ones);
    * a score, autoregressive (``score_tau_s``) around ``score_mean[k]`` with sd ``score_sd[k]``,
      lowered by ``score_drop`` per unit of difficulty above 1 and per halving of the torso below
      32 processing pixels (raised per doubling above); never under ``keypoint_threshold``;
    * dropouts: on/off runs of mean ``dropout_s`` seconds covering a share ``dropout[k] * d**2``
      of the frames; and whole-person dropouts covering ``person_dropout * d**2.5`` in runs of
      ``person_dropout_s``.

    Time constants are in seconds, so the result is the same at any frame rate. A missing input
    joint stays missing; coordinates stay inside the image.

    Parameters
    ----------
    difficulty : float or (float, float), default=(0.7, 1.5)
        Per-track difficulty (uniform over a range); 0 leaves positions and presence unchanged.
    profile : dict or None, default=None
        Overrides of :data:`MOVENET` (``{"jitter_px": {"wrist": 2.0}, ...}``).
    crowd_jitter : float, default=0.075
    jitter_tau_s, error_tau_s, score_tau_s, dropout_s : float, default=0.1, 1.0, 0.17, 0.05
        Time constants (s) of the jitter, the slow error and the score; mean dropout run (s).
    score_drop : float, default=0.08
    person_dropout, person_dropout_s : float, default=0.04, 0.15
    keypoint_threshold : float, default=0.2
        The live pipeline's: joints scoring at or below it are missing.
    processing_width : int or None, default=None
        The long side of the pose model's input in pixels; None: the sequence's own width (a
        virtual camera's image is the processing size already).
    random_state : int or None, default=0
        Track ``j`` of sequence ``i`` draws from ``default_rng([random_state, i, j])``.
    """

    def __init__(self, difficulty=(0.7, 1.5), profile: dict | None = None, crowd_jitter: float = 0.075,
                 jitter_tau_s: float = 0.1,
                 error_tau_s: float = 1.0,
                 score_tau_s: float = 0.17, dropout_s: float = 0.05, score_drop: float = 0.08,
                 person_dropout: float = 0.04, person_dropout_s: float = 0.15, keypoint_threshold: float = 0.2,
                 processing_width: int | None = None, random_state: int | None = 0):
        self.difficulty = difficulty
        self.profile = profile
        self.crowd_jitter = crowd_jitter
        self.jitter_tau_s = jitter_tau_s
        self.error_tau_s = error_tau_s
        self.score_tau_s = score_tau_s
        self.dropout_s = dropout_s
        self.score_drop = score_drop
        self.person_dropout = person_dropout
        self.person_dropout_s = person_dropout_s
        self.keypoint_threshold = keypoint_threshold
        self.processing_width = processing_width
        self.random_state = random_state

    def get_params(self) -> dict:
        return {k: getattr(self, k) for k in ("difficulty", "profile", "crowd_jitter", "jitter_tau_s", "error_tau_s", "score_tau_s", "dropout_s",
                                              "score_drop", "person_dropout", "person_dropout_s",
                                              "keypoint_threshold", "processing_width", "random_state")}

    def _table(self) -> dict:
        table = {k: dict(v) for k, v in MOVENET.items()}
        for key, values in (self.profile or {}).items():
            if key not in table:
                raise ValueError(f"profile: unknown entry {key!r}; known: {', '.join(table)}")
            for kind, v in values.items():
                if kind not in JOINT_KINDS:
                    raise ValueError(f"profile[{key!r}]: unknown joint kind {kind!r}; known: {', '.join(JOINT_KINDS)}")
                if not (float(v) >= 0 and math.isfinite(float(v))):
                    raise ValueError(f"profile[{key!r}][{kind!r}] must be a non-negative number, got {v!r}")
                table[key][kind] = float(v)
        return table

    def _difficulty(self, rng: np.random.Generator) -> float:
        d = self.difficulty
        if np.ndim(d) == 0:
            v = float(d)
        else:
            lo, hi = (float(x) for x in d)
            if not 0 <= lo <= hi:
                raise ValueError(f"difficulty must be a number >= 0 or a (low, high) range, got {d!r}")
            v = rng.uniform(lo, hi)
        if not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"difficulty must be >= 0, got {d!r}")
        return v

    def corrupt(self, keypoints: np.ndarray, joint_set: str, fps: float, rng: np.random.Generator,
                width: int | None = None, height: int | None = None) -> np.ndarray:
        """One track ``(T, J, 3)`` (image space) -> a corrupted copy."""
        js = get_joint_set(joint_set)
        kp = np.asarray(keypoints, np.float32)
        if kp.ndim != 3 or kp.shape[1] != js.size or kp.shape[2] != 3:
            raise ValueError(f"pose-network noise takes image-space poses (T, {js.size}, 3) of {js.name}, "
                             f"got shape {kp.shape}")
        if not (fps > 0 and math.isfinite(fps)):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        table = self._table()
        T, J = kp.shape[:2]
        d = self._difficulty(rng)
        kinds = [joint_kind(n) for n in js.joints]
        col = lambda key: np.array([table[key][k] for k in kinds])  # noqa: E731
        present = (kp[..., 2] > 0) & np.isfinite(kp[..., :2]).all(-1)
        out = kp.copy()
        if T == 0 or d == 0:
            return out
        proc = 1.0 if not self.processing_width or not width else float(self.processing_width) / max(width, height or 0)
        torso = _torso_px(kp, js.name)
        torso_proc = torso * proc
        dt = 1.0 / float(fps)
        # scores
        # measured at a torso of ~32 processing pixels; bigger people score higher, smaller lower
        drop = float(self.score_drop) * (max(0.0, d - 1.0) + float(np.clip(math.log2(32.0 / max(torso_proc, 1.0)), -2, 3)))
        score = _ar1(rng, (T, J), dt, self.score_tau_s) * col("score_sd")[None] + (col("score_mean") - drop)[None]
        score = np.clip(score, self.keypoint_threshold + 0.01, 1.0)
        # positions: white jitter (processing px) + slow error (torso lengths), larger for low scores
        sd = np.hypot(col("jitter_px") * math.sqrt(d), float(self.crowd_jitter) * max(0.0, d - 1.0) * torso_proc)
        jitter = _ar1(rng, (T, J, 2), dt, self.jitter_tau_s) * (sd / proc)[None, :, None]
        badly = 1.0 + 2.0 * np.clip((0.45 - score) / 0.25, 0.0, None)
        slow = _ar1(rng, (T, J, 2), dt, self.error_tau_s) * (col("error") * d * torso)[None, :, None] * badly[..., None]
        xy = out[..., :2] + jitter + slow
        if width:
            xy[..., 0] = np.clip(xy[..., 0], 0, width - 1e-3)
        if height:
            xy[..., 1] = np.clip(xy[..., 1], 0, height - 1e-3)
        out[..., :2] = xy
        out[..., 2] = score
        # dropouts
        lost = _runs(rng, np.clip(col("dropout") * d * d, 0, 0.9), self.dropout_s * fps, T)
        person = _runs(rng, np.array([min(0.9, self.person_dropout * d ** 2.5)]), self.person_dropout_s * fps, T)
        lost |= person
        missing = ~present | lost
        out[missing] = (np.nan, np.nan, 0.0)
        return out

    def transform(self, sequences) -> list[SkeletonSequence]:
        """Every sequence (image space) with every track corrupted."""
        out = []
        for i, seq in enumerate(sequences):
            if seq.space != "image":
                raise ValueError(f"pose-network noise takes image-space sequences, got {seq.space!r} space "
                                 "(render camera-space recordings through VirtualCameras first)")
            tracks = []
            for j, t in enumerate(seq.tracks):
                rng = np.random.default_rng(_seed(self.random_state, i, j))
                tracks.append(Track(t.id, t.start, self.corrupt(t.keypoints, seq.joint_set, seq.fps, rng,
                                                                seq.width, seq.height)))
            out.append(SkeletonSequence(joint_set=seq.joint_set, space="image", fps=seq.fps, width=seq.width,
                                        height=seq.height, tracks=tracks, segments=list(seq.segments),
                                        meta={**seq.meta, "pose_noise": True}))
        return out


def _torso_px(kp: np.ndarray, joint_set: str) -> float:
    """Median neck-to-hip-centre length of a track (pixels), from the shoulder width where the hips
    are out of view; 30 px where neither is seen."""
    can = to_canonical(kp, joint_set)
    torso = np.linalg.norm(can[:, _C["neck"], :2] - can[:, _C["hip_centre"], :2], axis=1)
    if np.isfinite(torso).any():
        return float(np.nanmedian(torso))
    sw = np.linalg.norm(can[:, _C["l_shoulder"], :2] - can[:, _C["r_shoulder"], :2], axis=1)
    return float(np.nanmedian(sw)) * 1.4 if np.isfinite(sw).any() else 30.0


def _ar1(rng: np.random.Generator, shape, dt: float, tau: float) -> np.ndarray:
    """A stationary first-order autoregressive process of unit variance along axis 0, correlation
    ``exp(-dt / tau)`` between consecutive frames."""
    rho = math.exp(-dt / tau) if tau > 0 else 0.0
    e = rng.standard_normal(shape)
    if rho == 0.0 or shape[0] < 2:
        return e
    s = math.sqrt(1 - rho * rho)
    rest = lfilter([s], [1.0, -rho], e[1:], axis=0, zi=rho * e[:1])[0]
    return np.concatenate([e[:1], rest])


def _runs(rng: np.random.Generator, share: np.ndarray, run_frames: float, T: int) -> np.ndarray:
    """Boolean ``(T, len(share))``: two-state chains that are on a ``share`` of the time in runs of
    ``run_frames`` frames on average (at least one)."""
    share = np.asarray(share, float)
    leave = 1.0 / max(float(run_frames), 1.0)
    enter = np.clip(share * leave / np.maximum(1 - share, 1e-9), 0, 1)
    u = rng.random((T, len(share)))
    state = rng.random(len(share)) < share
    out = np.empty((T, len(share)), bool)
    for t in range(T):
        state = np.where(state, u[t] >= leave, u[t] < enter)
        out[t] = state
    return out
