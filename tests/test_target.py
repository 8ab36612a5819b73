"""Loading pictures: formats, bit depths, channels, alpha on white, orientation and resampling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from paintcam.base.errors import InputError, ResourceError
from paintcam.plan.target import load_gray, make_target


def gradient(h=40, w=60):
    return np.tile(np.linspace(0, 1, w), (h, 1))


@pytest.mark.parametrize("ext, dtype, scale", [(".png", np.uint8, 255), (".png", np.uint16, 65535),
                                               (".tif", np.uint8, 255), (".tif", np.uint16, 65535),
                                               (".jpg", np.uint8, 255)])
def test_gray_formats_and_depths(tmp_path, ext, dtype, scale):
    g = gradient()
    f = tmp_path / f"g{ext}"
    cv2.imwrite(str(f), np.round(g * scale).astype(dtype))
    loaded = load_gray(f)
    tol = 0.03 if ext == ".jpg" else 0.5 / scale + 1e-6
    assert loaded.shape == g.shape and np.abs(loaded - g).max() <= tol


def test_rgb_uses_luma_and_rgba_composites_on_white(tmp_path):
    bgr = np.zeros((10, 10, 3), np.uint8)
    bgr[..., 2] = 255  # pure red
    cv2.imwrite(str(tmp_path / "red.png"), bgr)
    assert load_gray(tmp_path / "red.png") == pytest.approx(np.full((10, 10), 0.299), abs=1e-6)
    bgra = np.zeros((10, 10, 4), np.uint16)  # black, 16 bit, alpha ramps 0 -> 1 across columns
    bgra[..., 3] = np.round(np.linspace(0, 1, 10) * 65535).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    g = load_gray(tmp_path / "a.png")
    np.testing.assert_allclose(g[0], 1 - np.linspace(0, 1, 10), atol=1e-4)  # transparent = white paper


def test_target_is_one_minus_gray_with_row_zero_at_the_bottom():
    g = np.ones((20, 30), np.float32)
    g[0, :] = 0.0  # the picture's top row is black
    t = make_target(g, 30.0, 1.0)
    assert t.intensity.shape == (20, 30)
    assert t.intensity[-1].min() == 1.0 and t.intensity[0].max() == 0.0  # top row -> last row (y up)
    assert (t.width_mm, t.height_mm) == (30.0, 20.0)


def test_resampling_follows_width_and_aspect():
    g = gradient(40, 60).astype(np.float32)
    t = make_target(g, 300.0, 2.0)   # 300 mm wide at 2 px/mm
    assert t.intensity.shape == (400, 600)
    assert t.height_mm == pytest.approx(200.0)
    np.testing.assert_allclose(t.intensity.mean(), 1 - g.mean(), atol=0.01)
    small = make_target(g, 30.0, 1.0)
    assert small.intensity.shape == (20, 30)


@pytest.mark.parametrize("content, message", [(b"", "empty"), (b"hello, not a picture", "not a readable")])
def test_bad_files(tmp_path, content, message):
    f = tmp_path / "x.png"
    f.write_bytes(content)
    with pytest.raises(InputError, match=message):
        load_gray(f)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_gray(tmp_path / "nope.png")
    with pytest.raises(InputError, match="not a file"):
        load_gray(tmp_path)


def test_absurd_size_is_refused_before_any_work():
    with pytest.raises(ResourceError, match="GiB"):
        make_target(np.zeros((10, 10), np.float32), 1e6, 10.0)
    with pytest.raises(InputError, match="--width-mm"):
        make_target(np.zeros((10, 10), np.float32), float("nan"), 1.0)


def test_truncated_png_is_not_an_image(tmp_path):
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.full((64, 64), 128, np.uint8))
    cut = tmp_path / "cut.png"
    cut.write_bytes(good.read_bytes()[:40])
    with pytest.raises(InputError, match="not a readable PNG"):
        load_gray(cut)


def test_unreadable_file(tmp_path, monkeypatch):
    f = tmp_path / "locked.png"
    f.write_bytes(b"\x89PNG....")

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    import paintcam.plan.target

    monkeypatch.setattr(paintcam.plan.target, "open", denied, raising=False)
    with pytest.raises(InputError, match="cannot be read \\(Permission denied\\)"):
        load_gray(f)
