"""Frame geometry: resize-to-fit, letterbox padding to what a network accepts, and the exact
inverse mapping of keypoints back to original-frame pixels.

Coordinates are continuous pixel coordinates: pixel ``i`` covers ``[i, i + 1)``, so the centre of
the top-left pixel is (0.5, 0.5) and an image ``W`` wide spans ``[0, W]``. Under that convention a
resize by ``s`` maps ``x -> x * s`` exactly (OpenCV's resize is half-pixel aligned, i.e. it uses the
same convention), and the letterbox maps ``x -> x * sx + pad_x``. The inverse is exact up to float
rounding.

The frame is resized ONCE, straight from its original size to the fitted processing size (a
1920x1080 frame shrunk to 320x180 costs ~10 ms; doing it twice costs twice).

A processing size names the long and the short side of a box, not its width and height: a
portrait frame (taller than wide) is fitted into the box turned portrait (:func:`oriented_size`),
so ``320x240`` gives a 1088x1920 frame 181x320 pixels instead of 136x240.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Letterbox", "fit_size", "oriented_size", "fit_frame", "padded_size", "plan_letterbox", "letterbox",
           "check_frame", "shrink"]

#: Downscaling interpolation. INTER_AREA anti-aliases (better keypoints on big frames); see
#: ``gesturelets bench`` for its cost against INTER_LINEAR.
DOWN_INTERPOLATION = cv2.INTER_AREA
UP_INTERPOLATION = cv2.INTER_LINEAR


def shrink(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Downscale to ``size`` (W, H) with area averaging, cheaply.

    OpenCV's INTER_AREA is fast for integer ratios and slow otherwise (4.6 ms for 1768x994 ->
    320x180 against 0.7 ms here), so a non-integer shrink by more than 2 goes bilinear to twice
    the target first, then area-averages 2:1. Both steps are half-pixel aligned, so the result
    is still a uniform scale by ``size / frame size`` (the inverse mapping does not change).
    """
    h, w = frame.shape[:2]
    tw, th = int(size[0]), int(size[1])
    integer = w % tw == 0 and h % th == 0 and w // tw == h // th
    if not integer and w > 2 * tw and h > 2 * th:
        frame = cv2.resize(frame, (2 * tw, 2 * th), interpolation=cv2.INTER_LINEAR)
    return cv2.resize(frame, (tw, th), interpolation=DOWN_INTERPOLATION)


def check_frame(frame: np.ndarray) -> np.ndarray:
    """Validate a BGR frame: (H, W, 3) uint8 with H, W > 0 (grey (H, W) is promoted)."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"a frame must be a numpy array, got {type(frame).__name__}")
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if frame.size else frame[..., None]
    if frame.ndim != 3 or frame.shape[2] not in (1, 3, 4):
        raise ValueError(f"a frame must be (height, width, 3) BGR, got shape {frame.shape}")
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise ValueError(f"empty frame: {frame.shape[1]}x{frame.shape[0]} pixels")
    if frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    elif frame.shape[2] == 1:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.dtype != np.uint8:
        frame = np.clip(frame, 0, 255).astype(np.uint8)
    return frame


def fit_size(width: int, height: int, max_width: int, max_height: int) -> tuple[int, int]:
    """The largest (w, h) with the aspect ratio of (width, height) that fits (max_width, max_height)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"empty frame: {width}x{height} pixels")
    if max_width <= 0 or max_height <= 0:
        raise ValueError(f"bad processing size {max_width}x{max_height}")
    scale = min(max_width / width, max_height / height)
    w = min(max_width, max(1, int(round(width * scale))))
    h = min(max_height, max(1, int(round(height * scale))))
    return w, h


def oriented_size(width: int, height: int, size: tuple[int, int]) -> tuple[int, int]:
    """The processing box (w, h) for a ``width`` x ``height`` frame: ``size``'s long side along the
    frame's long side (portrait for a frame taller than wide, landscape otherwise)."""
    long_side, short_side = max(int(size[0]), int(size[1])), min(int(size[0]), int(size[1]))
    return (short_side, long_side) if height > width else (long_side, short_side)


def fit_frame(width: int, height: int, size: tuple[int, int]) -> tuple[int, int]:
    """The size a ``width`` x ``height`` frame is processed at for processing size ``size``: fitted
    (aspect kept) into the box of :func:`oriented_size`. Enlarges small frames; callers that only
    shrink keep the frame when this is not smaller on both sides."""
    return fit_size(width, height, *oriented_size(width, height, size))


def padded_size(width: int, height: int, multiple: int) -> tuple[int, int]:
    """(width, height) rounded up to a multiple of ``multiple``."""
    m = max(1, int(multiple))
    return int(math.ceil(width / m) * m), int(math.ceil(height / m) * m)


@dataclass(frozen=True)
class Letterbox:
    """How an original frame was mapped into a network tensor.

    tensor = original resized to (``resized_width``, ``resized_height``), placed at
    (``pad_x``, ``pad_y``) in a (``tensor_width``, ``tensor_height``) canvas.
    """

    width: int
    height: int
    resized_width: int
    resized_height: int
    tensor_width: int
    tensor_height: int
    pad_x: int = 0
    pad_y: int = 0

    @property
    def scale_x(self) -> float:
        return self.resized_width / self.width

    @property
    def scale_y(self) -> float:
        return self.resized_height / self.height

    def to_tensor(self, points: np.ndarray) -> np.ndarray:
        """Original-frame (x, y) -> tensor (x, y); extra columns (scores) are kept."""
        p = np.array(points, dtype=np.float64, copy=True)
        p[..., 0] = p[..., 0] * self.scale_x + self.pad_x
        p[..., 1] = p[..., 1] * self.scale_y + self.pad_y
        return p

    def to_original(self, points: np.ndarray) -> np.ndarray:
        """Tensor (x, y) -> original-frame (x, y); extra columns (scores) are kept. NaN stays NaN."""
        p = np.array(points, dtype=np.float64, copy=True)
        p[..., 0] = (p[..., 0] - self.pad_x) / self.scale_x
        p[..., 1] = (p[..., 1] - self.pad_y) / self.scale_y
        return p

    def apply(self, frame: np.ndarray, pad_value: int = 0) -> np.ndarray:
        """Resize + pad ``frame`` (the same size as planned) into the tensor canvas (uint8, HxWx3)."""
        h, w = frame.shape[:2]
        if (w, h) != (self.width, self.height):
            raise ValueError(f"frame is {w}x{h}, letterbox planned for {self.width}x{self.height}")
        if (self.resized_width, self.resized_height) == (w, h):
            resized = frame
        elif self.resized_width < w and self.resized_height < h:
            resized = shrink(frame, (self.resized_width, self.resized_height))
        else:
            resized = cv2.resize(frame, (self.resized_width, self.resized_height), interpolation=UP_INTERPOLATION)
        if (self.tensor_width, self.tensor_height) == (self.resized_width, self.resized_height):
            return resized
        right = self.tensor_width - self.resized_width - self.pad_x
        bottom = self.tensor_height - self.resized_height - self.pad_y
        return cv2.copyMakeBorder(resized, self.pad_y, bottom, self.pad_x, right, cv2.BORDER_CONSTANT,
                                  value=(pad_value, pad_value, pad_value))


def plan_letterbox(width: int, height: int, size: tuple[int, int], multiple: int = 1,
                   centre: bool = True) -> Letterbox:
    """Plan the mapping of a ``width`` x ``height`` frame for processing size ``size`` (long and
    short side, see :func:`oriented_size`).

    The frame is fitted into the box keeping its aspect ratio, then padded up to a multiple of
    ``multiple`` on each axis (centred when ``centre``, else at the right/bottom). A 320x240
    frame for MoveNet (multiple 32) becomes a 320x256 tensor; a 1920x1080 one a 320x180 image in
    a 320x192 tensor; a 1088x1920 one a 181x320 image in a 192x320 tensor.
    """
    rw, rh = fit_frame(width, height, size)
    tw, th = padded_size(rw, rh, multiple)
    px, py = ((tw - rw) // 2, (th - rh) // 2) if centre else (0, 0)
    return Letterbox(width, height, rw, rh, tw, th, px, py)


def letterbox(frame: np.ndarray, size: tuple[int, int], multiple: int = 1, centre: bool = True,
              pad_value: int = 0) -> tuple[np.ndarray, Letterbox]:
    """Resize ``frame`` to fit ``size`` and pad to ``multiple``; returns (tensor image, mapping)."""
    h, w = frame.shape[:2]
    lb = plan_letterbox(w, h, size, multiple, centre)
    return lb.apply(frame, pad_value), lb
