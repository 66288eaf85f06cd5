"""Browser-playable copies of uploaded videos: what plays as it is (by its streams, not its name), the
VP9 WebM copy of what does not (one frame per frame, at the skeleton file's rate), and over real HTTP
an AVI upload whose video endpoint serves the copy while an MP4 is served as uploaded."""
from __future__ import annotations

import pytest

from conftest import FIXTURES, make_avi
from gesturelets.app.media import browser_video, make_browser_copy, probe
from service_fixtures import wait_job

MP4 = FIXTURES / "sports2d_4x3.mp4"   # H.264, 60 frames, 640x480, 30 fps


def _frames(path):
    import av
    with av.open(str(path)) as c:
        return sum(1 for _ in c.decode(c.streams.video[0]))


def test_what_plays_is_told_by_the_streams_not_the_name(tmp_path):
    assert browser_video(MP4) == "video/mp4"
    disguised = tmp_path / "really-mp4.avi"
    disguised.write_bytes(MP4.read_bytes())
    assert browser_video(disguised) == "video/mp4"
    avi = make_avi(MP4, tmp_path / "clip.avi")
    assert probe(avi).codec == "mpeg4" and browser_video(avi) is None
    from gesturelets.app.media import VideoInfo
    assert VideoInfo("mp4", "vp9", "yuv420p", 640, 480).media_type == "video/mp4"   # what sports2d's demo is
    assert VideoInfo("mp4", "h264", "yuv422p", 640, 480).media_type is None
    assert VideoInfo("matroska", "h264", "yuv420p", 640, 480).media_type is None
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video" * 100)
    assert browser_video(junk) is None


def test_the_copy_is_vp9_webm_frame_for_frame(tmp_path):
    avi = make_avi(MP4, tmp_path / "clip.avi")
    seen = []
    out = make_browser_copy(avi, tmp_path / "browser.webm", fps=30.0, frames=60,
                            progress=lambda done, total: seen.append((done, total)))
    info = probe(out)
    assert (info.container, info.codec, info.width, info.height) == ("webm", "vp9", 640, 480)
    assert browser_video(out) == "video/webm" and _frames(out) == 60 and seen[-1] == (60, 60)
    import av
    with av.open(str(out)) as c:
        assert abs(float(c.duration) / 1e6 - 2.0) < 0.05   # 60 frames at 30 fps
    assert not list(tmp_path.glob(".*tmp"))


def test_an_avi_upload_plays_through_its_copy_an_mp4_as_uploaded(live_server, tmp_path):
    avi = make_avi(MP4, tmp_path / "old-camera.avi")
    with live_server.client(timeout=60) as http:
        for path, media, same in ((avi, "video/webm", False), (MP4, "video/mp4", True)):
            r = http.post("/api/clips", files={"file": (path.name, path.read_bytes(), "application/octet-stream")})
            assert r.status_code == 202, r.text
            job = wait_job(http, r.json()["job"]["id"], timeout=180)
            assert job["state"] == "succeeded", job
            clip = http.get(f"/api/clips/{r.json()['clip']['id']}").json()
            assert clip["has_video"] and clip["frames"] == 60
            video = http.get(f"/api/clips/{clip['id']}/video")
            assert video.status_code == 200 and video.headers["content-type"] == media
            assert (video.content == path.read_bytes()) is same
            part = http.get(f"/api/clips/{clip['id']}/video", headers={"Range": "bytes=0-99"})
            assert part.status_code == 206 and len(part.content) == 100
            if not same:
                copy = tmp_path / "served.webm"
                copy.write_bytes(video.content)
                assert probe(copy).codec == "vp9" and _frames(copy) == 60
