"""Plain result types shared by pose models, the tracker and the service."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Person:
    """One person found in one frame, in original-frame pixels.

    ``keypoints`` is ``(J, 3)`` float32 (x, y, score) in the model's joint set; a joint not found
    has NaN coordinates and score 0. ``box`` is (x0, y0, x1, y1).
    """

    keypoints: np.ndarray
    box: tuple[float, float, float, float]
    score: float


@dataclass
class TrackedPerson:
    """A person with the id the tracker gave it."""

    track_id: int
    person: Person
