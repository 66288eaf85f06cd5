"""Joint sets: names, bones, and the mapping of every set onto the canonical set.

This is the one place that knows joint orders. Everything else (pose models, loaders, the
recogniser, the dashboard's drawing) asks this module. Importing it pulls in numpy only.

A pose sequence is a float32 array ``(T, J, C)``: image space ``C = 3`` (x, y, score), camera space
``C = 4`` (x, y, z, score). A missing joint has score 0 and NaN coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

__all__ = [
    "JointSet",
    "UnknownJointSetError",
    "JOINT_SETS",
    "CANONICAL",
    "get_joint_set",
    "to_canonical",
    "mirror",
    "mark_missing",
    "joint_order",
]


class UnknownJointSetError(ValueError):
    """Raised for a joint-set name that is not defined here."""


@dataclass(frozen=True)
class JointSet:
    """A named joint order with its bones and how each canonical joint is made from it.

    ``canonical_sources[i]`` lists the joint indices of this set whose mean is canonical joint
    ``i`` (one index for a joint the set has, several for a derived joint such as a neck made
    from the two shoulders).
    """

    name: str
    joints: tuple[str, ...]
    bones: tuple[tuple[int, int], ...]
    canonical_sources: tuple[tuple[int, ...], ...] = field(default=())

    @property
    def size(self) -> int:
        return len(self.joints)

    def index(self, joint: str) -> int:
        try:
            return self.joints.index(joint)
        except ValueError:
            raise KeyError(f"joint set {self.name!r} has no joint {joint!r}") from None

    @property
    def mirror_permutation(self) -> np.ndarray:
        """Index array that swaps every left joint with its right twin (for mirroring)."""
        perm = np.arange(self.size)
        for i, name in enumerate(self.joints):
            for a, b in (("l_", "r_"), ("r_", "l_")):
                if name.startswith(a):
                    twin = b + name[len(a):]
                    if twin in self.joints:
                        perm[i] = self.joints.index(twin)
        return perm

    def to_dict(self) -> dict:
        return {"name": self.name, "joints": list(self.joints), "bones": [list(b) for b in self.bones]}


def _bones(joints: tuple[str, ...], pairs: list[tuple[str, str]]) -> tuple[tuple[int, int], ...]:
    return tuple((joints.index(a), joints.index(b)) for a, b in pairs)


def _sources(joints: tuple[str, ...], spec: dict[str, tuple[str, ...]]) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(joints.index(j) for j in spec[c]) for c in _CANONICAL_JOINTS)


_CANONICAL_JOINTS = (
    "head", "neck",
    "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
    "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle",
    "hip_centre",
)
_LIMBS = [
    ("l_shoulder", "l_elbow"), ("l_elbow", "l_wrist"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_wrist"),
    ("l_hip", "l_knee"), ("l_knee", "l_ankle"), ("r_hip", "r_knee"), ("r_knee", "r_ankle"),
]
# Canonical joints every set has under the same name.
_SAME = {c: (c,) for c in _CANONICAL_JOINTS if c not in ("head", "neck", "hip_centre")}

CANONICAL = JointSet(
    name="canonical",
    joints=_CANONICAL_JOINTS,
    bones=_bones(_CANONICAL_JOINTS, [("head", "neck"), ("neck", "l_shoulder"), ("neck", "r_shoulder"),
                                     ("neck", "hip_centre"), ("hip_centre", "l_hip"), ("hip_centre", "r_hip"),
                                     *_LIMBS]),
    canonical_sources=tuple((i,) for i in range(len(_CANONICAL_JOINTS))),
)

_COCO17 = (
    "nose", "l_eye", "r_eye", "l_ear", "r_ear",
    "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
    "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle",
)
COCO17 = JointSet(
    name="coco17",
    joints=_COCO17,
    bones=_bones(_COCO17, [("nose", "l_eye"), ("nose", "r_eye"), ("l_eye", "l_ear"), ("r_eye", "r_ear"),
                           ("l_shoulder", "r_shoulder"), ("l_shoulder", "l_hip"), ("r_shoulder", "r_hip"),
                           ("l_hip", "r_hip"), *_LIMBS]),
    canonical_sources=_sources(_COCO17, {**_SAME, "head": ("nose",), "neck": ("l_shoulder", "r_shoulder"),
                                         "hip_centre": ("l_hip", "r_hip")}),
)

# OpenPose's COCO-18 order (tf-pose, the paper's network): COCO-17 plus a neck, reordered.
_OPENPOSE18 = (
    "nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist",
    "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear",
)
OPENPOSE18 = JointSet(
    name="openpose18",
    joints=_OPENPOSE18,
    bones=_bones(_OPENPOSE18, [("neck", "r_shoulder"), ("neck", "l_shoulder"), ("neck", "r_hip"), ("neck", "l_hip"),
                               ("neck", "nose"), ("nose", "r_eye"), ("r_eye", "r_ear"), ("nose", "l_eye"),
                               ("l_eye", "l_ear"), *_LIMBS]),
    canonical_sources=_sources(_OPENPOSE18, {**_SAME, "head": ("nose",), "neck": ("neck",),
                                             "hip_centre": ("l_hip", "r_hip")}),
)

# Kinect v2 order, as NTU RGB+D and PKU-MMD store it.
_NTU25 = (
    "spine_base", "spine_mid", "neck", "head",
    "l_shoulder", "l_elbow", "l_wrist", "l_hand", "r_shoulder", "r_elbow", "r_wrist", "r_hand",
    "l_hip", "l_knee", "l_ankle", "l_foot", "r_hip", "r_knee", "r_ankle", "r_foot",
    "spine_shoulder", "l_hand_tip", "l_thumb", "r_hand_tip", "r_thumb",
)
NTU25 = JointSet(
    name="ntu25",
    joints=_NTU25,
    bones=_bones(_NTU25, [("spine_base", "spine_mid"), ("spine_mid", "spine_shoulder"), ("spine_shoulder", "neck"),
                          ("neck", "head"), ("spine_shoulder", "l_shoulder"), ("spine_shoulder", "r_shoulder"),
                          ("l_wrist", "l_hand"), ("l_hand", "l_hand_tip"), ("l_hand", "l_thumb"),
                          ("r_wrist", "r_hand"), ("r_hand", "r_hand_tip"), ("r_hand", "r_thumb"),
                          ("spine_base", "l_hip"), ("spine_base", "r_hip"), ("l_ankle", "l_foot"),
                          ("r_ankle", "r_foot"), *_LIMBS]),
    # Kinect's own "neck" sits high on the throat; the spine-shoulder joint is where the
    # mid-shoulder neck of the 2D sets lies.
    canonical_sources=_sources(_NTU25, {**_SAME, "head": ("head",), "neck": ("spine_shoulder",),
                                        "hip_centre": ("spine_base",)}),
)

# MSR Action3D order (Kinect v1 through the dataset's own numbering; 1-based in its docs).
_MSR20 = (
    "l_shoulder", "r_shoulder", "neck", "spine", "l_hip", "r_hip", "hip_centre",
    "l_elbow", "r_elbow", "l_wrist", "r_wrist", "l_hand", "r_hand",
    "l_knee", "r_knee", "l_ankle", "r_ankle", "l_foot", "r_foot", "head",
)
MSR20 = JointSet(
    name="msr20",
    joints=_MSR20,
    bones=_bones(_MSR20, [("head", "neck"), ("l_shoulder", "neck"), ("r_shoulder", "neck"), ("neck", "spine"),
                          ("spine", "hip_centre"), ("hip_centre", "l_hip"), ("hip_centre", "r_hip"),
                          ("l_wrist", "l_hand"), ("r_wrist", "r_hand"), ("l_ankle", "l_foot"),
                          ("r_ankle", "r_foot"), *_LIMBS]),
    canonical_sources=_sources(_MSR20, {**_SAME, "head": ("head",), "neck": ("neck",),
                                        "hip_centre": ("hip_centre",)}),
)

JOINT_SETS: dict[str, JointSet] = {s.name: s for s in (COCO17, OPENPOSE18, NTU25, MSR20, CANONICAL)}


def get_joint_set(name: str | JointSet) -> JointSet:
    if isinstance(name, JointSet):
        return name
    try:
        return JOINT_SETS[name]
    except (KeyError, TypeError):
        raise UnknownJointSetError(
            f"unknown joint set {name!r}; known joint sets: {', '.join(JOINT_SETS)}") from None


@lru_cache(maxsize=None)
def joint_order(src: str, dst: str) -> tuple[int, ...] | None:
    """Indices into ``src``'s joints that give ``dst``'s joint order, matched by name (openpose18 ->
    coco17), or None when ``src`` lacks one of ``dst``'s joints."""
    s, d = get_joint_set(src), get_joint_set(dst)
    if not all(j in s.joints for j in d.joints):
        return None
    return tuple(s.joints.index(j) for j in d.joints)


def _check_poses(poses: np.ndarray, joint_set: JointSet) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float32)
    if poses.ndim != 3 or poses.shape[2] not in (3, 4):
        raise ValueError(f"poses must have shape (T, J, 3) or (T, J, 4), got {poses.shape}")
    if poses.shape[1] != joint_set.size:
        raise ValueError(f"joint set {joint_set.name!r} has {joint_set.size} joints, poses have {poses.shape[1]}")
    return poses


def mark_missing(poses: np.ndarray, min_score: float = 0.0) -> np.ndarray:
    """Return a copy where every joint with score <= min_score (or any NaN coordinate) is missing."""
    poses = np.array(poses, dtype=np.float32, copy=True)
    missing = (poses[..., -1] <= min_score) | np.isnan(poses[..., :-1]).any(axis=-1)
    poses[missing, :-1] = np.nan
    poses[missing, -1] = 0.0
    return poses


def to_canonical(poses: np.ndarray, joint_set: str | JointSet) -> np.ndarray:
    """Map ``(T, J, C)`` poses of ``joint_set`` to ``(T, 15, C)`` canonical poses.

    A derived joint is the mean of its sources, missing where any source is missing, with the
    lowest source score.
    """
    js = get_joint_set(joint_set)
    poses = mark_missing(_check_poses(poses, js))
    out = np.empty((poses.shape[0], CANONICAL.size, poses.shape[2]), dtype=np.float32)
    for targets, sources in _canonical_groups(js):  # one gather a source count (a live stream maps every frame)
        picked = poses[:, sources]                   # (T, n, k, C)
        out[:, targets, :-1] = picked[..., :-1].mean(axis=2)  # NaN propagates: any missing source -> missing
        out[:, targets, -1] = picked[..., -1].min(axis=2)
    return mark_missing(out)


_CANONICAL_GROUPS: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}


def _canonical_groups(js: JointSet) -> list[tuple[np.ndarray, np.ndarray]]:
    """The canonical joints of ``js`` grouped by how many source joints each averages:
    ``[(canonical indices (n,), source indices (n, k))]``."""
    groups = _CANONICAL_GROUPS.get(js.name)
    if groups is None:
        by_count: dict[int, list[tuple[int, tuple[int, ...]]]] = {}
        for i, src in enumerate(js.canonical_sources):
            by_count.setdefault(len(src), []).append((i, tuple(src)))
        groups = [(np.array([i for i, _ in rows]), np.array([src for _, src in rows]))
                  for rows in by_count.values()]
        _CANONICAL_GROUPS[js.name] = groups
    return groups


def mirror(poses: np.ndarray, joint_set: str | JointSet, width: float | None = None) -> np.ndarray:
    """Mirror poses left-to-right: x is negated (or reflected in an image ``width``) and every
    left joint swaps with its right twin, so a right-hand wave becomes a left-hand wave."""
    js = get_joint_set(joint_set)
    poses = _check_poses(poses, js)[:, js.mirror_permutation].copy()
    poses[..., 0] = (width - poses[..., 0]) if width is not None else -poses[..., 0]
    return poses
