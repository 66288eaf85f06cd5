"""The multi-person tracker on synthetic people: crossing, occlusion, leaving and returning,
duplicates, smoothing without lag, and its cost per frame."""
from __future__ import annotations

import time

import numpy as np
import pytest

from gesturelets.inference.tracker import OneEuroFilter, Tracker, TrackerConfig, iou_matrix, oks_matrix
from gesturelets.inference.types import Person

# A standing coco17 body, height 1 (y down), feet at y = 0, centred on x = 0.
TEMPLATE = np.array([
    (0.0, -0.93), (-0.03, -0.95), (0.03, -0.95), (-0.06, -0.93), (0.06, -0.93),   # nose eyes ears
    (-0.12, -0.80), (0.12, -0.80), (-0.16, -0.62), (0.16, -0.62), (-0.18, -0.45), (0.18, -0.45),
    (-0.08, -0.50), (0.08, -0.50), (-0.09, -0.27), (0.09, -0.27), (-0.09, -0.02), (0.09, -0.02),
])


def body(x: float, feet_y: float, height: float, rng=None, noise: float = 0.0, phase: float = 0.0) -> Person:
    """A person with feet at (x, feet_y), ``height`` px tall; arms swing with ``phase``."""
    pts = TEMPLATE.copy()
    pts[[9, 10], 1] += 0.08 * np.sin(phase) * np.array([1, -1])
    kp = np.empty((17, 3), np.float32)
    kp[:, :2] = pts * height + (x, feet_y)
    if rng is not None and noise:
        kp[:, :2] += rng.normal(0, noise, (17, 2))
    kp[:, 2] = 0.9
    x0, y0 = kp[:, :2].min(0)
    x1, y1 = kp[:, :2].max(0)
    return Person(keypoints=kp, box=(float(x0 - 10), float(y0 - 10), float(x1 + 10), float(y1 + 10)), score=0.8)


def run(tracker: Tracker, frames: list[list[tuple[str, Person]]]) -> dict[str, list[int]]:
    """Feed frames of (truth name, person) and return, per true person, the ids it got per frame.

    The detections are shuffled each frame so the order of the list carries no identity.
    """
    rng = np.random.default_rng(1)
    got: dict[str, list[int]] = {}
    for f, people in enumerate(frames):
        order = rng.permutation(len(people))
        shuffled = [people[i] for i in order]
        tracked = tracker.update([p for _, p in shuffled], f)
        # Map each output back to its truth by nearest hip centre to the raw detections.
        for tp in tracked:
            hip = np.nanmean(tp.person.keypoints[[11, 12], :2], axis=0)
            dists = [np.linalg.norm(hip - p.keypoints[[11, 12], :2].mean(0)) for _, p in shuffled]
            name = shuffled[int(np.argmin(dists))][0]
            got.setdefault(name, []).append(tp.track_id)
    return got


def assert_no_switch(got: dict[str, list[int]]):
    ids = {name: set(v) for name, v in got.items()}
    for name, s in ids.items():
        assert len(s) == 1, f"{name} got ids {sorted(s)} (an id switch or a new track)"
    all_ids = [next(iter(s)) for s in ids.values()]
    assert len(set(all_ids)) == len(all_ids), f"two people share an id: {ids}"


def crossing_frames(n=60, occlude=(), noise=2.0, same_size=False):
    rng = np.random.default_rng(0)
    frames = []
    for f in range(n):
        a = body(100 + 8 * f, 400, 260, rng, noise, phase=0.3 * f)
        b = body(580 - 8 * f, 400 if same_size else 420, 260 if same_size else 300, rng, noise, phase=0.4 * f)
        people = [("a", a)]
        if f not in occlude:
            people.append(("b", b))
        frames.append(people)
    return frames


def test_two_people_crossing_keep_their_ids():
    tracker = Tracker()
    got = run(tracker, crossing_frames())
    assert_no_switch(got)
    assert set(got) == {"a", "b"} and min(len(v) for v in got.values()) >= 55


def test_crossing_at_the_same_size_is_resolved_by_motion():
    # Same height, same feet line: at the crossing the two bodies coincide; only the velocity
    # prediction tells them apart.
    got = run(Tracker(), crossing_frames(same_size=True, noise=1.0))
    assert_no_switch(got)


def test_occlusion_while_crossing_keeps_ids():
    # The far person (b) is hidden for 8 frames right where they cross.
    got = run(Tracker(), crossing_frames(occlude=set(range(26, 34))))
    assert_no_switch(got)
    assert len(got["b"]) == 60 - 8 - 2  # not output while hidden nor before confirmation


def test_a_swap_would_be_caught():
    # Sanity check of the checker itself: swapping the two truths half way must fail it.
    frames = crossing_frames()
    swapped = [[("b" if n == "a" else "a", p) for n, p in fr] if i >= 30 else fr for i, fr in enumerate(frames)]
    got = run(Tracker(), swapped)
    with pytest.raises(AssertionError):
        assert_no_switch(got)


def leave_and_return(gap: int, max_age: int = 30):
    rng = np.random.default_rng(3)
    frames = []
    for f in range(40 + gap + 20):
        people = [("stay", body(150, 400, 250, rng, 2.0))]
        # "walker" walks right, out of view for `gap` frames, then walks back in from where it left.
        if f < 40:
            people.append(("walker", body(350 + 3 * f, 420, 280, rng, 2.0)))
        elif f >= 40 + gap:
            people.append(("walker", body(350 + 3 * 40 - 3 * (f - 40 - gap), 420, 280, rng, 2.0)))
        frames.append(people)
    tracker = Tracker(TrackerConfig(max_age=max_age))
    return run(tracker, frames), tracker


def test_brief_leave_and_return_keeps_the_id():
    got, _ = leave_and_return(gap=20)
    assert_no_switch(got)


def test_long_absence_gives_a_new_id_and_reports_the_death():
    got, tracker = leave_and_return(gap=40, max_age=10)
    assert len(set(got["walker"])) == 2
    assert set(got["stay"]) == {0}
    assert sorted(set(got["walker"])) == [1, 2]  # ids from 0 upward, never reused


def test_birth_needs_min_hits_and_backfills_history():
    rng = np.random.default_rng(5)
    tracker = Tracker(TrackerConfig(min_hits=3))
    outs = []
    births = {}
    for f in range(5):
        outs.append(tracker.update([body(200, 400, 250, rng, 1.0)], f))
        births.update(tracker.births)
    assert [len(o) for o in outs] == [0, 0, 1, 1, 1]
    assert list(births) == [0] and [f for f, _ in births[0]] == [0, 1]


def test_flicker_never_becomes_a_track():
    # A false positive appearing every other frame is never confirmed.
    rng = np.random.default_rng(6)
    tracker = Tracker()
    ids = set()
    for f in range(30):
        people = [body(200, 400, 250, rng, 1.0)]
        if f % 2:
            people.append(body(500, 300, 120, rng, 1.0))
        ids |= {tp.track_id for tp in tracker.update(people, f)}
    assert ids == {0}


def test_duplicate_detection_does_not_start_a_track():
    rng = np.random.default_rng(7)
    tracker = Tracker()
    for f in range(10):
        p = body(200, 400, 250, rng, 1.0)
        dup = body(203, 402, 250, rng, 1.0)
        out = tracker.update([p, dup] if f > 4 else [p], f)
    assert [tp.track_id for tp in out] == [0]


@pytest.mark.parametrize("partial", [False, True])
def test_one_body_found_twice_from_the_first_frame_gets_one_track(partial):
    """Two detections of one body in the same frames from the start (MoveNet at 640x480 gives the
    woman of the pose2sim clip two slots, OKS 0.96 on their common joints): both are births in
    frame 0, and only the better one may start a track. The second may be partial (upper body)."""
    rng = np.random.default_rng(3)
    tracker = Tracker()
    for f in range(12):
        p = body(200, 400, 250, rng, 1.0)
        dup = body(204, 403, 245, rng, 1.0)
        dup.score = 0.5
        if partial:
            dup.keypoints[11:, 2] = 0.0
        other = body(420, 420, 240, rng, 1.0)   # a second person beside, overlapping the box
        out = tracker.update([dup, p, other], f)
    assert [tp.track_id for tp in out] == [0, 1]
    first = next(tp for tp in out if tp.person.keypoints[0, 0] < 300)
    assert first.person.score == 0.8     # the better-scoring detection carries the track


def test_two_people_hugging_keep_two_tracks():
    """People overlapping as much as real ones do (two people hugging: OKS up to 0.33 and box
    containment up to 0.93 between them) are not taken for one body."""
    rng = np.random.default_rng(4)
    tracker = Tracker()
    for f in range(12):
        a = body(300, 400, 260, rng, 1.0)
        b = body(340, 405, 250, rng, 1.0, phase=2.0)
        out = tracker.update([a, b], f)
    assert [tp.track_id for tp in out] == [0, 1]


def test_missing_joints_stay_missing_and_order_is_checked():
    tracker = Tracker(TrackerConfig(min_hits=1))
    p = body(200, 400, 250)
    p.keypoints[9] = (np.nan, np.nan, 0.0)
    out = tracker.update([p], 0)
    assert np.isnan(out[0].person.keypoints[9, :2]).all() and out[0].person.keypoints[9, 2] == 0
    with pytest.raises(ValueError, match="must increase"):
        tracker.update([p], 0)
    with pytest.raises(ValueError, match="expects keypoints"):
        Tracker(joint_set="openpose18").update([p], 0)


def test_smoothing_removes_jitter_without_adding_lag():
    rng = np.random.default_rng(8)
    height, noise = 250.0, 3.0
    # Still person: jitter of the output must fall well below the input's.
    tracker = Tracker(TrackerConfig(min_hits=1))
    raw, smooth = [], []
    for f in range(90):
        p = body(300, 400, height, rng, noise)
        raw.append(p.keypoints[:, :2].copy())
        smooth.append(tracker.update([p], f)[0].person.keypoints[:, :2])
    raw_jitter = np.std(np.diff(np.array(raw[30:]), axis=0))
    smooth_jitter = np.std(np.diff(np.array(smooth[30:]), axis=0))
    assert smooth_jitter < 0.75 * raw_jitter, (raw_jitter, smooth_jitter)
    # Walking person at 6 px/frame (~0.7 body heights/s at 30 fps): the smoothed joints trail the
    # truth by well under a pixel on average (plain One-Euro with these cutoffs: ~1 px; a moving
    # average of 5 frames: 12 px).
    tracker = Tracker(TrackerConfig(min_hits=1))
    lag = []
    for f in range(90):
        truth = body(100 + 6 * f, 400, height)
        p = body(100 + 6 * f, 400, height, rng, noise)
        out = tracker.update([p], f)[0].person.keypoints
        if f >= 20:
            lag.append(np.mean(truth.keypoints[:, 0] - out[:, 0]))
    assert abs(np.mean(lag)) < 0.5, np.mean(lag)


def test_smoothing_follows_a_fast_wave():
    # A wrist waving at 2.5 Hz, 40 px amplitude: the smoothed wrist stays about as close to the
    # truth as the raw detections (a lagging filter would be several times worse).
    rng = np.random.default_rng(10)
    tracker = Tracker(TrackerConfig(min_hits=1))
    raw_err, out_err = [], []
    for f in range(120):
        truth = body(300, 400, 250)
        truth.keypoints[10, 0] += 40 * np.sin(2 * np.pi * 2.5 * f / 30)
        p = Person(truth.keypoints.copy(), truth.box, truth.score)
        p.keypoints[:, :2] += rng.normal(0, 3.0, (17, 2))
        out = tracker.update([p], f)[0].person.keypoints
        if f >= 20:
            raw_err.append(p.keypoints[10, 0] - truth.keypoints[10, 0])
            out_err.append(out[10, 0] - truth.keypoints[10, 0])
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(out_err) < 1.3 * rms(raw_err), (rms(out_err), rms(raw_err))


def test_one_euro_filter_resets_after_a_long_gap():
    flt = OneEuroFilter(1, reset_after=0.1)
    valid = np.array([True])
    flt(np.array([[0.0, 0.0]]), valid, 1 / 30, 100)
    out = flt(np.array([[50.0, 0.0]]), valid, 1.0, 100)  # a second later: restart, no smoothing
    assert out[0, 0] == 50.0


def test_similarity_helpers():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]])
    np.testing.assert_allclose(iou_matrix(a, b)[0], [1.0, 1 / 3, 0.0])
    pa = np.zeros((1, 3, 2))
    pb = np.stack([np.zeros((3, 2)), np.full((3, 2), 100.0)])
    va = np.ones((1, 3), bool)
    vb = np.array([[True, True, True], [False, False, False]])
    o = oks_matrix(pa, va, np.array([100.0]), pb, vb, np.full(3, 0.08))
    np.testing.assert_allclose(o[0], [1.0, 0.0])


def test_tracker_is_cheap():
    rng = np.random.default_rng(9)
    frames = [[body(100 + 60 * i + 2 * f, 400, 250, rng, 2.0) for i in range(6)] for f in range(100)]
    best = float("inf")
    for _ in range(3):  # best of three: the machine may be busy
        tracker = Tracker()
        t0 = time.perf_counter()
        for f, people in enumerate(frames):
            tracker.update(people, f)
        best = min(best, (time.perf_counter() - t0) / len(frames) * 1000)
        assert len(tracker.active_ids) == 6
    # Six people: about a millisecond a frame on a quiet core; the budget of a 30 fps frame is 33 ms.
    assert best < 8.0, best


def test_a_lost_person_is_found_again_in_another_pose():
    # Somebody standing, undetected for 6 frames (a backflip, a deep bow), then seen upside down a
    # little further on: the lost track searches its grown area for a person of the same size,
    # whatever the pose. Matching a lost track by OKS + IoU alone would start a new id.
    def flipped(x, feet_y, height, rng):
        p = body(x, feet_y, height, rng, 1.0)
        y0, y1 = p.box[1], p.box[3]
        p.keypoints[:, 1] = y0 + y1 - p.keypoints[:, 1]
        return p

    def run_flip(cfg):
        rng = np.random.default_rng(11)
        frames = [[("acrobat", body(300, 400, 250, rng, 1.0))] for _ in range(20)]
        frames += [[] for _ in range(6)]
        frames += [[("acrobat", flipped(380, 450, 250, rng))] for _ in range(10)]
        return run(Tracker(cfg), frames)

    assert set(run_flip(TrackerConfig())["acrobat"]) == {0}
    assert set(run_flip(TrackerConfig(lost_search=False))["acrobat"]) == {0, 1}
