"""Frame sources: every kind of input, timestamps, resize-at-source, and every bad input as one
clear SourceError."""
from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from conftest import FIXTURES
from gesturelets.inference.sources import (CaptureSource, ImageFolderSource, ImageSource, SourceError,
                                           VideoFileSource, open_source)

CLIP = FIXTURES / "pose2sim_multiperson.mp4"


def frame_image(i: int, w: int = 64, h: int = 48) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : (i * 7) % w] = (10 * i % 255, 100, 200)
    return img


def test_video_file_frames_timestamps_and_size():
    with open_source(CLIP) as src:
        assert isinstance(src, VideoFileSource)
        assert (src.width, src.height, src.fps, src.frame_count) == (360, 640, 30.0, 50)
        frames = list(src)
    assert [f.index for f in frames] == list(range(50))
    assert frames[10].timestamp == pytest.approx(10 / 30)
    assert frames[0].image.shape == (640, 360, 3) and frames[0].image.dtype == np.uint8
    assert frames[0].scale == (1.0, 1.0)


def test_resize_at_source_keeps_aspect_and_reports_scale():
    # The portrait clip fits the processing size turned portrait (240x320), not 320x240.
    with open_source(str(CLIP), resize=(320, 240)) as src:
        assert src.output_size == (180, 320)
        frame = next(iter(src))
        assert (src.width, src.height) == (360, 640)  # still the original size
    assert frame.image.shape == (320, 180, 3)
    assert frame.scale == pytest.approx((2.0, 2.0))
    # Never enlarges.
    with open_source(CLIP, resize=(1000, 1000)) as src:
        assert next(iter(src)).image.shape == (640, 360, 3)


def test_image_and_folder_in_natural_order_with_mixed_files(tmp_path, caplog):
    for i in (1, 2, 10):
        cv2.imwrite(str(tmp_path / f"frame{i}.png"), frame_image(i))
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "clip.json").write_text("{}")
    (tmp_path / "sub").mkdir()
    with caplog.at_level(logging.WARNING):
        src = open_source(tmp_path, fps=10)
    assert isinstance(src, ImageFolderSource)
    assert "skipped 2 non-image file(s)" in caplog.text
    assert [p.name for p in src.files] == ["frame1.png", "frame2.png", "frame10.png"]
    frames = list(src)
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 0.1, 0.2])
    np.testing.assert_array_equal(frames[2].image, frame_image(10))
    single = open_source(tmp_path / "frame2.png")
    assert isinstance(single, ImageSource) and single.frame_count == 1
    assert len(list(single)) == 1


def test_folder_skips_undecodable_images_and_resizes_odd_sizes(tmp_path, caplog):
    cv2.imwrite(str(tmp_path / "a.png"), frame_image(1))
    (tmp_path / "b.png").write_bytes(b"garbage, not a png")
    cv2.imwrite(str(tmp_path / "c.png"), frame_image(3, 128, 96))
    with caplog.at_level(logging.WARNING):
        frames = list(open_source(tmp_path))
    assert len(frames) == 2
    assert frames[1].image.shape == (48, 64, 3)
    assert "could not be decoded" in caplog.text and "resizing" in caplog.text


def one_line(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg and msg
    return msg


def test_missing_paths(tmp_path):
    with pytest.raises(SourceError) as e:
        open_source(tmp_path / "nope.mp4")
    assert "no such file" in one_line(e)
    with pytest.raises(SourceError, match="empty path"):
        open_source("")


def test_empty_folder_and_folder_without_images(tmp_path):
    with pytest.raises(SourceError) as e:
        open_source(tmp_path)
    assert "no images in folder" in one_line(e) and "empty" in str(e.value)
    (tmp_path / "a.txt").write_text("x")
    (tmp_path / "b.csv").write_text("x")
    with pytest.raises(SourceError, match="2 files, none of them an image"):
        open_source(tmp_path)


def test_zero_size_and_unreadable_images(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(SourceError) as e:
        open_source(tmp_path / "empty.png")
    assert "empty file (0 bytes)" in one_line(e)
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8 definitely not a jpeg")
    with pytest.raises(SourceError, match="not a readable image"):
        open_source(tmp_path / "bad.jpg")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(SourceError, match="empty file"):
        open_source(tmp_path / "empty.mp4")


def test_unreadable_and_truncated_videos(tmp_path):
    data = CLIP.read_bytes()
    (tmp_path / "text.mp4").write_text("hello, I am not a video")
    with pytest.raises(SourceError) as e:
        open_source(tmp_path / "text.mp4")
    assert "not a readable video" in one_line(e)
    # The fixture has its index first (faststart): cut in half, it opens but ends early.
    (tmp_path / "half.mp4").write_bytes(data[: len(data) // 2])
    src = open_source(tmp_path / "half.mp4")
    with pytest.raises(SourceError) as e:
        for _ in src:
            pass
    assert "truncated" in one_line(e) and "of its 50 frames" in str(e.value)
    # Non-strict: the frames that decoded, and a warning.
    got = sum(1 for _ in open_source(tmp_path / "half.mp4", strict=False))
    assert 0 < got < 50
    # Only the first few hundred bytes: cannot even open.
    (tmp_path / "stub.mp4").write_bytes(data[:300])
    with pytest.raises(SourceError, match="not a readable video|no decodable frames"):
        open_source(tmp_path / "stub.mp4")


def test_zero_size_frame_from_a_source_is_an_error():
    class Broken(VideoFileSource):
        def _frames(self):
            yield 0.0, np.zeros((0, 0, 3), np.uint8)

    src = Broken(CLIP)
    with pytest.raises(SourceError) as e:
        list(src)
    assert "frame 0 is empty (0x0 pixels)" in one_line(e)


def test_webcam_and_url_that_do_not_exist_fail_cleanly():
    with pytest.raises(SourceError, match="cannot open camera"):
        open_source(97)
    with pytest.raises(SourceError, match="cannot open camera"):
        open_source("98")
    with pytest.raises(SourceError) as e:
        CaptureSource("rtsp://user:secret@127.0.0.1:1/none", open_timeout_s=2)
    assert "secret" not in one_line(e) and "cannot open stream" in str(e.value)


def test_http_url_to_a_real_video(tmp_path):
    """An http:// URL goes through OpenCV's FFmpeg like a camera stream (served locally)."""
    import functools
    import http.server
    import threading

    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(FIXTURES))
    handler.log_message = lambda *a, **k: None  # type: ignore[attr-defined]
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/{CLIP.name}"
        with open_source(url, resize=(180, 320)) as src:
            assert src.live and src.frame_count is None
            frames = [f for _, f in zip(range(5), src)]
        assert [f.index for f in frames] == list(range(5))
        assert frames[0].image.shape == (320, 180, 3)
        assert all(b.timestamp >= a.timestamp for a, b in zip(frames, frames[1:]))
    finally:
        server.shutdown()
        server.server_close()
