"""MoveNet MultiPose Lightning (Google; Apache-2.0): the default model.

Input int32 ``[1, H, W, 3]`` RGB 0..255 with H and W multiples of 32; output ``[1, 6, 56]``: six
person slots, each 17 x (y, x, score) normalised to the input tensor (COCO-17 order), then the box
(ymin, xmin, ymax, xmax) and the person score. A 320x240 frame is letterboxed into 320x256.
"""
from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from gesturelets.inference.geometry import Letterbox, plan_letterbox
from gesturelets.inference.types import Person
from gesturelets.inference.models.base import BasePoseConfig, PoseModel, apply_thresholds, person_from_keypoints

MULTIPLE = 32


class MoveNetConfig(BasePoseConfig):
    name: Literal["movenet"] = "movenet"


def preprocess(frame_bgr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, Letterbox]:
    """BGR frame -> int32 RGB tensor ``[1, H, W, 3]`` (padded to multiples of 32) and its mapping."""
    h, w = frame_bgr.shape[:2]
    lb = plan_letterbox(w, h, size, MULTIPLE)
    img = cv2.cvtColor(lb.apply(frame_bgr), cv2.COLOR_BGR2RGB)
    return img[None].astype(np.int32), lb


def decode(output: np.ndarray, lb: Letterbox) -> list[Person]:
    """``[1, 6, 56]`` -> all six slots as people in original pixels, best first, every joint with
    its coordinates and score."""
    slots = np.asarray(output, dtype=np.float64).reshape(-1, 56)
    slots = slots[np.argsort(-slots[:, 55], kind="stable")]
    kp = slots[:, :51].reshape(-1, 17, 3)
    xy = lb.to_original(np.stack([kp[..., 1] * lb.tensor_width, kp[..., 0] * lb.tensor_height], axis=-1))
    out = np.concatenate([xy, kp[..., 2:3]], axis=-1).astype(np.float32)
    corners = lb.to_original(np.stack([slots[:, [52, 51]] * (lb.tensor_width, lb.tensor_height),
                                       slots[:, [54, 53]] * (lb.tensor_width, lb.tensor_height)], axis=1))
    return [person_from_keypoints(out[i], slots[i, 55], tuple(corners[i].reshape(-1)))
            for i in range(len(slots))]


def postprocess(output: np.ndarray, lb: Letterbox, person_threshold: float = 0.2,
                keypoint_threshold: float = 0.1) -> list[Person]:
    """``[1, 6, 56]`` -> people (score >= threshold) in original pixels, best first; joints
    scoring below ``keypoint_threshold`` missing."""
    return apply_thresholds(decode(output, lb), person_threshold, keypoint_threshold)


class MoveNet(PoseModel):
    name = "movenet"
    joint_set = "coco17"
    weights_file = "movenet_multipose.onnx"
    config: MoveNetConfig

    def preprocess(self, frame):
        return preprocess(frame, self.size)

    def postprocess(self, outputs, lb):
        return postprocess(outputs[0], lb, self.config.person_threshold, self.config.keypoint_threshold)
