"""Binary frames of a stream: a JPEG's or PNG's size from its header, and decoding at the size the pose
model needs. Only JPEG and PNG are decoded, and only when the size their header declares is at most
``max_pixels``: a 1 MB PNG can declare 20000 x 20000 pixels (1.2 GB decoded)."""
from __future__ import annotations

import numpy as np

from gesturelets.inference.geometry import oriented_size


class FrameDecodeError(ValueError):
    """A binary frame that is neither JPEG nor PNG, is truncated, or is too large."""


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: the default of GESTURE_MAX_FRAME_PIXELS (4096 x 4096: far above what a pose model is given)
MAX_FRAME_PIXELS = 4096 * 4096


_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header without decoding it; None if not a JPEG."""
    n = len(data)
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return None
    i = 2
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        length = (data[i + 2] << 8) | data[i + 3]
        if marker in _SOF_MARKERS:
            if i + 9 > n:
                return None
            h = (data[i + 5] << 8) | data[i + 6]
            w = (data[i + 7] << 8) | data[i + 8]
            return (w, h) if w and h else None
        i += 2 + length
    return None


def png_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk; None if not a PNG."""
    if len(data) < 24 or not data.startswith(PNG_MAGIC) or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def header_problem(data: bytes) -> str | None:
    """What is wrong with a binary frame that a look at its header already tells (empty, neither a
    JPEG with a frame header nor a PNG): checked when it arrives, so that it gets its error even when
    a newer frame replaces it before it would have been decoded. None: it looks like an image."""
    if not data:
        return "empty binary frame: send a JPEG or PNG image"
    if jpeg_size(data) is not None or png_size(data) is not None:
        return None
    return (f"the binary frame ({len(data)} bytes, starting {data[:4].hex()}) is not a JPEG or PNG image (or "
            f"its header is cut off): send a complete JPEG or PNG")


def decode_frame(data: bytes, target: tuple[int, int] | None = None,
                 max_pixels: int = MAX_FRAME_PIXELS) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode a JPEG/PNG message into BGR; return (image, (original width, original height)).

    Resize early: a JPEG much larger than the pose model's processing size ``target`` (long and
    short side, turned like the frame) is decoded at 1/2, 1/4 or 1/8 scale by the JPEG decoder
    itself (never below what the model's resize-to-fit would keep), which is far cheaper than
    decoding 1080p and shrinking it.
    """
    import cv2

    problem = header_problem(data)
    if problem is not None:
        raise FrameDecodeError(problem)
    size = jpeg_size(data)
    declared = size or png_size(data)
    if declared[0] * declared[1] > max_pixels:
        raise FrameDecodeError(f"the frame declares {declared[0]}x{declared[1]} pixels, more than the "
                               f"{max_pixels} this server decodes (GESTURE_MAX_FRAME_PIXELS); send it smaller "
                               f"(the pose model sees {target[0]}x{target[1]} anyway)" if target else
                               f"the frame declares {declared[0]}x{declared[1]} pixels, more than the {max_pixels} "
                               f"this server decodes (GESTURE_MAX_FRAME_PIXELS)")
    buf = np.frombuffer(data, dtype=np.uint8)
    flag = cv2.IMREAD_COLOR
    if size is not None and target is not None:
        w, h = size
        tw, th = oriented_size(w, h, target)
        fit = min(tw / w, th / h)
        for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                                (2, cv2.IMREAD_REDUCED_COLOR_2)):
            if factor * fit <= 1.0:
                flag = reduced
                break
    image = cv2.imdecode(buf, flag)
    if image is None or image.size == 0:
        head = data[:4].hex()
        raise FrameDecodeError(
            f"could not decode the binary frame ({len(data)} bytes, starting {head}): send a complete JPEG "
            f"or PNG image")
    if size is None:
        size = (int(image.shape[1]), int(image.shape[0]))
    return image, size
