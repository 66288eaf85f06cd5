"""Labels: a clip's segments (track, label, start, end), validated against its tracks with the
skeleton-sequence validation itself (track exists, frames inside the track, no overlaps per track)."""
from __future__ import annotations

import numpy as np
from fastapi import APIRouter, HTTPException

from gesturelets.app.deps import StorageDep
from gesturelets.app.schemas import FullyLabelled, Labels, SegmentModel
from gesturelets.app.storage import ClipRecord
from gesturelets.app.routers.clips import ensure_ready
from gesturelets.app.routers.common import PROTECTED, errors

router = APIRouter(tags=["labels"], **PROTECTED)


def check_segments(clip: ClipRecord, segments: list[SegmentModel]) -> list[dict]:
    """Validate segments against the clip's tracks with the skeleton-file validation itself."""
    from gesturelets.skeletons.joints import get_joint_set
    from gesturelets.skeletons.sequence_file import SPACES, Segment, SkeletonFormatError, SkeletonSequence, Track

    js = get_joint_set(clip.joint_set)
    channels = SPACES.get(clip.space or "image", 3)
    tracks = [Track(id=t["id"], start=t["start"],
                    keypoints=np.broadcast_to(np.zeros((1, 1, 1), np.float32), (t["end"] - t["start"], js.size, channels)))
              for t in clip.tracks]
    seq = SkeletonSequence(joint_set=js.name, space=clip.space or "image", fps=clip.fps or 30.0,
                           width=clip.width or 1, height=clip.height or 1, tracks=tracks,
                           segments=[Segment(s.track, s.label, s.start, s.end) for s in segments])
    try:
        seq.validate()
    except SkeletonFormatError as e:
        spans = ", ".join(f"{t['id']}: [{t['start']}, {t['end']})" for t in clip.tracks) or "none"
        raise HTTPException(422, f"{e} (tracks of clip {clip.id}: {spans})") from None
    return [s.model_dump() for s in segments]


@router.get("/api/clips/{clip_id}/labels", response_model=Labels, responses=errors(404))
def get_labels(clip_id: str, storage: StorageDep) -> Labels:
    return Labels(segments=storage.get_clip(clip_id).segments)


@router.put("/api/clips/{clip_id}/labels", response_model=Labels, responses=errors(401, 404, 409, 422),
            summary="Replace the clip's labelled segments (validated against its tracks: no overlaps per track)")
def put_labels(clip_id: str, body: Labels, storage: StorageDep) -> Labels:
    clip = storage.get_clip(clip_id)
    ensure_ready(clip)
    segs = sorted(check_segments(clip, body.segments), key=lambda s: (s["track"], s["start"]))
    storage.set_segments(clip_id, segs)
    return Labels(segments=segs)


@router.get("/api/clips/{clip_id}/fully-labelled", response_model=FullyLabelled, responses=errors(404))
def get_fully_labelled(clip_id: str, storage: StorageDep) -> FullyLabelled:
    return FullyLabelled(fully_labelled=storage.get_clip(clip_id).fully_labelled)


@router.put("/api/clips/{clip_id}/fully-labelled", response_model=FullyLabelled, responses=errors(401, 404, 409, 422),
            summary="Mark the clip fully labelled (its unlabelled time counts as negative in training and "
                    "evaluation) or not")
def put_fully_labelled(clip_id: str, body: FullyLabelled, storage: StorageDep) -> FullyLabelled:
    ensure_ready(storage.get_clip(clip_id))
    storage.set_fully_labelled(clip_id, body.fully_labelled)
    return FullyLabelled(fully_labelled=storage.get_clip(clip_id).fully_labelled)
