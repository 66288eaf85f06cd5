"""OpenPose mobilenet_thin (tf-pose-estimation; Apache-2.0): the paper-faithful bottom-up model.

Input float32 ``[1, H, W, 3]`` raw BGR 0..255 (any size; multiples of 16 here); output
``[1, H/8, W/8, 57]``: 19 heatmaps (OpenPose-18 parts + background) then 38 PAF channels,
grouped into people by :mod:`.paf`.
"""
from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from gesturelets.inference.geometry import Letterbox, plan_letterbox
from gesturelets.inference.types import Person
from gesturelets.inference.models import paf as _paf
from gesturelets.inference.models.base import BasePoseConfig, PoseModel, person_from_keypoints

MULTIPLE = 16
STRIDE = 8


class OpenPoseConfig(BasePoseConfig):
    name: Literal["openpose"] = "openpose"
    #: a person's (sum of part and limb scores) / parts must reach this (tf-pose: 0.4)
    person_threshold: float = Field(default=0.4, ge=0.0)
    #: heatmap peak threshold (tf-pose: 0.05)
    keypoint_threshold: float = Field(default=0.05, ge=0.0, le=1.0)
    min_parts: int = Field(default=4, ge=2, le=18)
    upsample: int = Field(default=4, ge=1, le=8)
    smooth_sigma: float = Field(default=3.0, ge=0.0)
    #: sub-pixel peak positions
    refine: bool = True

    #: a person's score only filters; the peak threshold decides which parts exist (a missing
    #: part has no position to write), so COCO's protocol keeps it
    protocol: ClassVar[dict[str, float]] = {"person_threshold": 0.0}

    def paf_params(self) -> _paf.PafParams:
        return _paf.PafParams(heat_threshold=self.keypoint_threshold, min_parts=self.min_parts,
                              min_score=self.person_threshold, upsample=self.upsample,
                              smooth_sigma=self.smooth_sigma, refine=self.refine)


def preprocess(frame_bgr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, Letterbox]:
    """BGR frame -> float32 BGR tensor ``[1, H, W, 3]`` (multiples of 16) and its mapping."""
    h, w = frame_bgr.shape[:2]
    lb = plan_letterbox(w, h, size, MULTIPLE)
    return lb.apply(frame_bgr)[None].astype(np.float32), lb


def postprocess(output: np.ndarray, lb: Letterbox, params: _paf.PafParams = _paf.PafParams()) -> list[Person]:
    """``[1, h, w, 57]`` -> people in original pixels (OpenPose-18 order), best first."""
    out = output[0]
    peaks, people = _paf.group(out[..., :19], out[..., 19:57], params)
    if not people:
        return []
    # upsampled-grid index -> tensor continuous pixels (a network cell i covers [8i, 8i + 8))
    cell = STRIDE / max(1, params.upsample)
    xy = lb.to_original((peaks[:, :2] + 0.5) * cell)
    result = []
    for parts, score in people:
        kp = np.full((_paf.NUM_PARTS, 3), np.nan, dtype=np.float32)
        kp[:, 2] = 0.0
        have = parts >= 0
        kp[have, :2] = xy[parts[have]]
        kp[have, 2] = peaks[parts[have], 2]
        result.append(person_from_keypoints(kp, score))
    return result


class OpenPose(PoseModel):
    name = "openpose"
    joint_set = "openpose18"
    weights_file = "openpose_mobilenet_thin.onnx"
    config: OpenPoseConfig

    def _configure(self):
        self._params = self.config.paf_params()

    def preprocess(self, frame):
        return preprocess(frame, self.size)

    def postprocess(self, outputs, lb):
        return postprocess(outputs[0], lb, self._params)
