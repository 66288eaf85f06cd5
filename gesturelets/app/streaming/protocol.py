"""The streaming protocol's messages (``openapi/websocket.md``): what a client sends (``hello`` /
``config``, ``frame`` headers, ``skeletons``), the close codes, and keypoints as JSON."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

if TYPE_CHECKING:
    from gesturelets.inference.types import Person

#: close codes (application range 4000-4999 plus the standard ones)
CLOSE_UNAUTHORIZED = 4401  # missing or wrong token
CLOSE_FORBIDDEN = 4403  # a token-less server reached off loopback
CLOSE_NOT_FOUND = 4404
CLOSE_TOO_MANY = 4429  # too many wrong tokens from this address: wait
CLOSE_GOING_AWAY = 1001


class _Message(BaseModel):
    model_config = ConfigDict(extra="allow")


class GestureSettings(BaseModel):
    """Which events a stream or a server-side source reports (``hello`` / ``config``, ``POST /api/sources``)."""

    gestures: list[str] | None = Field(default=None, description="gestures of interest (default: all)")
    min_probability: float | None = Field(default=None, ge=0.0, le=1.0,
                                          description="events below are not sent (default: the model's own, "
                                                      "its live_defaults)")
    min_probabilities: dict[str, float] | None = Field(
        default=None, description="a gesture's own minimum probability, over min_probability (default: the "
                                  "model's own)")
    refractory_s: float | None = Field(default=None, ge=0.0, le=3600.0,
                                       description="no second event of one gesture for one person within this "
                                                   "many seconds (0: off; default: the model's own)")

    @field_validator("min_probabilities")
    @classmethod
    def _probabilities(cls, v: dict[str, float] | None) -> dict[str, float] | None:
        for label, p in (v or {}).items():
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"min_probabilities[{label!r}]: {p} is not between 0 and 1")
        return v


class HelloMessage(_Message, GestureSettings):
    """``{"type": "hello"}`` (or ``"config"``, also mid-stream): what this stream wants."""

    type: Literal["hello", "config"] = "hello"
    model: str | None = Field(default=None, description="gesture model id; absent or 'active' = follow the "
                                                        "active model (switches at the next frame)")
    pose_model: str | None = Field(default=None, description="pose model name (default: the server's)")


class FrameHeader(_Message):
    """``{"type": "frame"}``: header of the binary JPEG/PNG message that follows it."""

    type: Literal["frame"]
    frame_id: int | str | None = None
    timestamp: float | None = None


#: joints a skeletons message's person may have (the largest joint set, NTU's, has 25)
MAX_JOINTS = 64


class SkeletonPerson(_Message):
    keypoints: list[list[float | None] | None] = Field(max_length=MAX_JOINTS)
    box: list[float] | None = Field(default=None, max_length=4)
    score: float | None = None


class SkeletonsMessage(_Message):
    """``{"type": "skeletons"}``: a frame of poses from the tablet's own pose model."""

    type: Literal["skeletons"]
    frame_id: int | str | None = None
    timestamp: float | None = None
    joint_set: str = "coco17"
    width: int | None = Field(default=None, gt=0)
    height: int | None = Field(default=None, gt=0)
    people: list[SkeletonPerson] = Field(default_factory=list)

    @field_validator("joint_set")
    @classmethod
    def _known_joint_set(cls, v: str) -> str:
        from gesturelets.skeletons.joints import get_joint_set
        get_joint_set(v)  # UnknownJointSetError (a ValueError) names the known sets
        return v


def validation_message(e: ValidationError, what: str) -> str:
    parts = []
    for err in e.errors()[:3]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or what
        parts.append(f"{loc}: {err.get('msg')}")
    return f"invalid {what} message: " + "; ".join(parts)


def _round(v: float, nd: int) -> float | None:
    v = float(v)
    return None if not math.isfinite(v) else round(v, nd)


def keypoints_to_json(kp: np.ndarray, sx: float = 1.0, sy: float = 1.0) -> list:
    """(J, 3) keypoints -> ``[[x, y, score], ...]`` with ``null`` for a joint not seen."""
    out: list = []
    for x, y, s in np.asarray(kp, dtype=np.float64)[:, :3]:
        if not (math.isfinite(x) and math.isfinite(y)) or s <= 0:
            out.append(None)
        else:
            out.append([round(x * sx, 1), round(y * sy, 1), round(float(s), 3)])
    return out


def keypoints_from_json(rows: list, joints: int) -> np.ndarray:
    kp = np.full((joints, 3), np.nan, dtype=np.float32)
    kp[:, 2] = 0.0
    if len(rows) != joints:
        raise ValueError(f"a person has {len(rows)} keypoints, the joint set has {joints}")
    for j, row in enumerate(rows):
        if row is None or len(row) < 2 or row[0] is None or row[1] is None:
            continue
        score = 1.0 if len(row) < 3 or row[2] is None else float(row[2])
        if score <= 0:
            continue
        kp[j] = (float(row[0]), float(row[1]), score)
    return kp


def person_to_json(track: int, person: Person, sx: float = 1.0, sy: float = 1.0) -> dict:
    """One tracked person of a ``result`` message, in original pixels (``sx``, ``sy``: original
    pixels per processed pixel)."""
    box = person.box
    return {"track": int(track),
            "keypoints": keypoints_to_json(person.keypoints, sx, sy),
            "box": [_round(box[0] * sx, 1), _round(box[1] * sy, 1), _round(box[2] * sx, 1), _round(box[3] * sy, 1)],
            "score": _round(person.score, 3)}
