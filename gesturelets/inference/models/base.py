"""What every pose model plugin shares: the session, the three stages, and the call."""
from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from gesturelets.inference.geometry import Letterbox, check_frame
from gesturelets.inference.types import Person

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


def user_weights_dir() -> Path:
    """Where pose weights that cannot ship (a user builds them) live by default:
    ``pose-models/`` in the data folder (``GESTURE_DATA_DIR``, else ``$XDG_DATA_HOME/gesturelets``,
    else ``~/.local/share/gesturelets``), the service's data folder."""
    data = os.environ.get("GESTURE_DATA_DIR")
    if not data:
        data = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share") / "gesturelets"
    return Path(data).expanduser() / "pose-models"


class PoseWeightsError(ValueError):
    """A pose model's weights file is missing or is not what the plugin runs (the message says
    which, and how to get the right one)."""


class BasePoseConfig(BaseModel):
    """Fields every pose model config has."""

    model_config = ConfigDict(extra="forbid")

    #: processing size (long side, short side): frames are fitted into this box turned like the
    #: frame (aspect kept; a portrait frame gets it portrait), then padded. "240x320" reads as 320x240.
    size: tuple[int, int] = (320, 240)
    #: people scoring below this are dropped
    person_threshold: float = Field(default=0.2, ge=0.0, le=1.0)
    #: joints scoring below this are reported missing (NaN, score 0)
    keypoint_threshold: float = Field(default=0.1, ge=0.0, le=1.0)
    #: an .onnx file to use instead of the shipped weights
    weights: str | None = None

    #: The thresholds that only drop what the network found (a person below ``person_threshold``,
    #: a joint below ``keypoint_threshold``), with the values COCO's protocol evaluates them at:
    #: everything kept, each joint with its score, since AP ranks people by score and OKS needs
    #: every joint's guess. The live output is the protocol's with the live values applied
    #: (:func:`apply_thresholds`). Thresholds not named here shape what is found.
    protocol: ClassVar[dict[str, float]] = {"person_threshold": 0.0, "keypoint_threshold": 0.0}

    @field_validator("size", mode="before")
    @classmethod
    def _parse_size(cls, v: Any) -> Any:
        if isinstance(v, str):
            return parse_size(v)
        return v

    @field_validator("size")
    @classmethod
    def _check_size(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] < 16 or v[1] < 16 or v[0] > 4096 or v[1] > 4096:
            raise ValueError(f"processing size {v[0]}x{v[1]} out of range (16..4096 per side)")
        return max(v), min(v)


def parse_size(text: str) -> tuple[int, int]:
    """``"320x240"`` -> (320, 240)."""
    try:
        w, h = str(text).lower().replace("*", "x").split("x")
        return int(w), int(h)
    except ValueError:
        raise ValueError(f"size must look like 320x240, got {text!r}") from None


class PoseModel:
    """A pose network plus its pre- and post-processing.

    ``model(frame_bgr) -> list[Person]`` with keypoints in original-frame pixels. The stages are
    public so a benchmark can time them: ``preprocess(frame) -> (tensor, letterbox)``,
    ``infer(tensor) -> raw outputs``, ``postprocess(raw, letterbox) -> list[Person]``.
    """

    name: ClassVar[str] = ""
    joint_set: ClassVar[str] = ""
    weights_file: ClassVar[str] = ""

    def __init__(self, config: BasePoseConfig, execution=None):
        from gesturelets.inference.sessions import create_session

        self.config = config
        path = Path(config.weights) if config.weights else WEIGHTS_DIR / self.weights_file
        self.weights_path = path
        self.session = create_session(path, execution)
        self.input_name = self.session.get_inputs()[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]
        self._configure()

    def _configure(self) -> None:
        """Derive whatever the plugin precomputes from ``self.config`` (after a config change)."""

    def with_overrides(self, **overrides: Any) -> "PoseModel":
        """This model with some config fields changed (validated), sharing its network session."""
        clone = copy.copy(self)
        clone.config = type(self.config).model_validate({**self.config.model_dump(), **overrides})
        clone._configure()
        return clone

    def protocol_model(self) -> "PoseModel":
        """This model as COCO's protocol evaluates it (see ``BasePoseConfig.protocol``)."""
        return self.with_overrides(**self.config.protocol)

    def live_thresholds(self) -> dict[str, float]:
        """This model's values of the thresholds its protocol output is filtered by live."""
        return {k: getattr(self.config, k) for k in self.config.protocol}

    @property
    def size(self) -> tuple[int, int]:
        return tuple(self.config.size)

    def preprocess(self, frame: np.ndarray) -> tuple[np.ndarray, Letterbox]:  # pragma: no cover - abstract
        raise NotImplementedError

    def infer(self, tensor: np.ndarray) -> list[np.ndarray]:
        return self.session.run(self.output_names, {self.input_name: tensor})

    def postprocess(self, outputs: list[np.ndarray], lb: Letterbox) -> list[Person]:  # pragma: no cover
        raise NotImplementedError

    def warm_up(self) -> None:
        """Run a blank frame in each orientation the network may see. The first run of an input
        shape plans its memory, and on a GPU provider builds kernels or a TensorRT engine for it
        (seconds): a network with a free input size sees a portrait frame as a new shape."""
        w, h = self.size
        self(np.zeros((h, w, 3), dtype=np.uint8))
        spatial = self.session.get_inputs()[0].shape[1:]
        if any(not isinstance(d, int) for d in spatial):
            self(np.zeros((w, h, 3), dtype=np.uint8))

    def __call__(self, frame: np.ndarray) -> list[Person]:
        frame = check_frame(frame)
        tensor, lb = self.preprocess(frame)
        return self.postprocess(self.infer(tensor), lb)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} {self.size[0]}x{self.size[1]}>"


def apply_thresholds(people: list[Person], person_threshold: float | None = None,
                     keypoint_threshold: float | None = None) -> list[Person]:
    """People scoring below ``person_threshold`` dropped; joints scoring below ``keypoint_threshold``
    made missing (NaN, score 0), the box kept. None leaves that part as it is."""
    out = []
    for p in people:
        if person_threshold is not None and p.score < person_threshold:
            continue
        if keypoint_threshold is not None:
            kp = np.array(p.keypoints, dtype=np.float32, copy=True)
            low = ~(kp[:, 2] >= keypoint_threshold)
            if low.any():
                kp[low, :2] = np.nan
                kp[low, 2] = 0.0
                p = Person(keypoints=kp, box=p.box, score=p.score)
        out.append(p)
    return out


def person_from_keypoints(kp: np.ndarray, score: float, box: tuple[float, float, float, float] | None = None) -> Person:
    """Build a Person from (J, 3) x, y, score with missing joints already NaN; box from joints if not given."""
    kp = np.asarray(kp, dtype=np.float32)
    if box is None:
        ok = np.isfinite(kp[:, 0])
        if ok.any():
            xs, ys = kp[ok, 0], kp[ok, 1]
            box = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
        else:
            box = (float("nan"),) * 4
    return Person(keypoints=kp, box=tuple(float(b) for b in box), score=float(score))
