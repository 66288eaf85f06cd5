"""Letterbox geometry: sizes, padding to multiples, and the exact inverse mapping."""
import cv2
import numpy as np
import pytest

from gesturelets.inference.geometry import (check_frame, fit_frame, fit_size, letterbox, oriented_size, padded_size,
                                            plan_letterbox)


@pytest.mark.parametrize("src,box,expected", [
    ((1920, 1080), (320, 240), (320, 180)),
    ((640, 480), (320, 240), (320, 240)),
    ((1088, 1920), (320, 240), (136, 240)),
    ((100, 80), (320, 240), (300, 240)),
    ((640, 425), (320, 240), (320, 212)),
])
def test_fit_size_keeps_aspect(src, box, expected):
    assert fit_size(*src, *box) == expected


def test_padding_to_network_multiples():
    assert padded_size(320, 240, 32) == (320, 256)
    assert padded_size(320, 180, 32) == (320, 192)
    assert padded_size(320, 240, 16) == (320, 240)
    lb = plan_letterbox(640, 480, (320, 240), 32)
    assert (lb.resized_width, lb.resized_height, lb.tensor_width, lb.tensor_height) == (320, 240, 320, 256)
    assert (lb.pad_x, lb.pad_y) == (0, 8)
    img, lb = letterbox(np.full((480, 640, 3), 200, np.uint8), (320, 240), 32)
    assert img.shape == (256, 320, 3)
    assert (img[:8] == 0).all() and (img[-8:] == 0).all() and (img[8:-8] == 200).all()


@pytest.mark.parametrize("w,h,size,multiple,centre", [
    (640, 480, (320, 240), 32, True), (1920, 1080, (320, 240), 32, True), (1088, 1920, (320, 240), 16, False),
    (100, 80, (320, 240), 32, True), (333, 517, (432, 368), 16, True), (640, 425, (656, 368), 8, True),
])
def test_round_trip_is_exact(w, h, size, multiple, centre):
    lb = plan_letterbox(w, h, size, multiple, centre)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, w, 200), rng.uniform(0, h, 200), rng.uniform(0, 1, 200)])
    back = lb.to_original(lb.to_tensor(pts))
    np.testing.assert_allclose(back, pts, rtol=0, atol=1e-9)
    # the frame's corners land on the resized area's corners inside the tensor
    corners = lb.to_tensor(np.array([[0.0, 0.0], [w, h]]))
    np.testing.assert_allclose(corners, [[lb.pad_x, lb.pad_y], [lb.pad_x + lb.resized_width, lb.pad_y + lb.resized_height]])
    nan = lb.to_original(np.array([[np.nan, np.nan, 0.0]]))
    assert np.isnan(nan[0, :2]).all() and nan[0, 2] == 0


@pytest.mark.parametrize("w,h", [(1920, 1080), (1768, 994), (640, 480), (200, 150), (1088, 1920), (1000, 700)])
def test_image_content_maps_back_to_original_pixels(w, h):
    """A blob drawn at a known place is found, after letterboxing, where the inverse mapping says."""
    cx, cy = 0.37 * w + 0.3, 0.61 * h - 0.2
    yy, xx = np.mgrid[0:h, 0:w] + 0.5          # pixel centres, continuous coordinates
    sigma = 0.03 * max(w, h)
    blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma ** 2))
    frame = np.repeat((blob * 255).astype(np.uint8)[..., None], 3, axis=2)
    img, lb = letterbox(frame, (320, 240), 32)
    g = img[..., 0].astype(np.float64)
    ty, tx = np.mgrid[0:g.shape[0], 0:g.shape[1]] + 0.5
    centroid = np.array([[(g * tx).sum() / g.sum(), (g * ty).sum() / g.sum()]])
    back = lb.to_original(centroid)[0]
    tol = 0.25 / min(lb.scale_x, lb.scale_y)   # a quarter of a tensor pixel, in original pixels
    assert abs(back[0] - cx) < tol and abs(back[1] - cy) < tol, (back, (cx, cy), tol)


def test_bad_frames():
    with pytest.raises(ValueError, match="empty frame"):
        check_frame(np.zeros((0, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="empty frame"):
        check_frame(np.zeros((10, 0, 3), np.uint8))
    with pytest.raises(ValueError, match="numpy array"):
        check_frame("frame.png")
    with pytest.raises(ValueError, match="BGR"):
        check_frame(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="empty frame"):
        fit_size(0, 10, 320, 240)
    assert check_frame(np.zeros((5, 6), np.uint8)).shape == (5, 6, 3)
    assert check_frame(np.zeros((5, 6, 4), np.uint8)).shape == (5, 6, 3)


def test_resize_happens_once_at_original_resolution():
    """A same-size frame is not resized; a big one is resized straight to the fitted size."""
    frame = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    img, lb = letterbox(frame, (320, 240), 16)
    assert img is frame or np.shares_memory(img, frame)
    big = cv2.resize(frame, (1280, 960), interpolation=cv2.INTER_NEAREST)
    img2, lb2 = letterbox(big, (320, 240), 16)
    assert img2.shape == (240, 320, 3) and lb2.scale_x == 0.25


@pytest.mark.parametrize("src,size,box,fitted", [
    ((1088, 1920), (320, 240), (240, 320), (181, 320)),
    ((1088, 1920), (240, 320), (240, 320), (181, 320)),     # the order of the two sides does not matter
    ((1920, 1080), (240, 320), (320, 240), (320, 180)),
    ((500, 500), (320, 240), (320, 240), (240, 240)),       # square: landscape
    ((319, 425), (640, 480), (480, 640), (480, 639)),       # small frames are enlarged (the models' choice)
])
def test_the_box_turns_with_the_frame(src, size, box, fitted):
    assert oriented_size(*src, size) == box
    assert fit_frame(*src, size) == fitted
    lb = plan_letterbox(*src, size, 32)
    assert (lb.resized_width, lb.resized_height) == fitted
    assert (lb.tensor_width % 32, lb.tensor_height % 32) == (0, 0)
