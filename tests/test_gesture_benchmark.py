"""The real-data benchmark: the event rule, decimation, the splits, MSR streams, and the command end to end
on a hand-made PKU-MMD archive (the real recordings run where ../shared is)."""
import json
import tarfile
from types import SimpleNamespace as E

import numpy as np
import pytest

from gesturelets.recognition import benchmark as B
from gesturelets.recognition.event_matching import EventTally, match_events, negative_frames
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track


def ev(label, start, end, emitted):
    return E(label=label, start=start, end=end, emitted=emitted, track=0)


def test_match_events_rule():
    segs = [("waving", 10, 20), ("waving", 30, 40), ("clapping", 50, 60), ("horizontal arm wave", 70, 80),
            ("handshaking", 90, 100)]
    events = [
        ev("waving", 12, 18, 21),     # finds the first wave, latency 21 - 20
        ev("waving", 15, 19, 22),     # the first wave again: repeated
        ev("waving", 15, 35, 41),     # overlaps both waves: finds the second (the first has its event)
        ev("waving", 52, 58, 61),     # on a clap: false
        ev("waving", 72, 78, 81),     # on an ignored motion: ignored
        ev("waving", 91, 95, 99),     # on another action: false
        ev("neutral", 0, 100, 101),   # not a target: not an event
        ev("jumping", 110, 110, 112),  # an empty span counts as its first frame: false, on idle time
    ]
    m = match_events(segs, events, ["waving", "clapping", "jumping"], ignore=["horizontal arm wave"])
    assert m.gestures == {"waving": 2, "clapping": 1, "jumping": 0}
    assert m.found == {"waving": 2, "clapping": 0, "jumping": 0}
    assert m.repeated == {"waving": 1, "clapping": 0, "jumping": 0}
    assert m.false == {"waving": 2, "clapping": 0, "jumping": 1}
    assert m.ignored == 1 and m.latencies["waving"] == [1, 1]
    assert [o[3] for o in m.outcome] == [True, True, False]
    # emission order decides: the later-emitted event of two on one gesture is the repeat
    m2 = match_events([("waving", 0, 10)], [ev("waving", 0, 5, 30), ev("waving", 4, 8, 9)], ["waving"])
    assert m2.found["waving"] == 1 and m2.latencies["waving"] == [-1] and m2.repeated["waving"] == 1
    # negative time: outside targets and ignored segments, inside the track
    assert negative_frames(segs, 0, 120, ["waving", "clapping"], ["horizontal arm wave"]) == 120 - 40
    tally = EventTally(["waving", "clapping", "jumping"])
    tally.add(m, negative_frames(segs, 0, 120, ["waving", "clapping", "jumping"], ["horizontal arm wave"]), fps=10.0)
    s = tally.summary()
    assert s["gestures"] == 3 and s["found"] == 2 and s["recall"] == round(2 / 3, 4)
    assert s["negative_minutes"] == round(80 / 10 / 60, 3) and s["false"] == 3
    assert s["false_per_min"] == round(3 / (80 / 600), 3) and s["latency_s"] == 0.1
    assert s["per_gesture"]["clapping"]["recall"] == 0.0 and s["per_gesture"]["jumping"]["recall"] is None


def _seq(frames=30, fps=30.0, start=0, segments=()):
    kp = np.zeros((frames, 17, 3), np.float32)
    kp[..., 0] = np.arange(frames)[:, None]
    kp[..., 2] = 1
    return SkeletonSequence("coco17", "image", fps, 320, 240, [Track(0, start, kp)],
                            [Segment(0, l, a, b) for l, a, b in segments]).validate()


def test_resample_keeps_time():
    seq = _seq(30, 30.0, start=3, segments=[("waving", 5, 17), ("clapping", 17, 33)])
    half = B.resample(seq, 15.0)
    t = half.tracks[0]
    # old frames 4, 6, ..., 32 remain (track frames 3..32): new frames 2..16
    assert half.fps == 15.0 and t.start == 2 and len(t.keypoints) == 15
    assert np.array_equal(t.keypoints[:, 0, 0], np.arange(4, 33, 2) - 3)
    assert [(s.label, s.start, s.end) for s in half.segments] == [("waving", 3, 9), ("clapping", 9, 17)]
    third = B.resample(seq, 10.0)   # old frames 3, 6, ... (floor(k * 3))
    assert third.tracks[0].start == 1 and third.tracks[0].keypoints[0, 0, 0] == 0
    odd = B.resample(_seq(30, 15.0), 10.0)   # r = 1.5: old frames 0, 1, 3, 4, 6, ...
    assert odd.tracks[0].keypoints[:5, 0, 0].tolist() == [0, 1, 3, 4, 6]
    assert B.resample(seq, 30.0) is seq
    with pytest.raises(ValueError, match="cannot raise 30 fps to 60 fps"):
        B.resample(seq, 60.0)
    r = B.round_pixels(_seq(3))
    assert r.tracks[0].keypoints.dtype == np.float32


def test_pku_split_keeps_pairs_and_0160():
    assert B.pku_split(160) == B.pku_split(155) == B.pku_split(166) == "test"
    for r in range(1, 400, 2):
        assert B.pku_split(r) == B.pku_split(r + 1)
    shared = [5, 6, 15, 16, 25, 26, 35, 36, 45, 46, 55, 56, 65, 66, 75, 76, 85, 86, 95, 96, 105, 106, 115, 116,
              125, 126, 135, 136, 145, 146, 155, 156, 160, 165, 166, 175, 176, 185, 186, 195, 196, 205, 206, 215,
              216, 225, 226, 235, 236, 245, 246, 255, 256, 261, 262, 271, 272, 285, 286, 339, 340, 349, 350, 359, 360]
    pairs = {s: {(r + 1) // 2 for r in shared if B.pku_split(r) == s} for s in B.PKU_SPLITS}
    assert {s: len(p) for s, p in pairs.items()} == {"train": 15, "validation": 6, "test": 12}


def test_msr_streams():
    takes = []
    for subject in (2, 4):
        for action, label in ((1, "high arm wave"), (5, "forward punch"), (2, "horizontal arm wave")):
            kp = np.full((10 + action, 20, 3), 100.0 * action, np.float32)
            kp[..., 2] = 1
            takes.append(SkeletonSequence("msr20", "image", 15.0, 320, 240, [Track(0, 0, kp)],
                                          [Segment(0, label, 0, len(kp))],
                                          meta={"subject": subject, "action": action, "take": 1}))
    streams = B.msr_streams(takes, [2, 4, 6], seed=0, blend_frames=4)
    assert [s.meta["subject"] for s in streams] == [2, 4]
    s = streams[0]
    assert len(s.tracks[0].keypoints) == 11 + 15 + 12 + 2 * 4
    assert sorted(g.label for g in s.segments) == ["forward punch", "horizontal arm wave", "waving"]
    a, b = s.segments[0], s.segments[1]
    assert b.start == a.end + 4   # the blend between them is unlabelled
    blend = s.tracks[0].keypoints[a.end:b.start, 0, 0]
    lo, hi = sorted([s.tracks[0].keypoints[a.end - 1, 0, 0], s.tracks[0].keypoints[b.start, 0, 0]])
    assert ((blend > lo) & (blend < hi)).all()


def test_kinect_image_is_the_loaders_projection(tmp_path):
    from gesturelets.recognition.datasets import load_pku_mmd

    from test_pku_mmd import _body, _skeleton_text, _write_take

    _write_take(tmp_path, "0160-M", _skeleton_text([_body(12, 0.3), None]), "13,2,8,2\n")
    cam, = load_pku_mmd(tmp_path, space="camera")
    img, = load_pku_mmd(tmp_path, mirror=True, width=320, height=240)
    mine = B.kinect_image(cam, (320, 240))
    assert (mine.width, mine.height) == (320, 240) and mine.meta["mirrored"] is False
    assert np.allclose(mine.tracks[0].keypoints, img.tracks[0].keypoints, equal_nan=True)


def _pku_archive(root):
    """data/pku_mmd/pku_mmd_train.tar.xz holding one test recording (0160-M): a wave between standing."""
    from test_pku_mmd import _body, _skeleton_text

    body = _body(240, 0.0)
    wave = _body(60, 0.0, wave=True)
    body[90:150] = wave
    (root / "pku_mmd").mkdir(parents=True)
    src = root / "src"
    (src / "skeleton").mkdir(parents=True)
    (src / "labels").mkdir()
    (src / "skeleton" / "0160-M.txt").write_text(_skeleton_text([body, None]))
    (src / "labels" / "0160-M.txt").write_text("13,91,150,2\n")
    (src / "skeleton" / "0005-M.txt").write_text(_skeleton_text([body, None]))   # a training recording
    (src / "labels" / "0005-M.txt").write_text("13,91,150,2\n")
    with tarfile.open(root / "pku_mmd" / "pku_mmd_train.tar.xz", "w:xz") as tf:
        for f in sorted(src.rglob("*.txt")):
            tf.add(f, arcname=f"pku_mmd/{f.relative_to(src)}")


def test_bench_gestures_command(tmp_path, capsys):
    from gesturelets.app.cli import main

    _pku_archive(tmp_path / "data")
    out = tmp_path / "res.json"
    assert main(["bench-gestures", "--data", str(tmp_path / "data"), "--parts", "pku", "--fps", "30,10",
                 "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc == json.loads(out.read_text())
    cells = doc["results"]["pku-mmd"]
    assert set(cells["fps"]) == {"30", "10"} and set(cells["size"]) == {"full", "320x240"}
    for cell in [*cells["fps"].values(), *cells["size"].values()]:
        assert cell["gestures"] == 1 and cell["tracks"] == 1    # only the test recording's one body
        assert cell["negative_minutes"] == pytest.approx(180 / 30 / 60, abs=2e-3)
    assert doc["headline"]["gestures"] == 1 and doc["split"] == "test"
    assert main(["bench-gestures", "--data", str(tmp_path / "data"), "--parts", "pku,msr"]) == 2
    assert "msr_action3d" in capsys.readouterr().err


def test_benchmark_finds_what_a_model_detects():
    """A detector that knows the truth gets recall 1 and no false events at every step; one that
    fires everywhere gets false events on the negative time."""
    seq = _seq(300, 30.0, segments=[("waving", 100, 160), ("handshaking", 200, 260)])

    def oracle(q):
        return [E(label=s.label, start=s.start, end=s.end, emitted=s.end + 1, track=s.track)
                for s in q.segments if s.label == "waving"]

    def noisy(q):
        return [E(label="clapping", start=a, end=a + 5, emitted=a + 6, track=0)
                for a in range(0, q.tracks[0].end - 5, int(q.fps))]

    conds = [B.Condition("toy", "fps", f"{f:g}", lambda f=f: [B.resample(seq, f)]) for f in (30.0, 15.0, 5.0)]
    res = B.run_benchmark(oracle, conds)
    for cell in res["toy"]["fps"].values():
        assert cell["recall"] == 1.0 and cell["false"] == 0
    lat = {k: c["latency_s"] for k, c in res["toy"]["fps"].items()}
    assert lat == {"30": round(1 / 30, 3), "15": round(1 / 15, 3), "5": 0.2}
    res = B.run_benchmark(noisy, conds)
    cell = res["toy"]["fps"]["30"]
    # ten events, every one false: the two on the wave name another gesture
    assert cell["false"] == 10 and cell["negative_minutes"] == round(240 / 30 / 60, 3)
    assert B.headline(res)["false_per_min"] is not None


def test_model_detector_matches_the_online_detector():
    from gesturelets.recognition.model_io import load_default_model
    from gesturelets.recognition.online import OnlineDetector
    from gesturelets.recognition.synthetic import generate_streams

    from gesturelets.skeletons.joints import to_canonical

    model = load_default_model()
    seq = generate_streams(1, seed=5)[0]
    batch = B.model_detector(model)(seq)
    est = model.estimator
    kp = seq.tracks[0].keypoints
    if est.joint_set != seq.joint_set:   # the research default reads canonical joints
        est, kp = est.with_joint_set("canonical"), to_canonical(kp, seq.joint_set)
    det = OnlineDetector(est, source_fps=seq.fps)
    online = []
    for f in range(len(kp)):
        online += det.update(seq.tracks[0].start + f, {seq.tracks[0].id: kp[f]})
    online += det.flush()
    assert batch and [e.to_dict() for e in batch] == [e.to_dict() for e in online]


def test_shared_recordings_load(shared_data):
    from gesturelets.recognition.datasets import load_msr_action3d

    takes = load_msr_action3d(shared_data / "msr_action3d/MSRAction3DSkeleton_20joints_screen.tar.gz", mirror=True)
    streams = B.msr_streams(takes, B.MSR_SUBJECTS["test"])
    assert [s.meta["subject"] for s in streams] == [2, 4, 6, 8, 10]
    labels = [g.label for s in streams for g in s.segments]
    assert labels.count("waving") >= 25 and labels.count("clapping") >= 12 and labels.count("bowing") >= 5


def test_at_model_rate_maps_events_to_source_frames():
    from gesturelets.recognition.online import Detection

    seq = _seq(60, 30.0, start=10, segments=[("waving", 30, 50)])

    def detect(q):   # model frames [6, 8) of each track, emitted at model frame 8
        assert q.fps == 15.0 and q.tracks[0].start == 5
        return [Detection(track=t.id, label="waving", start=6, end=8, emitted=8, score=1.0, probability=1.0)
                for t in q.tracks]

    event, = B.at_model_rate(detect, 15.0)(seq)
    # model frame k (at k / 15 s) is source frame 2k (at 2k / 30 s): [12, 14], emitted when frame 16 arrived
    assert (event.start, event.end, event.emitted) == (12, 15, 16)
