"""Synthetic skeletons: a kinematic body performing gestures, seen by a small robot camera.

Licence-clean training data for the shipped default model, and labelled data for tests.

A body (random height and proportions, joints placed where COCO annotators and MoveNet put them:
nose, eyes and ears on the head, shoulders at the acromion, hips at the trochanters) performs an
action given as per-frame *motion parameters* (root offset, body yaw, torso pitch/roll/yaw, head
yaw/pitch/roll, a wrist target and elbow pole per arm solved by two-bone IK, hip flexion/abduction
and knee flexion per leg). Forward kinematics gives 3D joints; the person stands at a distance of
0.5-3 m with a yaw within +-45 degrees in front of a camera at robot height; a perspective
(optionally fish-eye) projection maps them to a 320x240 image; joints outside the image are
missing (legs vanish when the person is close). Pose-network-like noise follows: temporally
correlated jitter, dropped joints in bursts (wrists drop most, more so when they move fast or are
hidden behind the body), wrists pulled toward the elbow, face points lost when the head turns away,
and short left/right swaps.

Labels (the ``label`` of each segment):

- gestures :data:`GESTURES`: ``bowing``, ``clapping``, ``drinking``, ``jumping``, ``waving``;
- ``neutral`` (:data:`NEUTRAL`), standing there not interacting, in the styles
  :data:`NEUTRAL_STYLES` (idle sway, arms crossed, hands behind back, looking around, hands clasped,
  hands on hips);
- distractors :data:`DISTRACTORS`, labelled ``"other:walking"``, ``"other:pointing"``,
  ``"other:scratching_head"``, ``"other:using_phone"`` (prefix :data:`OTHER_PREFIX`). They are
  negatives: use :func:`is_negative` / :func:`is_distractor`, or ``seq.meta["kind"]`` which is
  ``"gesture"``, ``"neutral"`` or ``"distractor"``.

Every sequence carries ``meta`` with ``source="synthetic"``, ``subject`` (synthetic bodies are
reused across clips so grouped splits work), and for clips ``action``, ``kind``, ``style``,
``hand``, ``distance_m``, ``yaw_deg``, ``fisheye``.

Everything is deterministic given the seed: clip ``i`` of class ``c`` depends only on
``(seed, c, i)``, so asking for fewer labels or fewer clips does not change the others.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from gesturelets.skeletons.joints import get_joint_set
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track

__all__ = [
    "GESTURES", "NEUTRAL", "NEUTRAL_STYLES", "DISTRACTORS", "OTHER_PREFIX", "DEFAULT_LABELS",
    "ALL_LABELS", "is_distractor", "is_negative", "generate_clips", "generate_streams",
    "Body", "sample_body", "body_joints_3d",
]

GESTURES = ("bowing", "clapping", "drinking", "jumping", "waving")
NEUTRAL = "neutral"
NEUTRAL_STYLES = ("idle", "arms_crossed", "hands_behind_back", "looking_around", "hands_clasped",
                  "hands_on_hips")
DISTRACTORS = ("walking", "pointing", "scratching_head", "using_phone")
OTHER_PREFIX = "other:"
DEFAULT_LABELS = GESTURES + (NEUTRAL,)
ALL_LABELS = DEFAULT_LABELS + tuple(OTHER_PREFIX + d for d in DISTRACTORS)

_COCO = get_joint_set("coco17")


def is_distractor(label: str) -> bool:
    return label.startswith(OTHER_PREFIX)


def is_negative(label: str) -> bool:
    """True for labels that are not gestures to detect: ``neutral`` and every ``other:...``."""
    return label == NEUTRAL or is_distractor(label)


def _action_of(label: str) -> str:
    """``"other:walking"`` / ``"walking"`` -> ``"walking"``; gestures and neutral unchanged."""
    name = label[len(OTHER_PREFIX):] if is_distractor(label) else label
    if name not in GESTURES and name != NEUTRAL and name not in DISTRACTORS:
        raise ValueError(f"unknown synthetic label {label!r}; known labels: {', '.join(ALL_LABELS)} "
                         f"(distractors may also be given without the {OTHER_PREFIX!r} prefix)")
    return name


def _label_of(action: str) -> str:
    return OTHER_PREFIX + action if action in DISTRACTORS else action


# --------------------------------------------------------------------------------------------
# Body

@dataclass(frozen=True)
class Body:
    """Dimensions in metres. Heights are above the ground, widths are half widths."""

    height: float
    hip_h: float          # height of the COCO hip keypoints when standing
    torso: float          # mid-hip to mid-shoulder
    shoulder_half: float
    hip_half: float
    upper_arm: float
    forearm: float
    thigh: float
    shank: float
    ankle_h: float
    head: float           # head scale (1 = adult proportions of a 1.7 m person)

    @property
    def reach(self) -> float:
        return self.upper_arm + self.forearm


def sample_body(rng: np.random.Generator) -> Body:
    """A random person: adults 1.50-1.95 m, sometimes a child (1.05-1.50 m); segment lengths vary
    independently by a few percent around anthropometric means (fractions of height)."""
    child = rng.random() < 0.15
    h = rng.uniform(1.05, 1.5) if child else rng.uniform(1.5, 1.95)
    v = lambda: rng.normal(1.0, 0.045)  # noqa: E731
    leg_frac = 0.49 if child else 0.53          # ground to hip keypoint (COCO hips sit near the trochanters)
    ankle_h = 0.04 * h
    hip_h = leg_frac * h * v()
    leg = hip_h - ankle_h
    split = rng.normal(0.51, 0.015)
    torso = 0.29 * h * v() * (1.05 if child else 1.0)
    head = (1.7 / h) ** 0.45 * rng.normal(1.0, 0.04)   # children have big heads
    return Body(height=h, hip_h=hip_h, torso=torso, shoulder_half=0.106 * h * v(),
                hip_half=0.072 * h * v() * rng.uniform(0.9, 1.12), upper_arm=0.178 * h * v(),
                forearm=0.152 * h * v(), thigh=leg * split, shank=leg * (1 - split), ankle_h=ankle_h,
                head=head)


# --------------------------------------------------------------------------------------------
# Motion parameters

_RX, _LIFT, _RZ, _BYAW, _TP, _TR, _TY, _HY, _HP, _HR = range(10)
_ARM = {"r": 10, "l": 16}   # wrist target (out, up, fwd) in reach units from the shoulder, elbow pole
_LEG = {"r": 22, "l": 25}   # hip flexion, hip abduction, knee flexion (rad)
_NP = 28
_REST_ARM = np.array([0.10, -0.965, 0.06, 0.3, 0.0, -1.0])
_REST_LEG = np.array([0.0, 0.03, 0.03])


def _other(side: str) -> str:
    return "l" if side == "r" else "r"


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _env(t: np.ndarray, rise: float, hold_end: float, fall: float) -> np.ndarray:
    """0 -> 1 over [0, rise], 1 until ``hold_end``, 1 -> 0 over [hold_end, hold_end + fall]."""
    up = _smoothstep(t / max(rise, 1e-6))
    down = 1 - _smoothstep((t - hold_end) / max(fall, 1e-6))
    return np.minimum(up, down)


def _keyframes(t: np.ndarray, times, values) -> np.ndarray:
    """Piecewise smoothstep interpolation through ``(times[i], values[i])``; values scalar or vector."""
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    w = _smoothstep((t - times[i]) / np.maximum(times[i + 1] - times[i], 1e-6))
    if values.ndim > 1:
        w = w[:, None]
    return values[i] * (1 - w) + values[i + 1] * w


def _wobble(rng: np.random.Generator, t: np.ndarray, sd: float, fmax: float = 0.4, k: int = 3) -> np.ndarray:
    """Smooth random motion: a sum of ``k`` slow sinusoids with random frequency and phase."""
    f = rng.uniform(0.05, fmax, k)
    ph = rng.uniform(0, 2 * np.pi, k)
    a = rng.normal(0, sd / math.sqrt(k / 2), k)
    return (a[None] * np.sin(2 * np.pi * f[None] * t[:, None] + ph[None])).sum(1)


@dataclass
class _Ctx:
    rng: np.random.Generator
    fps: float
    body: Body
    speed: float = 1.0
    amp: float = 1.0
    hand: str = "r"
    style: str = ""
    angle: float | None = None    # walking direction, chosen by the stream planner

    def frames(self, duration: float) -> np.ndarray:
        n = max(3, int(round(duration * self.fps)))
        return np.arange(n) / self.fps

    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))


def _rest(c: _Ctx, t: np.ndarray, sway: float = 1.0) -> np.ndarray:
    """Standing at rest with idle micro-motion (weight shift, breathing, small head and arm moves)."""
    n = len(t)
    rng = c.rng
    p = np.zeros((n, _NP))
    for s in ("r", "l"):
        p[:, _ARM[s]:_ARM[s] + 6] = _REST_ARM + rng.normal(0, [0.03, 0.01, 0.03, 0.1, 0.1, 0.1])
        p[:, _ARM[s]] += _wobble(rng, t, 0.015 * sway)
        p[:, _ARM[s] + 2] += _wobble(rng, t, 0.02 * sway)
        p[:, _LEG[s]:_LEG[s] + 3] = _REST_LEG + rng.normal(0, [0.02, 0.02, 0.02])
    p[:, _RX] = _wobble(rng, t, 0.015 * sway, 0.3)
    p[:, _TR] = _wobble(rng, t, 0.02 * sway, 0.3)
    p[:, _TP] = rng.normal(0.02, 0.03) + _wobble(rng, t, 0.01 * sway)
    p[:, _HY] = rng.normal(0, 0.08) + _wobble(rng, t, 0.05 * sway)
    p[:, _HP] = rng.normal(0.0, 0.06) + _wobble(rng, t, 0.03 * sway)
    p[:, _HR] = rng.normal(0, 0.03) + _wobble(rng, t, 0.02 * sway)
    # weight shift onto one leg: the other knee relaxes a little
    shift = 0.5 + 0.5 * np.sin(2 * np.pi * rng.uniform(0.05, 0.15) * t + rng.uniform(0, 6.3))
    p[:, _LEG["r"] + 2] += 0.08 * sway * shift
    p[:, _LEG["l"] + 2] += 0.08 * sway * (1 - shift)
    return p


def _set_arm(p: np.ndarray, side: str, target, pole, w) -> None:
    """Blend arm ``side`` toward ``target``/``pole`` ((n, 3) or (3,)) with weight ``w`` (n,)."""
    i = _ARM[side]
    w = np.asarray(w, float)[:, None] if np.ndim(w) else float(w)
    p[:, i:i + 3] = p[:, i:i + 3] * (1 - w) + np.asarray(target, float) * w
    p[:, i + 3:i + 6] = p[:, i + 3:i + 6] * (1 - w) + np.asarray(pole, float) * w


def _midline_out(c: _Ctx, lateral_m: float = 0.0) -> float:
    """Arm 'out' coordinate (reach units) of a point ``lateral_m`` metres out from the body midline."""
    return (lateral_m - c.body.shoulder_half) / c.body.reach


def _up(c: _Ctx, metres_above_shoulders: float) -> float:
    return metres_above_shoulders / c.body.reach


def _jit(c: _Ctx, v, sd: float = 0.04) -> np.ndarray:
    return np.asarray(v, float) + c.rng.normal(0, sd, len(v))


# ---- gestures -------------------------------------------------------------------------------

def _waving(c: _Ctx) -> np.ndarray:
    rise, fall = c.u(0.3, 0.6) / c.speed, c.u(0.3, 0.6) / c.speed
    f = c.u(1.4, 3.0) * c.speed
    hold = c.rng.integers(2, 7) / f
    t = c.frames(rise + hold + fall)
    p = _rest(c, t)
    style = c.style or str(c.rng.choice(["bent", "high", "low", "flap"], p=[0.5, 0.2, 0.15, 0.15]))
    c.style = style
    base = {"bent": (0.38, 0.50, 0.25), "high": (0.28, 0.88, 0.15), "low": (0.45, 0.12, 0.45),
            "flap": (0.30, 0.45, 0.35)}[style]
    pole = {"bent": (1, -0.5, -0.3), "high": (1, 0, -0.4), "low": (1, -1, 0), "flap": (1, -0.7, 0)}[style]
    amp = {"bent": 0.18, "high": 0.25, "low": 0.16, "flap": 0.07}[style] * c.amp
    env = _env(t, rise, rise + hold, fall)
    inner = _env(t - rise * 0.6, rise * 0.5, hold, fall * 0.5)
    osc = np.sin(2 * np.pi * f * (t - rise) + c.u(-0.5, 0.5)) * amp * inner
    both = c.rng.random() < 0.12
    for side in ((c.hand, _other(c.hand)) if both else (c.hand,)):
        b = _jit(c, base)
        tgt = np.stack([b[0] + osc, b[1] - 0.8 * osc ** 2, b[2] + 0.2 * osc], 1)
        _set_arm(p, side, tgt, _jit(c, pole, 0.1), env)
    p[:, _HY] += env * c.rng.normal(0, 0.1)
    p[:, _TR] += env * (0.05 if c.hand == "l" else -0.05) * c.rng.random()
    return p


def _clapping(c: _Ctx) -> np.ndarray:
    rise, fall = c.u(0.25, 0.5) / c.speed, c.u(0.25, 0.5) / c.speed
    f = c.u(1.8, 3.6) * c.speed
    hold = c.rng.integers(3, 11) / f
    t = c.frames(rise + hold + fall)
    p = _rest(c, t)
    high = c.rng.random() < 0.1
    c.style = "overhead" if high else "chest"
    up = 0.9 if high else c.u(-0.55, -0.12)
    fwd = 0.2 if high else c.u(0.5, 0.75)
    sep_max = c.u(0.18, 0.45) * c.amp
    env = _env(t, rise, rise + hold, fall)
    sep = 0.07 + sep_max * (0.5 + 0.5 * np.cos(2 * np.pi * f * (t - rise)))
    for side in ("r", "l"):
        out = _midline_out(c, 0.0) + sep / 2 / c.body.reach
        tgt = np.stack([out, np.full_like(t, up + c.rng.normal(0, 0.03)), np.full_like(t, fwd)], 1)
        _set_arm(p, side, tgt, _jit(c, (1, 0, -0.3) if high else (0.5, -1, 0), 0.15), env)
    p[:, _HP] += env * c.u(0.0, 0.15)
    return p


def _drinking(c: _Ctx) -> np.ndarray:
    lift, lower = c.u(0.6, 1.1) / c.speed, c.u(0.6, 1.1) / c.speed
    sip = c.u(0.8, 2.5) / c.speed
    t = c.frames(lift + sip + lower)
    p = _rest(c, t)
    b = c.body
    mouth = (_midline_out(c, c.u(0.02, 0.06)), _up(c, 0.07 * b.height * b.head - 0.07),
             (0.06 * b.height + 0.05) / b.reach)
    env = _env(t, lift, lift + sip, lower)
    tilt = _env(t - lift, sip * 0.25, sip * 0.8, sip * 0.2)
    tgt = np.tile(_jit(c, mouth, 0.03), (len(t), 1))
    tgt[:, 1] += tilt * 0.06 / b.reach
    _set_arm(p, c.hand, tgt, _jit(c, (0.5, -1, 0.3), 0.15), env)
    p[:, _HP] -= tilt * c.u(0.15, 0.4) * c.amp
    p[:, _TP] -= tilt * c.u(0.0, 0.08)
    return p


def _bowing(c: _Ctx) -> np.ndarray:
    down, hold, up = c.u(0.5, 1.0) / c.speed, c.u(0.2, 1.2) / c.speed, c.u(0.6, 1.2) / c.speed
    t = c.frames(down + hold + up)
    p = _rest(c, t, sway=0.5)
    angle = min(1.2, c.u(0.35, 1.0) * c.amp)
    env = _env(t, down, down + hold, up)
    p[:, _TP] += angle * env
    p[:, _HP] += env * c.u(-0.1, 0.3)
    p[:, _RZ] -= 0.06 * np.sin(angle) * env
    for s in ("r", "l"):
        p[:, _LEG[s] + 2] += 0.06 * env
    clasp = c.rng.random() < 0.3
    c.style = "hands_clasped" if clasp else "hands_at_sides"
    for s in ("r", "l"):
        if clasp:
            _set_arm(p, s, _jit(c, (_midline_out(c, 0.04), -0.85, 0.3), 0.03), (1, 0, -0.5), env)
        else:
            _set_arm(p, s, _jit(c, (0.06, -0.97, 0.12), 0.03), (0.3, 0, -1), env)
    return p


def _jumping(c: _Ctx) -> np.ndarray:
    n_jumps = int(c.rng.integers(1, 4))
    style = c.style or str(c.rng.choice(["swing", "arms_up", "still"], p=[0.55, 0.25, 0.2]))
    c.style = style
    times, lift_kf, knee_kf, arm_kf = [0.0], [0.0], [0.05], [0.0]
    now = c.u(0.1, 0.3)
    times.append(now), lift_kf.append(0.0), knee_kf.append(0.05), arm_kf.append(0.0)
    flights = []
    for _ in range(n_jumps):
        crouch = c.u(0.25, 0.45) / c.speed
        depth = c.u(0.5, 1.1) * c.amp
        tf = c.u(0.25, 0.45)
        now += crouch
        times.append(now), lift_kf.append(0.0), knee_kf.append(depth), arm_kf.append(-1.0)
        now += 0.08
        times.append(now), lift_kf.append(0.0), knee_kf.append(0.1), arm_kf.append(1.0)
        flights.append((now, tf))
        now += tf
        times.append(now), lift_kf.append(0.0), knee_kf.append(0.2), arm_kf.append(0.7)
        now += c.u(0.12, 0.25)
        times.append(now), lift_kf.append(0.0), knee_kf.append(depth * c.u(0.4, 0.8)), arm_kf.append(-0.3)
    now += c.u(0.25, 0.5) / c.speed
    times.append(now), lift_kf.append(0.0), knee_kf.append(0.05), arm_kf.append(0.0)
    t = c.frames(now + 0.1)
    p = _rest(c, t, sway=0.3)
    knee = _keyframes(t, times, knee_kf)
    arm = _keyframes(t, times, arm_kf)
    lift = np.zeros_like(t)
    for t0, tf in flights:
        s = (t - t0) / tf
        inside = (s > 0) & (s < 1)
        lift[inside] = 9.81 * tf * tf / 2 * s[inside] * (1 - s[inside])
    p[:, _LIFT] = lift
    for s in ("r", "l"):
        p[:, _LEG[s] + 2] = knee + c.rng.normal(0, 0.03)
        p[:, _LEG[s]] = knee * c.u(0.45, 0.6)
    p[:, _TP] += knee * c.u(0.25, 0.45)
    swing_fwd = np.clip(arm, 0, None)
    back = np.clip(-arm, 0, None)
    for s in ("r", "l"):
        i = _ARM[s]
        if style == "swing":
            fwd_up = _jit(c, (0.15, 0.3, 0.9), 0.08)
            _set_arm(p, s, 0.97 * fwd_up / np.linalg.norm(fwd_up), (0.3, -1, 0), swing_fwd)
            _set_arm(p, s, _jit(c, (0.12, -0.85, -0.45), 0.05), (0.3, 0, -1), back)
        elif style == "arms_up":
            _set_arm(p, s, _jit(c, (0.35, 0.9, 0.1), 0.05), (1, 0, -0.3), swing_fwd)
            p[:, i + 2] -= 0.35 * back
        else:
            p[:, i] += 0.08 * np.abs(arm)
    return p


# ---- neutral ----------------------------------------------------------------------------------

def _neutral(c: _Ctx) -> np.ndarray:
    style = c.style or str(c.rng.choice(NEUTRAL_STYLES, p=[0.3, 0.17, 0.15, 0.18, 0.1, 0.1]))
    c.style = style
    t = c.frames(c.u(2.0, 5.0))
    p = _rest(c, t, sway=c.u(0.7, 1.8))
    n = len(t)
    one = np.ones(n)
    if style == "arms_crossed":
        top = c.hand
        for s, du in ((top, 0.04), (_other(top), -0.04)):
            _set_arm(p, s, _jit(c, (-0.42, -0.33 + du, 0.38 + du), 0.03), _jit(c, (1, -0.5, 0), 0.1), one)
    elif style == "hands_behind_back":
        for s in ("r", "l"):
            _set_arm(p, s, _jit(c, (_midline_out(c, 0.03), -0.82, -0.28), 0.03), (0.6, 0, -1), one)
    elif style == "hands_clasped":
        for s in ("r", "l"):
            _set_arm(p, s, _jit(c, (_midline_out(c, 0.03), -0.8, 0.3), 0.03), (0.8, 0, -0.6), one)
    elif style == "hands_on_hips":
        for s in ("r", "l"):
            out = (c.body.hip_half + 0.04 - c.body.shoulder_half) / c.body.reach
            _set_arm(p, s, _jit(c, (out, -c.body.torso / c.body.reach + 0.1, 0.0), 0.03), (1, 0, -0.3), one)
    elif style == "looking_around":
        times, vals, now = [0.0], [0.0], 0.0
        while now < t[-1]:
            now += c.u(0.4, 0.9)
            times.append(now), vals.append(c.rng.choice([-1, 1]) * c.u(0.3, 1.1))
            now += c.u(0.3, 1.2)
            times.append(now), vals.append(vals[-1])
        yaw = _keyframes(t, times, vals)
        p[:, _HY] += yaw
        p[:, _TY] += 0.25 * yaw
        p[:, _HP] += _wobble(c.rng, t, 0.1)
    return p


# ---- distractors --------------------------------------------------------------------------------

def _walking(c: _Ctx) -> np.ndarray:
    fc = c.u(0.8, 1.05) * math.sqrt(c.speed)
    t = c.frames(c.u(2.0, 4.0))
    p = _rest(c, t, sway=0.2)
    a_hip = c.u(0.28, 0.45) * c.amp
    step = 2 * (c.body.thigh + c.body.shank) * math.sin(a_hip)
    v = 2 * step * fc * c.u(0.85, 1.0)
    alpha = c.angle
    if alpha is None:
        alpha = c.rng.choice([-1, 1]) * c.u(0.35, 1.95)
    c.style = "across" if abs(abs(alpha) - math.pi / 2) < 0.6 else ("towards" if abs(alpha) < 1 else "away")
    ph = 2 * np.pi * fc * t + c.u(0, 6.3)
    for s, off in (("r", 0.0), ("l", np.pi)):
        phi = ph + off
        p[:, _LEG[s]] = a_hip * np.sin(phi)
        p[:, _LEG[s] + 2] = 0.08 + c.u(0.6, 0.9) * np.clip(np.cos(phi + np.pi / 6), 0, None) ** 1.5
        i = _ARM[s]
        p[:, i + 2] += -c.u(0.15, 0.3) * np.sin(phi)
        p[:, i] += 0.05
    p[:, _BYAW] = alpha
    p[:, _RX] += v * t * math.sin(alpha)
    p[:, _RZ] += v * t * math.cos(alpha)
    p[:, _TY] += 0.08 * np.sin(ph)
    if c.rng.random() < 0.4:   # glance at the camera
        p[:, _HY] -= alpha * 0.6 * _env(t - c.u(0, t[-1] / 2), 0.4, c.u(0.3, 1.0), 0.4)
    return p


def _pointing(c: _Ctx) -> np.ndarray:
    rise, hold, fall = c.u(0.3, 0.6) / c.speed, c.u(0.6, 2.0), c.u(0.3, 0.6) / c.speed
    t = c.frames(rise + hold + fall)
    p = _rest(c, t)
    d = np.array([c.u(0.05, 0.9), c.u(-0.15, 0.45), c.u(0.5, 1.0)])
    d *= 0.985 / np.linalg.norm(d)
    env = _env(t, rise, rise + hold, fall)
    tgt = np.tile(d, (len(t), 1)) + np.stack([_wobble(c.rng, t, 0.01, 2.0)] * 3, 1)
    _set_arm(p, c.hand, tgt, (1, -0.2, -0.2), env)
    p[:, _HY] += env * (d[0] if c.hand == "l" else -d[0]) * 0.6
    c.style = "point"
    return p


def _scratching_head(c: _Ctx) -> np.ndarray:
    rise, hold, fall = c.u(0.4, 0.7) / c.speed, c.u(1.0, 3.0), c.u(0.4, 0.7) / c.speed
    t = c.frames(rise + hold + fall)
    p = _rest(c, t)
    b = c.body
    where = str(c.rng.choice(["top", "side", "back"]))
    c.style = where
    lat = {"top": 0.02, "side": 0.07, "back": 0.03}[where]
    fwd = {"top": 0.0, "side": 0.02, "back": -0.08}[where]
    base = np.array([_midline_out(c, lat), _up(c, 0.12 * b.height * b.head - 0.04), fwd / b.reach])
    env = _env(t, rise, rise + hold, fall)
    f = c.u(3.0, 5.0)
    osc = 0.03 / b.reach * np.sin(2 * np.pi * f * t)
    tgt = np.tile(_jit(c, base, 0.03), (len(t), 1))
    tgt[:, 0] += osc
    tgt[:, 1] += 0.5 * osc
    _set_arm(p, c.hand, tgt, _jit(c, (1, 0.5, 0.1), 0.1), env)
    p[:, _HR] += env * c.u(0.0, 0.2) * (1 if c.hand == "r" else -1)
    p[:, _HP] += env * c.u(0.0, 0.2)
    return p


def _using_phone(c: _Ctx) -> np.ndarray:
    style = c.style or str(c.rng.choice(["texting", "texting_one_hand", "call"], p=[0.45, 0.25, 0.3]))
    c.style = style
    rise, hold, fall = c.u(0.4, 0.8) / c.speed, c.u(1.5, 4.0), c.u(0.4, 0.8) / c.speed
    t = c.frames(rise + hold + fall)
    p = _rest(c, t, sway=0.6)
    b = c.body
    env = _env(t, rise, rise + hold, fall)
    if style == "call":
        ear = (_midline_out(c, 0.045 * b.height * b.head + 0.02), _up(c, 0.104 * b.height * b.head - 0.1),
               0.04 / b.reach)
        _set_arm(p, c.hand, _jit(c, ear, 0.03), _jit(c, (0.3, -1, 0.3), 0.1), env)
        p[:, _HR] += env * c.u(-0.1, 0.1)
    else:
        hands = ("r", "l") if style == "texting" else (c.hand,)
        up, fwd = c.u(-0.45, -0.2), c.u(0.38, 0.55)
        for s in hands:
            tgt = np.tile(_jit(c, (_midline_out(c, 0.05), up, fwd), 0.02), (len(t), 1))
            tgt[:, 0] += _wobble(c.rng, t, 0.01, 3.0)
            _set_arm(p, s, tgt, (0.6, -1, -0.2), env)
        p[:, _HP] += env * c.u(0.35, 0.7)
    return p


_ACTIONS = {"waving": _waving, "clapping": _clapping, "drinking": _drinking, "bowing": _bowing,
            "jumping": _jumping, "neutral": _neutral, "walking": _walking, "pointing": _pointing,
            "scratching_head": _scratching_head, "using_phone": _using_phone}
_ONE_HANDED = {"waving", "drinking", "pointing", "scratching_head", "using_phone", "neutral"}


# --------------------------------------------------------------------------------------------
# Forward kinematics

def _rot(a, i, j):
    """(n, 3, 3) rotations by angles ``a`` in the plane of axes i -> j."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    k = 3 - i - j
    R[:, k, k] = 1
    R[:, i, i] = c
    R[:, j, j] = c
    R[:, i, j] = -s
    R[:, j, i] = s
    return R


def _rx(a):   # pitch: +y toward +z
    return _rot(a, 1, 2)


def _ry(a):   # yaw: +z toward +x
    return _rot(a, 2, 0)


def _rz(a):   # roll: +x toward +y
    return _rot(a, 0, 1)


def _apply(R, v):
    return np.einsum("nij,nj->ni", R, v)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _ik(shoulder, target, pole, a, b):
    """Two-bone IK: elbow and wrist for a wrist target (clamped to reach) and an elbow pole direction."""
    d_vec = target - shoulder
    d = np.clip(np.linalg.norm(d_vec, axis=1), abs(a - b) + 1e-3, (a + b) * 0.999)
    u = _unit(d_vec)
    v = pole - (pole * u).sum(1, keepdims=True) * u
    bad = np.linalg.norm(v, axis=1) < 1e-6
    if bad.any():
        v[bad] = np.cross(u[bad], [1.0, 0.0, 0.0])
    v = _unit(v)
    cos_a = np.clip((a * a + d * d - b * b) / (2 * a * d), -1, 1)
    sin_a = np.sqrt(1 - cos_a ** 2)
    elbow = shoulder + a * (cos_a[:, None] * u + sin_a[:, None] * v)
    return elbow, shoulder + u * d[:, None]


def body_joints_3d(params: np.ndarray, body: Body) -> np.ndarray:
    """Motion parameters ``(T, 28)`` -> coco17 joints ``(T, 17, 3)`` in the body's stance frame
    (metres; x = the person's left, y = up, z = the person's front at zero yaw; ground at y = 0)."""
    p = np.asarray(params, float)
    n = len(p)
    B = body
    R_body = _ry(p[:, _BYAW])
    # legs, pelvis at the origin first
    joints = np.zeros((n, 17, 3))
    hips, knees, ankles = {}, {}, {}
    for s, sign in (("l", 1.0), ("r", -1.0)):
        f, ab, k = p[:, _LEG[s]], p[:, _LEG[s] + 1], p[:, _LEG[s] + 2]
        hip = np.stack([np.full(n, sign * B.hip_half), np.zeros(n), np.zeros(n)], 1)
        thigh_dir = _unit(np.stack([sign * np.sin(ab), -np.cos(f), np.sin(f)], 1))
        shank_dir = _unit(np.stack([sign * np.sin(ab), -np.cos(f - k), np.sin(f - k)], 1))
        knee = hip + B.thigh * thigh_dir
        hips[s], knees[s], ankles[s] = hip, knee, knee + B.shank * shank_dir
    lowest = np.minimum(ankles["l"][:, 1], ankles["r"][:, 1])
    pelvis_y = B.ankle_h - lowest + p[:, _LIFT]
    root = np.stack([p[:, _RX], pelvis_y, p[:, _RZ]], 1)

    def place(v):   # pelvis-frame vector -> stance frame
        return root + _apply(R_body, v)

    R_t = np.einsum("nij,njk->nik", R_body,
                    np.einsum("nij,njk->nik", _ry(p[:, _TY]), np.einsum("nij,njk->nik", _rx(p[:, _TP]),
                                                                        _rz(p[:, _TR]))))
    neck = root + _apply(R_t, np.tile([0.0, B.torso, 0.0], (n, 1)))
    R_h = np.einsum("nij,njk->nik", R_t,
                    np.einsum("nij,njk->nik", _ry(p[:, _HY]), np.einsum("nij,njk->nik", _rx(p[:, _HP]),
                                                                        _rz(p[:, _HR]))))
    hs = B.height * B.head
    pivot = neck + _apply(R_t, np.tile([0.0, 0.034 * hs, 0.012 * hs], (n, 1)))
    face = {"nose": (0.0, 0.062, 0.058), "l_eye": (0.019, 0.078, 0.047), "r_eye": (-0.019, 0.078, 0.047),
            "l_ear": (0.043, 0.07, -0.004), "r_ear": (-0.043, 0.07, -0.004)}
    for name, off in face.items():
        joints[:, _COCO.index(name)] = pivot + _apply(R_h, np.tile(np.array(off) * hs, (n, 1)))
    for s, sign in (("l", 1.0), ("r", -1.0)):
        sh = neck + _apply(R_t, np.tile([sign * B.shoulder_half, 0.0, 0.0], (n, 1)))
        i = _ARM[s]
        tv = p[:, i:i + 3] * np.array([sign, 1.0, 1.0])
        pv = p[:, i + 3:i + 6] * np.array([sign, 1.0, 1.0])
        target = sh + _apply(R_t, tv) * B.reach
        elbow, wrist = _ik(sh, target, _apply(R_t, pv), B.upper_arm, B.forearm)
        joints[:, _COCO.index(f"{s}_shoulder")] = sh
        joints[:, _COCO.index(f"{s}_elbow")] = elbow
        joints[:, _COCO.index(f"{s}_wrist")] = wrist
        joints[:, _COCO.index(f"{s}_hip")] = place(hips[s])
        joints[:, _COCO.index(f"{s}_knee")] = place(knees[s])
        joints[:, _COCO.index(f"{s}_ankle")] = place(ankles[s])
    return joints


# --------------------------------------------------------------------------------------------
# Camera and pose-network noise

@dataclass
class _View:
    distance: float
    yaw: float            # person's yaw against facing the camera (rad)
    cam_h: float
    pitch: float
    pan: float
    focal: float
    fisheye: bool
    width: int
    height: int
    lateral: float = 0.0


def _sample_view(rng, body: Body, width: int, height: int, fisheye_p: float, distance, yaw_deg) -> _View:
    lo, hi = distance
    d = lo + (hi - lo) * rng.beta(1.6, 1.3)
    cam_h = rng.uniform(0.9, 1.45)
    close = float(np.clip((2.0 - d) / 1.5, 0, 1))       # a robot looks at the face of someone close
    aim = body.height * rng.uniform(0.5 + 0.25 * close, 0.85 + 0.05 * close)
    fisheye = bool(rng.random() < fisheye_p)
    if fisheye:
        hfov = math.radians(rng.uniform(110, 150))
        focal = (width / 2) / (hfov / 2)       # equidistant: r = f * theta
    else:
        hfov = math.radians(rng.uniform(55, 75))
        focal = (width / 2) / math.tan(hfov / 2)
    pitch = math.atan2(aim - cam_h, d) + rng.normal(0, 0.05)
    pan = rng.uniform(-0.3, 0.3) * hfov / 2
    return _View(distance=d, yaw=math.radians(rng.uniform(-yaw_deg, yaw_deg)), cam_h=cam_h, pitch=pitch,
                 pan=pan, focal=focal, fisheye=fisheye, width=width, height=height)


def _to_camera(j: np.ndarray, v: _View) -> np.ndarray:
    """Stance-frame joints -> camera frame (x right, y down, z forward)."""
    c, s = math.cos(v.yaw), math.sin(v.yaw)
    x = c * j[..., 0] + s * j[..., 2]
    z = -s * j[..., 0] + c * j[..., 2]
    X = v.lateral + x                     # the person's left is the viewer's right
    Y = j[..., 1] - v.cam_h
    Z = v.distance - z
    cp, sp = math.cos(v.pan), math.sin(v.pan)
    X, Z = cp * X - sp * Z, sp * X + cp * Z
    ct, st = math.cos(v.pitch), math.sin(v.pitch)
    depth = Y * st + Z * ct
    up = Y * ct - Z * st
    return np.stack([X, -up, depth], -1)


def _project(cam: np.ndarray, v: _View) -> tuple[np.ndarray, np.ndarray]:
    X, Y, Z = cam[..., 0], cam[..., 1], cam[..., 2]
    cx, cy = v.width / 2, v.height / 2
    if v.fisheye:
        r = np.hypot(X, Y)
        theta = np.arctan2(r, Z)
        rd = v.focal * theta * (1 - 0.05 * theta ** 2)
        scale = np.where(r > 1e-9, rd / np.maximum(r, 1e-9), 0.0)
        uv = np.stack([cx + X * scale, cy + Y * scale], -1)
        valid = theta < math.radians(85)
    else:
        Zs = np.maximum(Z, 1e-6)
        uv = np.stack([cx + v.focal * X / Zs, cy + v.focal * Y / Zs], -1)
        valid = Z > 0.1
    inside = valid & (uv[..., 0] >= 0) & (uv[..., 0] < v.width) & (uv[..., 1] >= 0) & (uv[..., 1] < v.height)
    return uv, inside


_I = {name: i for i, name in enumerate(_COCO.joints)}
#                  nose eyes ears  shoulders elbows wrists hips knees ankles
_DROP = np.array([0.02, 0.03, 0.03, 0.05, 0.05, 0.015, 0.015, 0.04, 0.04, 0.12, 0.12,
                  0.03, 0.03, 0.05, 0.05, 0.08, 0.08])
# typical MoveNet scores per joint (real MoveNet tracks at 320x240 have a median score near 0.5)
_SCORE = np.array([0.66, 0.64, 0.64, 0.52, 0.52, 0.64, 0.64, 0.52, 0.52, 0.38, 0.38,
                   0.54, 0.54, 0.47, 0.47, 0.42, 0.42])
_JIT = np.array([0.6, 0.5, 0.5, 0.8, 0.8, 0.8, 0.8, 1.0, 1.0, 1.6, 1.6, 1.0, 1.0, 1.1, 1.1, 1.4, 1.4])
_SWAPS = [("wrist",), ("elbow", "wrist"), ("ankle", "knee"), ("eye", "ear")]
_MIRROR_PAIRS = [(i, int(j)) for i, j in enumerate(_COCO.mirror_permutation) if j > i]


def _bursts(rng, p: np.ndarray, run_frames) -> np.ndarray:
    """Boolean (T, J) on/off chains with stationary probability ``p`` (T, J) and mean run length(s)."""
    T, J = p.shape
    p = np.clip(p, 0, 0.95)
    leave = 1.0 / np.maximum(np.asarray(run_frames, float), 1.0)
    enter = np.clip(p * leave / (1 - p), 0, 1)
    u = rng.random((T, J))
    out = np.zeros((T, J), bool)
    state = rng.random(J) < p[0]
    for t in range(T):
        state = np.where(state, u[t] >= leave, u[t] < enter[t])
        out[t] = state
    return out


def _network_noise(rng, uv, inside, cam, fps, level: float, difficulty: float):
    """Image-space joints (T, 17, 2) -> MoveNet-like keypoints (T, 17, 3) with missing joints NaN/0."""
    T = len(uv)
    sh = (uv[:, _I["l_shoulder"]] + uv[:, _I["r_shoulder"]]) / 2
    hp = (uv[:, _I["l_hip"]] + uv[:, _I["r_hip"]]) / 2
    torso_px = float(np.nanmedian(np.linalg.norm(sh - hp, axis=1)))
    torso_px = max(torso_px, 8.0)
    small = np.clip((40.0 - torso_px) / 30.0, 0, 1)        # 0 for a big person, 1 for a tiny one
    k = level * difficulty
    # temporally correlated jitter (AR(1)) plus white jitter, in torso units
    sd = torso_px * 0.018 * k * (1 + small) * _JIT
    white = rng.normal(0, 1, (T, 17, 2)) * sd[None, :, None]
    rho = 0.75
    e = rng.normal(0, 1, (T, 17, 2)) * (sd[None, :, None] * math.sqrt(1 - rho ** 2))
    e[0] /= math.sqrt(1 - rho ** 2)                      # start in the stationary distribution
    drift = lfilter([1.0], [1.0, -rho], e, axis=0)
    out = uv + white + drift
    # drop probabilities
    p = np.tile(_DROP * k * (1 + 1.5 * small), (T, 1))
    speed = np.zeros((T, 17))
    speed[1:] = np.linalg.norm(np.diff(uv, axis=0), axis=2) * (15.0 / fps) / torso_px
    for w in ("l_wrist", "r_wrist"):       # fast wrists blur away
        p[:, _I[w]] += np.clip(1.2 * (speed[:, _I[w]] - 0.12), 0, 0.45) * level
    # hidden joints: behind the torso from the camera's view, or the face turned away
    z = cam[..., 2]
    torso_z = (z[:, _I["l_shoulder"]] + z[:, _I["r_shoulder"]] + z[:, _I["l_hip"]] + z[:, _I["r_hip"]]) / 4
    quad = uv[:, [_I["l_shoulder"], _I["r_shoulder"], _I["l_hip"], _I["r_hip"]]]
    lo, hi = quad[..., 0].min(1), quad[..., 0].max(1)
    top, bottom = quad[..., 1].min(1), quad[..., 1].max(1)
    pad = 0.1 * (hi - lo)
    for name in ("l_wrist", "r_wrist", "l_elbow", "r_elbow"):
        j = _I[name]
        u_, v_ = uv[:, j, 0], uv[:, j, 1]
        hidden = ((z[:, j] > torso_z + 0.1) & (u_ > lo + pad) & (u_ < hi - pad)
                  & (v_ > top - 0.1 * torso_px) & (v_ < bottom + 0.2 * torso_px))
        p[hidden, j] += 0.7 if "wrist" in name else 0.4
    head_fwd = cam[:, _I["nose"]] - (cam[:, _I["l_ear"]] + cam[:, _I["r_ear"]]) / 2
    to_cam = -cam[:, _I["nose"]]
    facing = (_unit(head_fwd) * _unit(to_cam)).sum(1)
    for name in ("nose", "l_eye", "r_eye"):
        p[facing < 0.0, _I[name]] += 0.85
    ear_axis = _unit(cam[:, _I["l_ear"]] - cam[:, _I["r_ear"]])
    side = (ear_axis * _unit(to_cam)).sum(1)   # > 0: left ear toward the camera
    p[side < -0.7, _I["l_ear"]] += 0.6
    p[side > 0.7, _I["r_ear"]] += 0.6
    # dropped joints (17 chains) and wrists pulled toward the elbow (2 chains, a common network error)
    chains = _bursts(rng, np.concatenate([p, np.full((T, 2), 0.06 * k)], 1),
                     run_frames=np.r_[np.full(17, max(1.0, 0.2 * fps)), np.full(2, max(1.0, 0.3 * fps))])
    dropped = chains[:, :17]
    for c, s in enumerate(("l", "r")):
        w, el = _I[f"{s}_wrist"], _I[f"{s}_elbow"]
        pull = chains[:, 17 + c]
        lam = rng.uniform(0.3, 0.8)
        out[pull, w] = out[pull, el] + lam * (out[pull, w] - out[pull, el])
    # short left/right swaps
    n_swaps = rng.poisson(0.008 * T * level * (1 + difficulty))
    for _ in range(n_swaps):
        t0 = rng.integers(0, T)
        t1 = min(T, t0 + int(rng.integers(1, max(2, int(0.3 * fps)))))
        if rng.random() < 0.25:
            pairs = _MIRROR_PAIRS
        else:
            names = _SWAPS[rng.integers(0, len(_SWAPS))]
            pairs = [(_I["l_" + nm], _I["r_" + nm]) for nm in names]
        for a, b in pairs:
            out[t0:t1, [a, b]] = out[t0:t1, [b, a]]
    score = np.clip(_SCORE[None] + rng.normal(0, 0.1, (T, 17)) - 0.12 * small - 0.04 * k, 0.15, 0.95)
    score = np.where(dropped | ~inside, 0.0, score)
    kp = np.concatenate([out, score[..., None]], -1).astype(np.float32)
    kp[score <= 0, :2] = np.nan
    return kp


# --------------------------------------------------------------------------------------------
# Public API

def _rng(seed: int, *keys) -> np.random.Generator:
    ints = [int(seed) & 0xFFFFFFFF] + [zlib.crc32(k.encode()) if isinstance(k, str) else int(k) for k in keys]
    return np.random.default_rng(ints)


@dataclass(frozen=True)
class _Subject:
    id: str
    body: Body
    right_handed: bool
    speed: float


def _subject(seed: int, k: int) -> _Subject:
    rng = _rng(seed, "subject", k)
    body = sample_body(rng)
    return _Subject(id=f"synth-{k:03d}", body=body, right_handed=bool(rng.random() < 0.8),
                    speed=float(rng.uniform(0.85, 1.15)))


def _to_joint_set(kp: np.ndarray, joint_set: str) -> np.ndarray:
    if joint_set == "coco17":
        return kp
    if joint_set == "openpose18":
        op = get_joint_set("openpose18")
        out = np.empty((len(kp), 18, 3), np.float32)
        for i, name in enumerate(op.joints):
            if name == "neck":
                a, b = kp[:, _I["l_shoulder"]], kp[:, _I["r_shoulder"]]
                out[:, i, :2] = (a[:, :2] + b[:, :2]) / 2
                out[:, i, 2] = np.minimum(a[:, 2], b[:, 2])
            else:
                out[:, i] = kp[:, _I[name]]
        out[out[..., 2] <= 0, :2] = np.nan
        out[out[..., 2] <= 0, 2] = 0
        return out
    raise ValueError(f"synthetic joint_set must be 'coco17' or 'openpose18', got {joint_set!r}")


def _render(params, body, view, rng, fps, noise: float, difficulty: float) -> np.ndarray:
    j3 = body_joints_3d(params, body)
    cam = _to_camera(j3, view)
    uv, inside = _project(cam, view)
    if noise <= 0:
        kp = np.concatenate([uv, np.where(inside, 0.9, 0.0)[..., None]], -1).astype(np.float32)
        kp[~inside, :2] = np.nan
        return kp
    return _network_noise(rng, uv, inside, cam, fps, noise, difficulty)


def _keep_in_view(params: np.ndarray, view: _View, min_distance: float = 0.6) -> None:
    """Walking moves the root: push the person back so they never come closer than ``min_distance``."""
    c, s = math.cos(view.yaw), math.sin(view.yaw)
    z = -s * params[:, _RX] + c * params[:, _RZ]
    closest = view.distance - z.max()
    if closest < min_distance:
        view.distance += min_distance - closest


def _clip_ctx(seed: int, action: str, i: int, fps: float, n_subjects: int):
    rng = _rng(seed, "clip", action, i)
    subj = _subject(seed, int(rng.integers(0, n_subjects)))
    hand = "r" if (rng.random() < (0.8 if subj.right_handed else 0.2)) else "l"
    ctx = _Ctx(rng=rng, fps=fps, body=subj.body, speed=subj.speed * float(rng.uniform(0.75, 1.35)),
               amp=float(rng.uniform(0.7, 1.3)), hand=hand)
    return rng, subj, ctx


def generate_clips(per_class: int, seed: int = 0, labels=None, *, fps: float = 15.0,
                   joint_set: str = "coco17", width: int = 320, height: int = 240,
                   fisheye: float = 0.0, noise: float = 1.0, distance: tuple[float, float] = (0.5, 3.0),
                   yaw_deg: float = 45.0, subjects: int = 24) -> list[SkeletonSequence]:
    """``per_class`` trimmed clips of each label, one track (id 0) and one segment covering it.

    labels: default :data:`ALL_LABELS` (the five gestures, ``neutral`` and the four
    ``other:...`` distractors); distractors may be named with or without the ``other:`` prefix.
    fisheye: probability that a clip is seen through an equidistant fish-eye lens (110-150 deg).
    noise: scale of the pose-network noise (0 = exact projected joints, still cut at the image
    border). subjects: size of the pool of synthetic bodies the clips are drawn from.
    Returned in label order, then clip index.
    """
    if per_class < 0:
        raise ValueError("per_class must be >= 0")
    labels = list(ALL_LABELS if labels is None else labels)
    actions = [_action_of(lb) for lb in labels]
    _to_joint_set(np.zeros((0, 17, 3), np.float32), joint_set)  # validate early
    out = []
    for action in actions:
        for i in range(per_class):
            rng, subj, ctx = _clip_ctx(seed, action, i, fps, subjects)
            params = _ACTIONS[action](ctx)
            view = _sample_view(rng, subj.body, width, height, fisheye, distance, yaw_deg)
            if action == "walking":
                params[:, _RX] -= params[:, _RX].mean()
                params[:, _RZ] -= params[:, _RZ].mean()
                _keep_in_view(params, view)
            difficulty = float(rng.uniform(0.6, 1.6))
            kp = _to_joint_set(_render(params, subj.body, view, rng, fps, noise, difficulty), joint_set)
            label = _label_of(action)
            kind = "gesture" if action in GESTURES else ("neutral" if action == NEUTRAL else "distractor")
            meta = {"source": "synthetic", "subject": subj.id, "action": action, "kind": kind,
                    "style": ctx.style, "hand": ("right" if ctx.hand == "r" else "left")
                    if action in _ONE_HANDED else "both",
                    "distance_m": round(view.distance, 2), "yaw_deg": round(math.degrees(view.yaw), 1),
                    "fisheye": view.fisheye, "seed": int(seed), "index": i}
            out.append(SkeletonSequence(joint_set=joint_set, space="image", fps=float(fps), width=width,
                                        height=height, tracks=[Track(0, 0, kp)],
                                        segments=[Segment(0, label, 0, len(kp))], meta=meta))
    return out


def generate_streams(n: int, seed: int = 0, labels=None, *, gestures_per_stream: tuple[int, int] = (4, 8),
                     distractors: float = 0.4, fps: float = 15.0, joint_set: str = "coco17",
                     width: int = 320, height: int = 240, fisheye: float = 0.0, noise: float = 1.0,
                     distance: tuple[float, float] = (0.8, 3.0), yaw_deg: float = 45.0,
                     subjects: int = 24, label_negatives: bool = True) -> list[SkeletonSequence]:
    """``n`` continuous streams, one person (track 0) each, one camera set-up per stream.

    Each stream starts with neutral standing, then performs ``gestures_per_stream`` gestures drawn
    from ``labels`` (default :data:`GESTURES`), separated by neutral standing or (with probability
    ``distractors``) a distractor action. Consecutive actions blend over 0.3-0.7 s transitions,
    which are left unlabelled. Segments: one per gesture; with ``label_negatives`` also one per
    neutral (``"neutral"``) and distractor (``"other:..."``) part.
    """
    labels = list(GESTURES if labels is None else labels)
    actions = [_action_of(lb) for lb in labels]
    _to_joint_set(np.zeros((0, 17, 3), np.float32), joint_set)
    out = []
    for k in range(n):
        rng = _rng(seed, "stream", k)
        subj = _subject(seed, int(rng.integers(0, subjects)))
        lo, hi = gestures_per_stream
        count = int(rng.integers(lo, hi + 1))
        plan = [NEUTRAL]
        for g in range(count):
            plan.append(actions[int(rng.integers(0, len(actions)))])
            plan.append(str(rng.choice(DISTRACTORS)) if rng.random() < distractors else NEUTRAL)
        parts, spans, frame = [], [], 0
        offset = np.zeros(2)
        prev = None
        for action in plan:
            hand = "r" if (rng.random() < (0.8 if subj.right_handed else 0.2)) else "l"
            ctx = _Ctx(rng=rng, fps=fps, body=subj.body, speed=subj.speed * float(rng.uniform(0.75, 1.35)),
                       amp=float(rng.uniform(0.7, 1.3)), hand=hand)
            if action == "walking":   # walk back toward the middle of the view
                side = -np.sign(offset[0]) if abs(offset[0]) > 0.3 else rng.choice([-1, 1])
                ctx.angle = float(side * rng.uniform(0.6, 1.9))
            p = _ACTIONS[action](ctx)
            p[:, _RX] += offset[0]
            p[:, _RZ] += offset[1]
            if prev is not None:
                m = max(2, int(round(rng.uniform(0.3, 0.7) * fps)))
                w = _smoothstep(np.linspace(0, 1, m + 2)[1:-1])[:, None]
                trans = prev[-1] * (1 - w) + p[0] * w
                parts.append(trans)
                frame += m
            parts.append(p)
            spans.append((action, frame, frame + len(p)))
            frame += len(p)
            offset = p[-1, [_RX, _RZ]].copy()
            prev = p
        params = np.concatenate(parts)
        view = _sample_view(rng, subj.body, width, height, fisheye, distance, yaw_deg)
        _keep_in_view(params, view)
        kp = _to_joint_set(_render(params, subj.body, view, rng, fps, noise, float(rng.uniform(0.6, 1.6))),
                           joint_set)
        segs = [Segment(0, _label_of(a), s, e) for a, s, e in spans
                if label_negatives or not is_negative(_label_of(a))]
        meta = {"source": "synthetic", "subject": subj.id, "stream": k, "seed": int(seed),
                "distance_m": round(view.distance, 2), "yaw_deg": round(math.degrees(view.yaw), 1),
                "fisheye": view.fisheye}
        out.append(SkeletonSequence(joint_set=joint_set, space="image", fps=float(fps), width=width,
                                    height=height, tracks=[Track(0, 0, kp)], segments=segs, meta=meta))
    return out
