"""Pose model plugins behind one interface.

Each plugin is a module with a pydantic config (discriminated by ``name``) and a
:class:`~.base.PoseModel` subclass; ``MODELS`` maps names to them. Choose one by name or config::

    model = load_pose_model("movenet")                       # default config
    model = load_pose_model({"name": "openpose", "size": "432x368"})
    people = model(frame_bgr)                                # list[Person], original pixels

``yolo-pose`` runs a file the user builds (its weights are AGPL-3.0 and do not ship; see
:mod:`.yolo`); loading it without one raises :class:`PoseWeightsError` saying how to build it.
"""
from __future__ import annotations

from typing import Annotated, Any, Union

from pydantic import Field, TypeAdapter

from gesturelets.inference.models.base import BasePoseConfig, PoseModel, PoseWeightsError, parse_size
from gesturelets.inference.models.movenet import MoveNet, MoveNetConfig
from gesturelets.inference.models.openpose import OpenPose, OpenPoseConfig
from gesturelets.inference.models.yolo import YoloPose, YoloPoseConfig

__all__ = [
    "PoseModel",
    "PoseModelConfig",
    "MoveNetConfig",
    "OpenPoseConfig",
    "YoloPoseConfig",
    "PoseWeightsError",
    "POSE_MODEL_NAMES",
    "DEFAULT_POSE_MODEL",
    "MODELS",
    "UnknownPoseModelError",
    "load_pose_model",
    "pose_joint_set",
    "pose_model_config",
    "parse_size",
]

#: name -> (config class, model class); the first is the default
MODELS: dict[str, tuple[type[BasePoseConfig], type[PoseModel]]] = {
    "movenet": (MoveNetConfig, MoveNet),
    "openpose": (OpenPoseConfig, OpenPose),
    "yolo-pose": (YoloPoseConfig, YoloPose),
}
POSE_MODEL_NAMES: tuple[str, ...] = tuple(MODELS)
DEFAULT_POSE_MODEL = "movenet"

PoseModelConfig = Annotated[Union[MoveNetConfig, OpenPoseConfig, YoloPoseConfig], Field(discriminator="name")]
_ADAPTER: TypeAdapter = TypeAdapter(PoseModelConfig)


class UnknownPoseModelError(ValueError):
    """A pose model name that no plugin provides."""


def _check_name(name: Any) -> str:
    if name not in MODELS:
        raise UnknownPoseModelError(f"unknown pose model {name!r}; known models: {', '.join(POSE_MODEL_NAMES)}")
    return name


def pose_model_config(config_or_name: Any = None, **overrides: Any) -> BasePoseConfig:
    """A validated config from a name, a dict, or a config (``overrides`` replace fields)."""
    if config_or_name is None:
        config_or_name = DEFAULT_POSE_MODEL
    if isinstance(config_or_name, str):
        data: dict[str, Any] = {"name": _check_name(config_or_name)}
    elif isinstance(config_or_name, BasePoseConfig):
        data = config_or_name.model_dump()
    elif isinstance(config_or_name, dict):
        data = dict(config_or_name)
        data.setdefault("name", DEFAULT_POSE_MODEL)
        _check_name(data["name"])
    else:
        raise TypeError(f"expected a model name, dict or config, got {type(config_or_name).__name__}")
    data.update({k: v for k, v in overrides.items() if v is not None})
    return _ADAPTER.validate_python(data)


def pose_joint_set(name: str) -> str:
    """The joint set a pose model gives, by name, without loading it."""
    return MODELS[_check_name(name)][1].joint_set


def load_pose_model(config_or_name: Any = None, execution=None, **overrides: Any) -> PoseModel:
    """Load a pose model (an onnxruntime session on its weights) from a name, dict or config."""
    config = pose_model_config(config_or_name, **overrides)
    return MODELS[config.name][1](config, execution)
