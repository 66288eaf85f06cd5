"""recognition.augment: virtual cameras for 3D recordings and the pose-network corruption model."""
import math

import numpy as np
import pytest

from gesturelets.recognition.augment import (MOVENET, CameraView, PoseNetworkNoise, VirtualCameras, joint_kind,
                                             project_fisheye)
from gesturelets.recognition.datasets import project_pinhole as datasets_pinhole
from gesturelets.skeletons.joints import get_joint_set, to_canonical
from gesturelets.skeletons.sequence_file import Segment, SkeletonSequence, Track

NTU = get_joint_set("ntu25")
# A person standing 2.5 m in front of a level Kinect 1 m above the floor, facing it (Kinect camera
# space: x toward the camera's left, y up, z away). The person's left is at smaller x.
_STAND = {
    "spine_base": (0, 0.0, 0), "spine_mid": (0, 0.25, 0), "neck": (0, 0.55, 0), "head": (0, 0.68, 0),
    "spine_shoulder": (0, 0.45, 0), "l_shoulder": (-0.18, 0.45, 0), "l_elbow": (-0.22, 0.18, 0),
    "l_wrist": (-0.24, -0.05, 0), "l_hand": (-0.24, -0.12, 0), "l_hand_tip": (-0.24, -0.2, 0),
    "l_thumb": (-0.2, -0.12, 0), "l_hip": (-0.09, -0.02, 0), "l_knee": (-0.1, -0.48, 0),
    "l_ankle": (-0.1, -0.93, 0), "l_foot": (-0.1, -0.98, -0.1),
}
_STAND.update({"r" + k[1:]: (-x, y, z) for k, (x, y, z) in list(_STAND.items()) if k.startswith("l_")})


def standing_person(frames=60, distance=2.5, wave=True, fps=30.0) -> SkeletonSequence:
    base = np.array([_STAND[n] for n in NTU.joints], np.float64) + [0.0, 0.0, distance]
    kp = np.repeat(base[None], frames, 0)
    if wave:   # the right hand waves above the shoulder
        t = np.arange(frames) / fps
        for name, lift in (("r_elbow", 0.35), ("r_wrist", 0.75), ("r_hand", 0.82), ("r_hand_tip", 0.9),
                           ("r_thumb", 0.8)):
            j = NTU.index(name)
            kp[:, j, 1] += lift
            kp[:, j, 0] = 0.3 + (0.12 * np.sin(2 * np.pi * 2 * t) if name != "r_elbow" else 0.0)
    kp = np.concatenate([kp, np.ones((frames, NTU.size, 1))], -1).astype(np.float32)
    return SkeletonSequence(joint_set="ntu25", space="camera", fps=fps, tracks=[Track(0, 0, kp)],
                            segments=[Segment(0, "waving", 10, 50)], meta={"dataset": "test"}).validate()


def canon(seq, track=0):
    return to_canonical(seq.track(track).keypoints, seq.joint_set)


C = {n: i for i, n in enumerate(get_joint_set("canonical").joints)}


# ------------------------------------------------------------------ virtual cameras

def test_the_recording_cameras_own_view_is_the_loaders_pinhole_unmirrored():
    seq = standing_person()
    f, w, h = 1000.0, 1920, 1080
    out = VirtualCameras.render(seq, CameraView(rotation=np.eye(3), position=np.zeros(3), size=(w, h), focal=f))
    ref = datasets_pinhole(seq.tracks[0].keypoints, f, w / 2, h / 2)
    ref[..., 0] = w - ref[..., 0]          # the loaders' projection is mirrored like Kinect's video
    assert out.space == "image" and (out.width, out.height) == (w, h) and out.meta["mirrored"] is False
    np.testing.assert_allclose(out.tracks[0].keypoints, ref, atol=1e-3)
    assert out.segments == seq.segments


def test_random_views_keep_left_and_right_and_see_the_person_where_the_camera_was_put():
    seq = standing_person(wave=False)
    cams = VirtualCameras(n_views=40, distance=(3.0, 3.0), camera_height=(1.2, 1.2), sizes=((640, 480),),
                          hfov_deg=(60, 60), random_state=3)
    views = cams.transform([seq])
    assert len(views) == 40
    f = 320 / math.tan(math.radians(30))
    for v in views:
        c = canon(v)
        info = v.meta["camera"]
        assert abs(info["yaw_deg"]) <= 45 and info["distance_m"] == 3.0
        # facing the camera within 45 degrees: the person's left shoulder is on the image's right
        assert np.all(c[:, C["l_shoulder"], 0] > c[:, C["r_shoulder"], 0])
        # head to hip centre is about f * 0.68 m / 3 m pixels tall (up to the tilt of the camera)
        tall = np.median(c[:, C["hip_centre"], 1] - c[:, C["head"], 1])
        assert tall == pytest.approx(f * 0.68 / 3.0, rel=0.1)
        # shoulder width shrinks with the yaw
        width = np.median(c[:, C["l_shoulder"], 0] - c[:, C["r_shoulder"], 0])
        assert width == pytest.approx(f * 0.36 / 3.0 * math.cos(math.radians(info["yaw_deg"])), rel=0.2, abs=4)
    # the camera stands 1.2 m above the floor (1 m below the recording camera)
    cams1 = VirtualCameras(distance=(2.0, 2.0), camera_height=(1.2, 1.2), random_state=0)
    view = cams1.sample_view(seq, np.random.default_rng(0))
    assert view.position[1] == pytest.approx(-1.0 + 1.2, abs=0.02)
    assert math.hypot(view.position[0], view.position[2] - 2.5) == pytest.approx(2.0, abs=1e-6)


def test_a_tilted_recording_camera_gives_the_same_views():
    seq = standing_person()
    tilt = math.radians(12)
    rot = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    tilted = standing_person()
    kp = tilted.tracks[0].keypoints
    kp[..., :3] = kp[..., :3] @ rot.T
    cams = VirtualCameras(n_views=5, random_state=9)
    for a, b in zip(cams.transform([seq]), cams.transform([tilted])):
        np.testing.assert_allclose(a.tracks[0].keypoints, b.tracks[0].keypoints, atol=0.5)


def test_joints_outside_the_image_are_missing():
    seq = standing_person()
    out = VirtualCameras(n_views=10, distance=(0.5, 0.5), sizes=((320, 240),), random_state=1).transform([seq])
    for v in out:
        kp = v.tracks[0].keypoints
        seen = kp[..., 2] > 0
        assert np.isnan(kp[~seen, :2]).all() and (kp[~seen, 2] == 0).all()
        assert (kp[seen, 0] >= 0).all() and (kp[seen, 0] < 320).all()
        assert (kp[seen, 1] >= 0).all() and (kp[seen, 1] < 240).all()
        ankles = [NTU.index("l_ankle"), NTU.index("r_ankle")]
        assert not seen[:, ankles].any()       # half a metre away, the feet are out of view
        assert seen[:, NTU.index("spine_shoulder")].all()


def test_fisheye_projection_is_opencvs():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(0)
    pts = rng.uniform([-2, -2, 0.3], [2, 2, 4], (200, 3))
    f, cx, cy, dist = 180.0, 160.0, 120.0, (-0.03, 0.01, -0.002, 0.0005)
    ours, front = project_fisheye(pts, f, cx, cy, dist)
    k = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    cv_pts = np.ascontiguousarray((pts * [-1, -1, 1]).reshape(-1, 1, 3))   # OpenCV: x right, y down
    theirs, _ = cv2.fisheye.projectPoints(cv_pts, np.zeros(3), np.zeros(3), k, np.array(dist))
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-6)
    assert front.all()


def test_fisheye_views_see_more():
    seq = standing_person()
    pin = VirtualCameras(n_views=8, distance=(0.6, 0.6), random_state=2, sizes=((320, 240),)).transform([seq])
    fish = VirtualCameras(n_views=8, distance=(0.6, 0.6), random_state=2, sizes=((320, 240),),
                          fisheye=1.0).transform([seq])
    assert all(v.meta["camera"]["fisheye"] for v in fish)
    seen = lambda vs: np.mean([(v.tracks[0].keypoints[..., 2] > 0).mean() for v in vs])  # noqa: E731
    assert seen(fish) > seen(pin) + 0.1


def test_views_are_deterministic_per_sequence():
    a, b = standing_person(), standing_person(distance=3.0)
    cams = VirtualCameras(n_views=2, random_state=4)
    one = cams.transform([a, b])
    again = VirtualCameras(n_views=2, random_state=4).transform([standing_person(), b])
    for x, y in zip(one, again):
        np.testing.assert_array_equal(x.tracks[0].keypoints, y.tracks[0].keypoints)
    other = VirtualCameras(n_views=2, random_state=5).transform([a, b])
    assert not np.allclose(np.nan_to_num(one[0].tracks[0].keypoints), np.nan_to_num(other[0].tracks[0].keypoints))
    assert a.space == "camera" and a.tracks[0].keypoints.shape[-1] == 4   # input untouched


def test_tracks_never_seen_are_dropped_with_their_segments():
    seq = standing_person()
    behind = standing_person()
    kp = behind.tracks[0].keypoints.copy()
    kp[..., 0] += 30.0      # 30 m to the side: never in view
    seq.tracks.append(Track(1, 0, kp))
    seq.segments.append(Segment(1, "clapping", 0, 20))
    seq.validate()
    view = CameraView(rotation=np.eye(3), position=np.zeros(3), size=(320, 240), focal=280.0)
    out = VirtualCameras.render(seq, view).validate()
    assert [t.id for t in out.tracks] == [0] and [s.track for s in out.segments] == [0]


def test_virtual_cameras_refuse_bad_input():
    img = SkeletonSequence(joint_set="coco17", space="image", fps=15.0, width=320, height=240,
                           tracks=[Track(0, 0, np.zeros((3, 17, 3), np.float32))])
    with pytest.raises(ValueError, match="camera-space"):
        VirtualCameras().transform([img])
    with pytest.raises(ValueError, match="distance"):
        VirtualCameras(distance=(3.0, 1.0)).transform([standing_person()])
    with pytest.raises(ValueError, match="sizes"):
        VirtualCameras(sizes=((8, 8),)).transform([standing_person()])
    with pytest.raises(ValueError, match="fisheye"):
        VirtualCameras(fisheye=2.0).transform([standing_person()])


def test_msr_real3d_through_its_own_camera_is_the_screen_variant(shared_data):
    from gesturelets.recognition.datasets import KINECT1_320, load_msr_action3d
    msr = shared_data / "msr_action3d"
    real = [q for q in load_msr_action3d(msr / "MSRAction3DSkeletonReal3D.tar.gz") if q.subject == 1][:6]
    screen = {q.meta["file"][:11]: q for q in load_msr_action3d(msr / "MSRAction3DSkeleton_20joints_screen.tar.gz",
                                                                 mirror=True) if q.subject == 1}
    f, cx, cy, w, h = KINECT1_320
    view = CameraView(rotation=np.eye(3), position=np.zeros(3), size=(w, h), focal=f)
    for q in real:
        a = VirtualCameras.render(q, view).tracks[0].keypoints
        b = screen[q.meta["file"][:11]].tracks[0].keypoints
        n = min(len(a), len(b))
        err = np.nanmean(np.abs(a[:n, :, :2] - b[:n, :, :2]))
        assert err < 1.0, q.meta["file"]


# ------------------------------------------------------------------ pose-network noise

COCO = get_joint_set("coco17")


def still_person(frames=900, fps=30.0, torso_px=32.0, width=320, height=240) -> SkeletonSequence:
    """A motionless coco17 person whose torso is ``torso_px`` pixels, in the middle of the image."""
    s = torso_px / 0.5
    pts = {"nose": (0, -0.68), "l_eye": (0.03, -0.71), "r_eye": (-0.03, -0.71), "l_ear": (0.07, -0.69),
           "r_ear": (-0.07, -0.69), "l_shoulder": (0.19, -0.5), "r_shoulder": (-0.19, -0.5),
           "l_elbow": (0.22, -0.22), "r_elbow": (-0.22, -0.22), "l_wrist": (0.24, 0.02), "r_wrist": (-0.24, 0.02),
           "l_hip": (0.1, 0.0), "r_hip": (-0.1, 0.0), "l_knee": (0.1, 0.45), "r_knee": (-0.1, 0.45),
           "l_ankle": (0.1, 0.9), "r_ankle": (-0.1, 0.9)}
    xy = np.array([pts[n] for n in COCO.joints]) * s + [width / 2, height / 2 - 0.1 * s]
    kp = np.concatenate([np.repeat(xy[None], frames, 0), np.full((frames, 17, 1), 0.9)], -1).astype(np.float32)
    return SkeletonSequence(joint_set="coco17", space="image", fps=fps, width=width, height=height,
                            tracks=[Track(0, 0, kp)], segments=[Segment(0, "neutral", 0, frames)]).validate()


def _hf_jitter(kp, fps, torso):
    """The statistic MOVENET's jitter was measured with: at 15 fps, the residual from a 9-frame
    quadratic Savitzky-Golay fit over runs of present frames, robust sd per axis (pixels)."""
    from scipy.signal import savgol_filter
    step = max(1, int(round(fps / 15)))
    kp = kp[::step]
    out = []
    for j in range(kp.shape[1]):
        ok = kp[:, j, 2] > 0
        res = []
        edges = np.diff(np.r_[0, ok.astype(int), 0])
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            if b - a >= 11:
                x = kp[a:b, j, :2].astype(float)
                res.append((x - savgol_filter(x, 9, 2, axis=0)).ravel())
        out.append(1.4826 * np.median(np.abs(np.concatenate(res))))
    return np.array(out)


def test_noise_reproduces_the_measured_movenet_figures():
    """At difficulty 1 on a still person with MoveNet's 320x240 torso of ~32 px: the high-frequency
    jitter measured as on the videos, the dropouts and the scores are MOVENET's (measured near,
    unoccluded people: jitter 0.5-1.3 px, wrists the worst)."""
    seq = still_person(frames=9000)
    out = PoseNetworkNoise(difficulty=1.0, random_state=0).transform([seq])[0]
    kp = out.tracks[0].keypoints
    measured = {"head": 0.53, "shoulder": 0.60, "elbow": 0.87, "wrist": 1.26, "hip": 0.54, "knee": 0.64,
                "ankle": 0.69}     # the videos through MoveNet at 320x240 (docs/method.md)
    jit = _hf_jitter(kp, 30.0, 32.0)
    for j, name in enumerate(COCO.joints):
        assert jit[j] == pytest.approx(measured[joint_kind(name)], rel=0.3), name
    person = ~(kp[..., 2] > 0).any(1)
    assert person.mean() == pytest.approx(0.04, abs=0.015)
    found = kp[~person]
    for j, name in enumerate(COCO.joints):
        kind = joint_kind(name)
        share = 1 - (found[:, j, 2] > 0).mean()
        assert share == pytest.approx(MOVENET["dropout"][kind], abs=0.5 * MOVENET["dropout"][kind] + 0.004), name
        s = found[found[:, j, 2] > 0, j, 2]
        assert s.min() > 0.2 and s.max() <= 1.0
        assert s.mean() == pytest.approx(MOVENET["score_mean"][kind], abs=0.03), name


def test_noise_is_the_same_in_seconds_at_any_frame_rate():
    runs = {}
    for fps in (15.0, 30.0):
        kp = PoseNetworkNoise(difficulty=2.0, random_state=1).transform(
            [still_person(frames=int(600 * fps), fps=fps)])[0].tracks[0].keypoints
        wrist = kp[:, COCO.index("l_wrist"), 2] > 0
        edges = np.diff(np.r_[0, (~wrist).astype(int), 0])
        lengths = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        person = ~(kp[..., 2] > 0).any(1)
        ok = ~person & (kp[:, COCO.index("nose"), 2] > 0)
        runs[fps] = ((~wrist).mean(), lengths.mean() / fps if fps == 30.0 else None,
                     np.nanstd(kp[ok, COCO.index("nose"), 0]))
    assert runs[15.0][0] == pytest.approx(runs[30.0][0], rel=0.2)
    assert runs[15.0][2] == pytest.approx(runs[30.0][2], rel=0.2)    # position error per frame: fps-free


def test_difficulty_scales_the_errors_and_zero_leaves_the_skeleton_alone():
    seq = still_person(frames=3000)
    clean = PoseNetworkNoise(difficulty=0.0).transform([seq])[0].tracks[0].keypoints
    np.testing.assert_array_equal(clean, seq.tracks[0].keypoints)
    err = {}
    for d in (1.0, 2.0):
        kp = PoseNetworkNoise(difficulty=d, random_state=2).transform([seq])[0].tracks[0].keypoints
        ok = kp[..., 2] > 0
        err[d] = (np.nanmedian(np.abs(kp[..., :2] - seq.tracks[0].keypoints[..., :2])), 1 - ok.mean())
    assert err[2.0][0] > 1.5 * err[1.0][0] and err[2.0][1] > 3 * err[1.0][1]


def test_noise_keeps_missing_joints_missing_and_stays_in_the_image():
    seq = still_person(frames=300, torso_px=60)
    kp = seq.tracks[0].keypoints
    kp[::3, COCO.index("l_wrist")] = (np.nan, np.nan, 0.0)
    kp[:, COCO.index("r_ankle"), 1] = 239.5      # at the bottom edge
    out = PoseNetworkNoise(difficulty=1.5, random_state=3).transform([seq])[0].tracks[0].keypoints
    assert (out[::3, COCO.index("l_wrist"), 2] == 0).all()
    lost = out[..., 2] == 0
    assert np.isnan(out[lost, :2]).all() and np.isfinite(out[~lost, :2]).all()
    assert (out[~lost, 1] < 240).all() and (out[~lost, 0] >= 0).all()
    assert np.isfinite(seq.tracks[0].keypoints[1, COCO.index("l_wrist"), 0])   # input untouched


def test_noise_works_on_every_joint_set_by_joint_kind():
    assert [joint_kind(n) for n in ("l_hand_tip", "r_thumb", "l_hand", "l_foot", "spine_shoulder", "neck", "nose",
                                    "hip_centre", "l_hip", "head", "l_shoulder")] == [
        "wrist", "wrist", "wrist", "ankle", "torso", "torso", "head", "torso", "hip", "head", "shoulder"]
    view = CameraView(rotation=np.eye(3), position=np.zeros(3), size=(320, 240), focal=280.0)
    img = VirtualCameras.render(standing_person(frames=600), view)
    out = PoseNetworkNoise(difficulty=1.5, random_state=0).transform([img])[0]
    kp = out.tracks[0].keypoints
    wrists = [NTU.index(n) for n in ("l_wrist", "r_wrist", "l_hand", "r_hand")]
    spine = [NTU.index(n) for n in ("spine_base", "spine_mid")]
    assert (kp[:, wrists, 2] == 0).mean() > (kp[:, spine, 2] == 0).mean()
    assert out.meta["pose_noise"] is True and out.segments == img.segments


def test_noise_is_deterministic_and_refuses_bad_input():
    seq = still_person(frames=100)
    a = PoseNetworkNoise(random_state=7).transform([seq])[0].tracks[0].keypoints
    b = PoseNetworkNoise(random_state=7).transform([seq])[0].tracks[0].keypoints
    c = PoseNetworkNoise(random_state=8).transform([seq])[0].tracks[0].keypoints
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(c))
    with pytest.raises(ValueError, match="image-space"):
        PoseNetworkNoise().transform([standing_person()])
    with pytest.raises(ValueError, match="joint kind"):
        PoseNetworkNoise(profile={"jitter_px": {"elbows": 1.0}}).transform([seq])
    with pytest.raises(ValueError, match="unknown entry"):
        PoseNetworkNoise(profile={"blur": {}}).transform([seq])
    with pytest.raises(ValueError, match="difficulty"):
        PoseNetworkNoise(difficulty=(2.0, 1.0)).transform([seq])
