"""Fish-eye undistortion (OpenCV's fisheye / Kannala-Brandt model) before the pose network.

The calibration (``K`` 3x3, ``D`` 4 coefficients, measured at ``size``) comes from config, e.g.
the output of ``cv2.fisheye.calibrate``. :class:`Undistorter` computes the remap tables ONCE per
frame size (``cv2.fisheye.initUndistortRectifyMap``) and then costs one ``cv2.remap`` per frame.
Frames of another size than the calibration (a camera asked for 320x240 instead of 640x480, or a
source that shrinks early) reuse the calibration with ``K`` scaled to the frame; undistorting the
small frame is much cheaper than the big one.

``balance`` (0..1) trades the field of view kept: 0 crops to valid pixels only, 1 keeps every
source pixel (black corners). Keypoints found on an undistorted frame are in undistorted pixels;
:meth:`Undistorter.distort_points` maps them back onto the original fish-eye frame.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = ["FisheyeCalibration", "Undistorter", "load_calibration"]

log = logging.getLogger(__name__)


class FisheyeCalibration(BaseModel):
    """OpenCV fisheye intrinsics. ``K`` = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels of an image
    of ``size`` = (width, height); ``D`` = (k1, k2, k3, k4)."""

    model_config = ConfigDict(extra="forbid")

    K: list[list[float]] = Field(description="3x3 camera matrix at the calibration size")
    D: list[float] = Field(description="4 fisheye distortion coefficients k1..k4")
    size: tuple[int, int] = Field(description="(width, height) of the calibration images")
    balance: float = Field(0.0, ge=0.0, le=1.0, description="0 = crop to valid pixels, 1 = keep all")
    fov_scale: float = Field(1.0, gt=0.0, description="> 1 zooms out, < 1 zooms in")

    @field_validator("K")
    @classmethod
    def _check_k(cls, k):
        a = np.asarray(k, dtype=np.float64)
        if a.shape != (3, 3) or not np.isfinite(a).all():
            raise ValueError(f"K must be 3x3 finite numbers, got shape {a.shape}")
        if a[0, 0] <= 0 or a[1, 1] <= 0:
            raise ValueError("K: focal lengths fx = K[0][0] and fy = K[1][1] must be positive")
        return k

    @field_validator("D")
    @classmethod
    def _check_d(cls, d):
        if len(d) != 4 or not all(np.isfinite(d)):
            raise ValueError(f"D must be 4 finite coefficients (k1, k2, k3, k4), got {len(d)}")
        return d

    @model_validator(mode="after")
    def _check_size(self):
        if self.size[0] <= 0 or self.size[1] <= 0:
            raise ValueError(f"size must be positive (width, height), got {self.size}")
        return self

    @property
    def camera_matrix(self) -> np.ndarray:
        return np.asarray(self.K, dtype=np.float64)

    @property
    def coefficients(self) -> np.ndarray:
        return np.asarray(self.D, dtype=np.float64).reshape(4, 1)

    def scaled(self, width: int, height: int) -> np.ndarray:
        """K for frames of (width, height) instead of the calibration size."""
        sx, sy = width / self.size[0], height / self.size[1]
        k = self.camera_matrix.copy()
        k[0] *= sx
        k[1] *= sy
        return k


def load_calibration(source: "str | os.PathLike | dict | FisheyeCalibration") -> FisheyeCalibration:
    """A calibration from a JSON file path, a dict, or an existing object (ValueError with the cause)."""
    if isinstance(source, FisheyeCalibration):
        return source
    if isinstance(source, dict):
        return FisheyeCalibration(**source)
    path = Path(source)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such calibration file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON calibration file ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: bad fisheye calibration: expected a JSON object with K, D, size")
    try:
        return FisheyeCalibration(**doc)
    except ValidationError as e:  # pydantic's message spans lines; keep the first cause
        err = e.errors()[0]
        where = ".".join(str(x) for x in err.get("loc", ())) or "calibration"
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        raise ValueError(f"{path}: bad fisheye calibration: {where}: {msg}") from None


class Undistorter:
    """``undistorter(frame) -> frame`` of the same size, without the fish-eye distortion."""

    def __init__(self, calibration: FisheyeCalibration | dict | str | os.PathLike,
                 interpolation: int = cv2.INTER_LINEAR):
        self.calibration = load_calibration(calibration)
        self.interpolation = interpolation
        self._size: tuple[int, int] | None = None
        self.K = self.new_K = None
        self._maps = None

    def prepare(self, width: int, height: int) -> None:
        """Build the remap tables for frames of (width, height) (done once, on the first frame)."""
        if self._size == (width, height):
            return
        cal = self.calibration
        if abs(width / height - cal.size[0] / cal.size[1]) > 0.02:
            log.warning("fisheye: frames are %dx%d but the calibration is for %dx%d (another aspect "
                        "ratio); undistortion will be approximate", width, height, *cal.size)
        k = cal.scaled(width, height)
        d = cal.coefficients
        new_k = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            k, d, (width, height), np.eye(3), balance=cal.balance, fov_scale=cal.fov_scale)
        self._maps = cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), new_k, (width, height), cv2.CV_16SC2)
        self.K, self.new_K, self._size = k, new_k, (width, height)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        h, w = frame.shape[:2]
        self.prepare(w, h)
        return cv2.remap(frame, self._maps[0], self._maps[1], self.interpolation, borderMode=cv2.BORDER_CONSTANT)

    def undistort_points(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Fish-eye frame pixels (N, 2) -> undistorted frame pixels, for frames of ``size``."""
        self.prepare(*size)
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 2)
        out = cv2.fisheye.undistortPoints(p, self.K, self.calibration.coefficients, R=np.eye(3), P=self.new_K)
        return out.reshape(-1, 2)

    def distort_points(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Undistorted frame pixels (N, 2) -> fish-eye frame pixels (NaN stays NaN)."""
        self.prepare(*size)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(p).all(1)
        out = np.full_like(p, np.nan)
        if ok.any():
            inv = np.linalg.inv(self.new_K)
            norm = np.ascontiguousarray((np.c_[p[ok], np.ones(ok.sum())] @ inv.T)[:, :2]).reshape(-1, 1, 2)
            out[ok] = cv2.fisheye.distortPoints(norm, self.K, self.calibration.coefficients).reshape(-1, 2)
        return out
