"""The gesturelet descriptor: one vector per frame, ``[P, α·dP, β·d²P, γ·dΘ]``.

* ``P``   canonical joints (``joints.to_canonical``) relative to the hip centre, divided by a scale
  (torso length by default, or body height / 3), hip centre itself dropped;
* ``dP``, ``d²P``  first and second derivatives of the hip-centred joints and of the hip centre
  itself (so the whole body's motion — a jump — shows, in two columns only) over a centred 5-frame
  window (Savitzky–Golay, quadratic fit), per frame, divided by the centre frame's scale;
* ``dΘ``  velocity of 9 joint angles (shoulders, elbows, hips, knees, neck), same window;
* ``A``   the elbows and wrists relative to their own shoulder (the centre frame's P, re-based):
  a linear re-reading of P that gives the arm's configuration its own weight (``arm_weight``) in
  the codebook's distances, so that arm gestures are not drowned by where the whole arm sits
  (+5 points cross-subject on MSR Action3D; the paper has no such block).

Two forms (``normalisation``):

* ``"paper"``: the weighted vector is divided by its norm (Meshry et al.). Positions then make up
  almost all of the norm and the velocity weights do little (DESIGN, "Measured on real data").
* ``"rms"`` (default): each block is first divided by its root-mean-square norm over the training
  frames, then weighted; no unit norm. The angle block is optional (``use_angles``).

Missing joints never produce NaN descriptors: a joint not seen in a frame keeps its last seen
position (a causal fill, so the online detector computes exactly the same thing), a joint never
seen yet sits on the hip centre. Frames before the body has been seen well enough to have a scale
(neck and hip centre) are *invalid*: their descriptor is zero and they do not vote.

Everything here is vectorised over frames. The online detector (:mod:`.online`) keeps the same
per-frame state incrementally and computes each window with these functions
(:func:`scale_measurement`, :func:`fill_unseen`, :func:`hip_centred`, :func:`joint_angles`,
:func:`window_features`), or with their compiled twin in :mod:`.online_kernels`, so it reproduces
the batch descriptor.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from gesturelets.skeletons.joints import CANONICAL, get_joint_set

__all__ = [
    "ANGLE_TRIPLETS",
    "DERIVATIVE_KERNELS",
    "DescriptorConfig",
    "canonical_coords",
    "canonical_sources",
    "scale_measurement",
    "fill_unseen",
    "hip_centred",
    "joint_angles",
    "window_features",
    "raw_descriptors",
    "block_slices",
    "weigh",
    "weight_vector",
    "apply_weights",
    "block_rms",
    "ARM_PAIRS",
    "arm_block",
    "arm_indices",
    "posture",
]

_J = {name: i for i, name in enumerate(CANONICAL.joints)}
HIP = _J["hip_centre"]
NECK = _J["neck"]
HEAD = _J["head"]
L_ANKLE, R_ANKLE = _J["l_ankle"], _J["r_ankle"]
# (a, b, c): the angle at b between the bones b->a and b->c.
ANGLE_TRIPLETS = np.array([
    (_J[a], _J[b], _J[c]) for a, b, c in (
        ("neck", "l_shoulder", "l_elbow"), ("neck", "r_shoulder", "r_elbow"),
        ("l_shoulder", "l_elbow", "l_wrist"), ("r_shoulder", "r_elbow", "r_wrist"),
        ("hip_centre", "l_hip", "l_knee"), ("hip_centre", "r_hip", "r_knee"),
        ("l_hip", "l_knee", "l_ankle"), ("r_hip", "r_knee", "r_ankle"),
        ("hip_centre", "neck", "head"),
    )])
N_ANGLES = len(ANGLE_TRIPLETS)
# (shoulder, joint): the arm joints of the A block, each relative to its own shoulder
ARM_PAIRS = np.array([(_J[a], _J[b]) for a, b in (
    ("l_shoulder", "l_elbow"), ("l_shoulder", "l_wrist"), ("r_shoulder", "r_elbow"), ("r_shoulder", "r_wrist"))])
N_ARM = len(ARM_PAIRS)
_POS_JOINTS = np.array([i for i in range(CANONICAL.size) if i != HIP])
_NOT_HIP = np.array([0.0 if i == HIP else 1.0 for i in range(CANONICAL.size)])[:, None]
# Centred 5-frame Savitzky–Golay (quadratic) derivative kernels, frames t-2 .. t+2.
D1 = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / 10.0
D2 = np.array([2.0, -1.0, -2.0, -1.0, 2.0]) / 7.0
DERIVATIVE_KERNELS = np.stack([D1, D2])  # (2, 5): first and second derivative over t-2..t+2
L_SHOULDER, R_SHOULDER = _J["l_shoulder"], _J["r_shoulder"]
L_HIP, R_HIP = _J["l_hip"], _J["r_hip"]
SHOULDER_RATIO = 1.4  # torso length / shoulder width, roughly (fall-back scale)
HIPS_RATIO = 2.2      # torso length / hip width, roughly (fall-back scale)
HEIGHT_RATIO = 3.0  # body height ~ 3 torso lengths: the "height" scale is reported in torso units


@dataclass(frozen=True)
class DescriptorConfig:
    joint_set: str = "coco17"
    scale: str = "torso"  # "torso" | "height"
    use_3d: bool = False  # camera-space input: use x, y, z instead of the pinhole projection
    scale_smoothing: float = 0.1  # EMA factor of the scale per frame
    angles: bool = True  # compute the joint-angle block (zeros when off)

    def __post_init__(self):
        get_joint_set(self.joint_set)
        if self.scale not in ("torso", "height"):
            raise ValueError(f"scale must be 'torso' or 'height', got {self.scale!r}")
        if not 0.0 < self.scale_smoothing <= 1.0:
            raise ValueError("scale_smoothing must be within (0, 1]")


_PAIRS: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def canonical_sources(joint_set: str) -> tuple[np.ndarray, np.ndarray]:
    """Two source-index arrays per canonical joint (the same index twice for a joint the set has)."""
    js = get_joint_set(joint_set)
    if js.name not in _PAIRS:
        if any(len(s) > 2 for s in js.canonical_sources):
            raise ValueError(f"joint set {js.name!r}: derived joints from more than two sources")
        _PAIRS[js.name] = (np.array([s[0] for s in js.canonical_sources]),
                           np.array([s[-1] for s in js.canonical_sources]))
    return _PAIRS[js.name]


def canonical_coords(poses: np.ndarray, joint_set: str, use_3d: bool = False) -> np.ndarray:
    """``(T, J, C)`` poses → ``(T, 15, D)`` float64 canonical coordinates, NaN where missing
    (score <= 0 or NaN), a derived joint (mean of two sources) missing where either is.

    Image space gives D = 2 (x, y px). Camera space (C = 4) gives the pinhole projection
    (x/z, -y/z: y down like an image) or, with ``use_3d``, D = 3 (x, y, z)."""
    js = get_joint_set(joint_set)
    poses = np.asarray(poses)
    if poses.ndim != 3 or poses.shape[1] != js.size or poses.shape[2] not in (3, 4):
        raise ValueError(f"poses must have shape (T, {js.size}, 3|4) for joint set {js.name!r}, "
                         f"got {poses.shape}")
    i1, i2 = canonical_sources(js.name)
    xyz = np.where((poses[..., -1:] > 0), poses[..., :-1], np.nan).astype(np.float64)
    can = 0.5 * (xyz[:, i1] + xyz[:, i2])
    if can.shape[2] == 2:
        return can
    if use_3d:
        return can
    z = can[..., 2]
    z = np.where(z > 1e-6, z, np.nan)
    return np.stack([can[..., 0] / z, -can[..., 1] / z], axis=-1)


def fill_unseen(filled: np.ndarray) -> np.ndarray:
    """Joints never seen yet → hip centre (or the mean of the known joints where the hip centre is
    unknown). Works on ``(..., 15, D)``; a frame with nothing known stays NaN."""
    hip = filled[..., HIP, :]
    known = ~np.isnan(filled[..., 0])
    cnt = known.sum(axis=-1)
    mean = np.where(known[..., None], filled, 0.0).sum(axis=-2) / np.maximum(cnt, 1)[..., None]
    mean = np.where((cnt > 0)[..., None], mean, np.nan)
    hip = np.where(np.isnan(hip), mean, hip)
    return np.where(np.isnan(filled), hip[..., None, :], filled)


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = a - b
    return np.sqrt((d * d).sum(axis=-1))


def scale_measurement(filled: np.ndarray, seen: np.ndarray, scale: str) -> np.ndarray:
    """Per-frame scale measurement (NaN when unavailable), ``filled`` (..., 15, D) after the
    forward fill but before :func:`fill_unseen`; ``seen`` the joints seen in this very frame."""
    torso = _dist(filled[..., NECK, :], filled[..., HIP, :])
    missing = np.isnan(torso)
    if missing.any():
        # fall-backs when the neck or the hips are out of view (close-ups): shoulder or hip width
        shoulders = _dist(filled[..., L_SHOULDER, :], filled[..., R_SHOULDER, :]) * SHOULDER_RATIO
        hips = _dist(filled[..., L_HIP, :], filled[..., R_HIP, :]) * HIPS_RATIO
        torso = np.where(missing, shoulders, torso)
        torso = np.where(np.isnan(torso), hips, torso)
    torso = np.where(torso > 1e-9, torso, np.nan)
    if scale == "torso":
        return torso
    ankle = 0.5 * (filled[..., L_ANKLE, :] + filled[..., R_ANKLE, :])
    height = _dist(filled[..., HEAD, :], ankle) / HEIGHT_RATIO
    ok = seen[..., HEAD] & seen[..., L_ANKLE] & seen[..., R_ANKLE] & (height > 1e-9)
    return np.where(ok, height, torso)


def joint_angles(x: np.ndarray) -> np.ndarray:
    """Joint angles ``(..., 9)`` of ``(..., 15, D)`` coordinates: signed in 2D, unsigned in 3D."""
    a = x[..., ANGLE_TRIPLETS[:, 0], :] - x[..., ANGLE_TRIPLETS[:, 1], :]
    c = x[..., ANGLE_TRIPLETS[:, 2], :] - x[..., ANGLE_TRIPLETS[:, 1], :]
    dot = (a * c).sum(axis=-1)
    if x.shape[-1] == 2:
        cross = a[..., 0] * c[..., 1] - a[..., 1] * c[..., 0]
        return np.arctan2(cross, dot)
    cross = np.linalg.norm(np.cross(a, c), axis=-1)
    return np.arctan2(cross, dot)


def hip_centred(x: np.ndarray) -> np.ndarray:
    """Filled coordinates ``(..., 15, D)`` relative to the hip centre, the hip centre itself as is
    (so the whole body's motion, a jump, shows in its two columns): what the derivatives are taken on."""
    return x - x[..., HIP:HIP + 1, :] * _NOT_HIP


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def window_features(q: np.ndarray, s: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
    """Raw (unweighted) descriptor rows of the centre frames of 5-frame windows.

    ``q`` (N, 5, 15, D) the :func:`hip_centred` filled joints of frames t-2..t+2, ``s`` (N,) the
    centre frame's scale, ``theta`` (N, 5, 9) their :func:`joint_angles` (None: the angle block is
    zero). Returns (N, 14D + 15D + 15D + 9 + 4D). P is the centre frame's hip-centred joints over
    its scale; the derivatives, divided by the same scale, stay translation invariant."""
    n = q.shape[0]
    p = q[:, 2][:, _POS_JOINTS] / s[:, None, None]
    der = np.matmul(DERIVATIVE_KERNELS, q.reshape(n, 5, -1)) * (1.0 / s)[:, None, None]  # (N, 2, 15D)
    if theta is not None:
        dth = (_wrap(theta[:, 3] - theta[:, 1]) + 2.0 * _wrap(theta[:, 4] - theta[:, 0])) / 10.0
    else:
        dth = np.zeros((n, N_ANGLES))
    return np.concatenate([p.reshape(n, -1), der.reshape(n, -1), dth, arm_block(p)], axis=1)


@lru_cache(maxsize=None)
def arm_indices(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices into a flat P row (14·``dim``) of the arm joints and of their shoulders (made once
    per ``dim``: the online detector's multi-person path reads them every frame)."""
    return tuple((ARM_PAIRS[:, k, None] * dim + np.arange(dim)).ravel() for k in (1, 0))


def arm_block(p: np.ndarray) -> np.ndarray:
    """The A block ``(N, 4D)`` of centre-frame P rows ``(N, 14, D)``: arm joints less their shoulder."""
    joint, shoulder = arm_indices(p.shape[2])
    flat = p.reshape(len(p), -1)
    return flat[:, joint] - flat[:, shoulder]


# where the neck and the shoulders sit in the P block (every joint but the hip centre, in order)
POSTURE_P_INDEX = tuple(int(np.flatnonzero(_POS_JOINTS == j)[0]) for j in (NECK, L_SHOULDER, R_SHOULDER))
POSTURE_CLIP = 4.0  # a side view (shoulders on one point) makes the ratio unbounded


def posture(weighted: np.ndarray, dim: int) -> np.ndarray:
    """Posture features ``(N, dim)`` float32 of weighted descriptors ``(N, width)``: the neck relative
    to the hip centre over the shoulder width (0 where the shoulders coincide), clipped to
    ±:data:`POSTURE_CLIP`. They feed the posture codebook (``BagOfGesturelets(posture_words=...)``).

    Why: a bow seen from the front shortens the torso in the image by as much as it lowers the neck, so
    positions over the torso length hardly move while the bow is held (and the scale, an average,
    catches up with it); the shoulder width does not shorten when the body pitches. Read from the P
    block, whose columns share one factor per row in every form (block weight over RMS, unit norm,
    norm cap), so the ratio is the joints' own."""
    p = np.asarray(weighted, dtype=np.float32)
    neck, ls, rs = (p[:, k * dim:(k + 1) * dim] for k in POSTURE_P_INDEX)
    across = ls - rs
    width = np.sqrt((across * across).sum(axis=1, keepdims=True))
    ok = width > 0
    out = np.where(ok, neck / np.where(ok, width, np.float32(1.0)), np.float32(0.0))
    return np.clip(out, -POSTURE_CLIP, POSTURE_CLIP).astype(np.float32)


def block_slices(dim: int) -> list[slice]:
    """Slices of the P, dP, d²P, dΘ and A blocks in a raw descriptor of coordinate dimension ``dim``."""
    a = 14 * dim
    b = a + 15 * dim
    c = b + 15 * dim
    d = c + N_ANGLES
    return [slice(0, a), slice(a, b), slice(b, c), slice(c, d), slice(d, d + N_ARM * dim)]


def kept_blocks(use_angles: bool, arm_weight: float) -> list[int]:
    """Which blocks (indices into :func:`block_slices`) a weighted descriptor keeps."""
    return [0, 1, 2] + ([3] if use_angles else []) + ([4] if arm_weight else [])


def _block_weights(alpha: float, beta: float, gamma: float, arm_weight: float) -> list[float]:
    """The weight of each block of :func:`block_slices`, in its order."""
    return [1.0, alpha, beta, gamma, arm_weight]


def _ema(c: np.ndarray, a: float) -> np.ndarray:
    """Causal exponential moving average of the forward-filled measurements ``c`` (NaN until
    the first measurement); the same float operations as the online detector's per-frame update."""
    out = np.full(len(c), np.nan)
    s = float("nan")
    last = float("nan")
    b = 1.0 - a
    for i, v in enumerate(c.tolist()):
        if v == v:  # not NaN
            last = v
        if last == last:
            if s != s:
                s = last
            s = a * last + b * s
        out[i] = s
    return out


def raw_descriptors(poses: np.ndarray, config: DescriptorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Batch raw descriptors of one track: ``(T, dim)`` float64 (zero rows where invalid) and the
    ``(T,)`` validity mask. Frames after the end are padded with the last frame (the online
    detector does the same when a track is flushed)."""
    x = canonical_coords(poses, config.joint_set, config.use_3d)
    t, _, d = x.shape
    seen = ~np.isnan(x[..., 0])
    idx = np.where(seen, np.arange(t)[:, None], -1)
    idx = np.maximum.accumulate(idx, axis=0) if t else idx
    ff = np.where((idx >= 0)[..., None], x[np.maximum(idx, 0), np.arange(x.shape[1])[None, :]], np.nan)
    cand = scale_measurement(ff, seen, config.scale)
    scale = _ema(cand, config.scale_smoothing)
    filled = fill_unseen(ff)
    valid = ~np.isnan(scale) & ~np.isnan(filled[..., 0]).any(axis=1)
    dim = block_slices(d)[-1].stop
    out = np.zeros((t, dim))
    if not valid.any():
        return out, valid
    first = int(np.argmax(valid))  # once valid, every later frame is valid (forward fill)
    x = filled[first:]
    th = joint_angles(x) if config.angles else None
    n = t - first
    pad = np.concatenate([[0, 0], np.arange(n), [n - 1, n - 1]])
    win = pad[np.arange(n)[:, None] + np.arange(5)[None, :]]
    out[first:] = window_features(hip_centred(x)[win], scale[first:], None if th is None else th[win])
    return out, valid


def block_rms(raws: list[np.ndarray] | np.ndarray, dim: int) -> np.ndarray:
    """Root-mean-square norm of each of the five blocks over valid (non-zero) training rows.

    Summed example by example: a million training rows would otherwise be copied twice (about 2 GB)."""
    slices = block_slices(dim)
    sums = np.zeros(len(slices))
    rows = 0
    for r in (raws if isinstance(raws, list) else [raws]):
        r = r[np.any(r != 0, axis=1)]
        rows += len(r)
        for i, s in enumerate(slices):
            sums[i] += float(np.sum(r[:, s] ** 2))
    out = np.ones(len(slices))
    if rows:
        v = np.sqrt(sums / rows)
        out = np.where(v > 1e-12, v, 1.0)
    return out


def weight_vector(dim: int, alpha: float, beta: float, gamma: float, normalisation: str = "rms",
                  rms: np.ndarray | None = None, use_angles: bool = True,
                  arm_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Columns kept and one weight per column, so that (without ``clip``) the weighted descriptor is
    ``raw[:, cols] * w`` (then unit-normalised in the paper form): two numpy operations per frame."""
    sl = block_slices(dim)
    blocks = kept_blocks(use_angles, arm_weight)
    keep = [sl[i] for i in blocks]
    base = [_block_weights(alpha, beta, gamma, arm_weight)[i] for i in blocks]
    if normalisation == "rms":
        if rms is None:
            raise ValueError("the 'rms' normalisation needs the training block RMS")
        base = [w / rms[i] for w, i in zip(base, blocks)]
    elif normalisation != "paper":
        raise ValueError(f"normalisation must be 'rms' or 'paper', got {normalisation!r}")
    cols = np.concatenate([np.arange(k.start, k.stop) for k in keep])
    w = np.concatenate([np.full(k.stop - k.start, b) for k, b in zip(keep, base)])
    return cols, w


def apply_weights(raw: np.ndarray, cols: np.ndarray, w: np.ndarray, normalisation: str = "rms") -> np.ndarray:
    """Weighted descriptors (float32) of raw rows under a :func:`weight_vector` (unit norm in the
    paper form)."""
    out = raw[:, cols] * w
    if normalisation == "paper":
        nrm = np.sqrt((out * out).sum(axis=1, keepdims=True))
        out = out / np.where(nrm > 1e-12, nrm, 1.0)
    return out.astype(np.float32)


def weigh(raw: np.ndarray, dim: int, alpha: float, beta: float, gamma: float, normalisation: str = "rms",
          rms: np.ndarray | None = None, use_angles: bool = True, clip: float | None = None,
          arm_weight: float = 0.0) -> np.ndarray:
    """Weighted descriptors (float32) from raw rows. ``"rms"`` needs the training ``rms``; there
    ``clip`` caps each block's norm at ``clip`` times its RMS (tracking glitches make heavy tails)."""
    if not clip or normalisation == "paper":
        cols, w = weight_vector(dim, alpha, beta, gamma, normalisation, rms, use_angles, arm_weight)
        return apply_weights(raw, cols, w, normalisation)
    if normalisation != "rms":
        raise ValueError(f"normalisation must be 'rms' or 'paper', got {normalisation!r}")
    # the rms form with a cap: each block in units of its training RMS, its norm capped, then weighted
    sl = block_slices(dim)
    rms = np.ones(len(sl)) if rms is None else rms
    bw = _block_weights(alpha, beta, gamma, arm_weight)
    blocks = []
    for i in kept_blocks(use_angles, arm_weight):
        r = rms[i]
        b = raw[:, sl[i]] * (1.0 / r)
        nrm = np.sqrt((b * b).sum(axis=1, keepdims=True))
        b = b * np.minimum(1.0, clip / np.maximum(nrm, 1e-12))
        blocks.append(b * (bw[i] / r * r))
    out = np.concatenate(blocks, axis=1)
    return out.astype(np.float32)
