"""Bad pictures and bad output folders (issue 17): one line naming the input, a non-zero exit, nothing written;
and pictures the way they are shown: the EXIF orientation honoured, 16-bit kept at 16 bits."""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.base import decode_image
from paintcam.cli import main
from paintcam.plan import load_gray

FAST = ("--strokes-mm", "16,6", "--no-motion", "-q")


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("paintcam: error: ") and "Traceback" not in err
    return lines[0]


def listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else b"" for p in sorted(folder.rglob("*"))}


# --- files with a header that claims a size -----------------------------------------------------------------


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def png_header(w: int, h: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(b"IEND", b"")


def jpeg_header(w: int, h: int) -> bytes:
    sof = struct.pack(">BHHB", 8, h, w, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + b"\xff\xc0" + struct.pack(">H", len(sof) + 2) + sof + b"\xff\xd9"


def tiff_header(w: int, h: int) -> bytes:
    entries = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 1), (273, 4, 1, 0),
               (277, 3, 1, 1), (278, 4, 1, h), (279, 4, 1, 0)]
    out = b"II*\0" + struct.pack("<IH", 8, len(entries))
    for tag, kind, n, v in entries:
        out += struct.pack("<HHI", tag, kind, n) + (struct.pack("<HH", v, 0) if kind == 3 else struct.pack("<I", v))
    return out + struct.pack("<I", 0)


def bmp_header(w: int, h: int) -> bytes:
    return b"BM" + struct.pack("<IHHI", 54, 0, 0, 54) + struct.pack("<IiiHHIIiiII", 40, w, h, 1, 24, 0, 0, 0, 0, 0, 0)


def gif_header(w: int, h: int) -> bytes:
    return b"GIF89a" + struct.pack("<HHBBB", w, h, 0, 0, 0) + b";"


def webp_header(w: int, h: int) -> bytes:
    vp8x = b"VP8X" + struct.pack("<I", 10) + b"\0\0\0\0" + (w - 1).to_bytes(3, "little") + (h - 1).to_bytes(3, "little")
    return b"RIFF" + struct.pack("<I", 4 + len(vp8x)) + b"WEBP" + vp8x


HUGE = [("png", png_header, 200_000), ("jpg", jpeg_header, 65_000), ("tif", tiff_header, 200_000),
        ("bmp", bmp_header, 200_000), ("gif", gif_header, 65_000), ("webp", webp_header, 200_000)]


@pytest.mark.parametrize("ext, header, side", HUGE, ids=[h[0] for h in HUGE])
def test_huge_header_is_refused_before_decoding(tmp_path, capsys, ext, header, side):
    f = tmp_path / f"huge.{ext}"
    f.write_bytes(header(side, side))
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", f, "-o", out, *FAST)
    line = one_line(err)
    assert code == 2
    assert f"image '{f}'" in line and f"{side}x{side} px" in line and "at most 1,074 Mpx" in line
    assert not out.exists()


def test_picture_too_big_for_the_memory_is_refused_before_decoding(tmp_path, capsys, monkeypatch):
    import paintcam.base.images

    monkeypatch.setattr(paintcam.base.images, "available_memory_bytes", lambda: 2**30)
    f = tmp_path / "big.png"
    f.write_bytes(png_header(20_000, 20_000))
    code, _, err = run(capsys, "plan", f, "-o", tmp_path / "job", *FAST)
    line = one_line(err)
    assert code == 3
    assert f"image '{f}': 20000x20000 px needs about" in line and "GiB to read, but only 1.0 GiB" in line
    assert not (tmp_path / "job").exists()


def test_decoder_error_names_the_file(tmp_path, capsys, monkeypatch):
    import paintcam.base.images

    def fails(*args):
        raise cv2.error("OpenCV(5.1.0) loadsave.cpp:80: error: (-215:Assertion failed) something in 'f'")

    monkeypatch.setattr(paintcam.base.images.cv2, "imdecode", fails)
    f = tmp_path / "pic.png"
    cv2.imwrite(str(f), np.full((20, 20), 128, np.uint8))
    code, _, err = run(capsys, "plan", f, "-o", tmp_path / "job", *FAST)
    assert code == 2 and f"image '{f}': cannot be decoded as PNG (" in one_line(err)
    assert not (tmp_path / "job").exists()


def test_truncated_header_names_the_format(tmp_path, capsys):
    f = tmp_path / "cut.jpg"
    f.write_bytes(b"\xff\xd8\xff\xe0\x00\x10JF")
    code, _, err = run(capsys, "plan", f, "-o", tmp_path / "job", *FAST)
    assert code == 2 and f"image '{f}': not a readable JPEG image" in one_line(err)


# --- NaN and infinity --------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape, bad, value, words", [
    ((40, 40), np.s_[:, :], np.nan, "1600 of 1600 pixels are NaN or infinite (the first at row 0, column 0)"),
    ((40, 40), np.s_[3, 5], -np.inf, "1 of 1600 pixels is NaN or infinite (the first at row 3, column 5)"),
    ((20, 30, 3), np.s_[7, 2:4, 1], np.nan, "2 of 600 pixels are NaN or infinite (the first at row 7, column 2)"),
], ids=["all-nan", "one-inf", "rgb-one-channel"])
def test_non_finite_float_pixels_are_refused(tmp_path, capsys, shape, bad, value, words):
    img = np.full(shape, 0.5, np.float32)
    img[bad] = value
    f = tmp_path / "float.tif"
    assert cv2.imwrite(str(f), img)
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", f, "-o", out, *FAST)
    line = one_line(err)
    assert code == 2 and f"image '{f}': {words}" in line
    assert not out.exists()


# --- EXIF orientation --------------------------------------------------------------------------------------


def _exif(tag: int, little: bool = False) -> bytes:
    e = "<" if little else ">"
    return ((b"II*\0" if little else b"MM\0*") + struct.pack(e + "IH", 8, 1)
            + struct.pack(e + "HHIHH", 0x0112, 3, 1, tag, 0) + struct.pack(e + "I", 0))


def jpeg_with(img: np.ndarray, tag: int, little: bool = False) -> bytes:
    data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    body = b"Exif\0\0" + _exif(tag, little)
    return data[:2] + b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body + data[2:]


def png_with(img: np.ndarray, tag: int) -> bytes:
    data = cv2.imencode(".png", img)[1].tobytes()
    return data[:33] + _chunk(b"eXIf", _exif(tag)) + data[33:]  # after IHDR


def tiff_with(img: np.ndarray, tag: int) -> bytes:
    h, w = img.shape
    entries = [(256, 3, w), (257, 3, h), (258, 3, 8), (259, 3, 1), (262, 3, 1), (273, 4, 0), (274, 3, tag),
               (277, 3, 1), (278, 3, h), (279, 4, w * h)]
    out = b"MM\0*" + struct.pack(">IH", 8, len(entries))
    for t, kind, v in entries:
        v = 8 + 2 + 12 * len(entries) + 4 if t == 273 else v
        out += struct.pack(">HHI", t, kind, 1) + (struct.pack(">HH", v, 0) if kind == 3 else struct.pack(">I", v))
    return out + struct.pack(">I", 0) + img.tobytes()


def marked(h: int = 40, w: int = 60) -> np.ndarray:
    """White; the left third black, the top quarter mid-gray: every one of the 8 orientations looks different."""
    g = np.full((h, w), 255, np.uint8)
    g[: h // 4, :] = 128
    g[:, : w // 3] = 0
    return g


@pytest.mark.parametrize("make", [jpeg_with, png_with, tiff_with], ids=["jpeg", "png-eXIf", "tiff"])
def test_every_exif_orientation_is_shown_as_opencv_shows_it(tmp_path, make):
    img = marked()
    for tag in range(1, 9):
        f = tmp_path / f"o{tag}"
        f.write_bytes(make(img, tag))
        shown = cv2.imdecode(np.fromfile(f, np.uint8), cv2.IMREAD_GRAYSCALE)  # OpenCV applies the tag here
        got = load_gray(f)
        assert got.shape == shown.shape, tag
        assert np.abs(got * 255 - shown).max() < 1.0, tag


def test_little_endian_exif_and_the_orientation_entry(tmp_path):
    p = decode_image(jpeg_with(marked(), 8, little=True), "x.jpg")
    assert p.pixels.shape == (60, 40) and p.orientation_report() == {
        "exif_tag": 8, "applied": "rotated 90 degrees counter-clockwise"}
    plain = decode_image(cv2.imencode(".png", marked())[1].tobytes(), "x.png")
    assert plain.orientation_report()["exif_tag"] is None


# orientation -> (target.png shape, where the dark third is): the picture's left third is dark when stored
SHOWN = {1: ((40, 60), "left"), 3: ((40, 60), "right"), 6: ((60, 40), "top"), 8: ((60, 40), "bottom")}


@pytest.mark.parametrize("tag", sorted(SHOWN))
def test_planned_target_follows_the_orientation(tmp_path, capsys, tag):
    g = np.full((40, 60), 255, np.uint8)
    g[:, :20] = 0
    f = tmp_path / "photo.jpg"
    f.write_bytes(jpeg_with(g, tag))
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", f, "-o", out, *FAST)
    assert code == 0, err
    target = cv2.imread(str(out / "target.png"), cv2.IMREAD_UNCHANGED)  # value/65535 = intensity, row 0 = top
    shape, side = SHOWN[tag]
    assert target.shape == shape
    edge = {"left": target[:, :5], "right": target[:, -5:], "top": target[:5], "bottom": target[-5:]}
    opposite = {"left": "right", "right": "left", "top": "bottom", "bottom": "top"}[side]
    assert edge[side].mean() > 0.95 * 65535 and edge[opposite].mean() < 0.05 * 65535
    report = json.loads((out / "report.json").read_text())
    assert report["image_orientation"]["exif_tag"] == tag
    assert report["image_orientation"]["applied"].startswith(
        {1: "none", 3: "rotated 180", 6: "rotated 90 degrees clockwise", 8: "rotated 90 degrees counter"}[tag])


def test_sixteen_bit_png_stays_sixteen_bit(tmp_path, capsys):
    ramp = (30000 + np.arange(40 * 30)).reshape(40, 30).astype(np.uint16)  # levels 1/65535 apart
    f = tmp_path / "deep.png"
    f.write_bytes(png_with(ramp, 6))  # turned too: still 16 bits
    g = load_gray(f)
    np.testing.assert_allclose(g * 65535, np.rot90(ramp, -1), atol=0.02)
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", f, "-o", out, *FAST)
    assert code == 0, err
    target = cv2.imread(str(out / "target.png"), cv2.IMREAD_UNCHANGED)
    assert target.dtype == np.uint16 and target.shape == (30, 40)
    assert np.abs(target.astype(int) - (65535 - np.rot90(ramp, -1).astype(int))).max() <= 1
    assert len(np.unique(target)) == ramp.size  # no two 16-bit levels merged


# --- output folders ----------------------------------------------------------------------------------------


@pytest.fixture
def picture(tmp_path: Path) -> Path:
    g = np.full((40, 50), 230, np.uint8)
    cv2.circle(g, (20, 20), 12, 60, -1)
    f = tmp_path / "pic.png"
    cv2.imwrite(str(f), g)
    return f


@pytest.mark.parametrize("command", [["plan", "{pic}"], ["run", "{pic}"], ["demo"], ["calibrate", "m.toml"]])
def test_empty_output_path_is_refused(tmp_path, capsys, monkeypatch, picture, command):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    args = [a.format(pic=picture) for a in command]
    code, _, err = run(capsys, *args, "-o", "", *(FAST if command[0] == "plan" else ["-q"]))
    line = one_line(err)
    assert code == 2 and "'-o' / '--out'" in line and "the path is empty" in line
    assert os.listdir(cwd) == []


def test_missing_output_path_is_refused(capsys, picture):
    code, _, err = run(capsys, "plan", picture, "-q")
    assert code == 2 and "Missing option '-o' / '--out'" in one_line(err)


@pytest.mark.parametrize("command", [["plan", "{pic}", *FAST], ["run", "{pic}", "-q"], ["demo", "-q"]])
def test_folder_of_other_files_is_refused_without_force(tmp_path, capsys, picture, command):
    out = tmp_path / "photos"
    (out / "holiday").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "report.json").write_text('{"not": "paintcam"}')
    before = listing(out)
    code, _, err = run(capsys, *[a.format(pic=picture) for a in command], "-o", out)
    line = one_line(err)
    assert code == 2
    assert (f"output '{out}': holds files that are not a paintcam job's (holiday, notes.txt, report.json)" in line
            and "--force" in line)
    assert listing(out) == before


def test_force_writes_beside_other_files_and_a_job_folder_is_reused(tmp_path, capsys, picture):
    out = tmp_path / "mixed"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code, _, err = run(capsys, "plan", picture, "-o", out, *FAST, "--force")
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "mine" and (out / "report.json").exists()
    code, _, err = run(capsys, "plan", picture, "-o", out, *FAST)  # now a paintcam job: no --force needed
    assert code == 0, err


@pytest.mark.parametrize("command", [["plan", "{pic}", *FAST], ["run", "{pic}", "-q"], ["demo", "-q"],
                                     ["calibrate", "m.toml"]])
def test_output_paths_are_checked_before_any_work(tmp_path, capsys, picture, monkeypatch, command):
    args = [a.format(pic=picture) for a in command]
    a_file = tmp_path / "a.txt"
    a_file.write_text("x")
    code, _, err = run(capsys, *args, "-o", a_file)
    assert code == 2 and f"output '{a_file}': exists and is not a folder" in one_line(err)
    code, _, err = run(capsys, *args, "-o", a_file / "job")
    assert code == 2 and f"output '{a_file / 'job'}': cannot be created: '{a_file}' is not a folder" in one_line(err)

    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access

    def access(path, mode):  # as for a user without write permission there (tests may run as root)
        return real(path, mode) and not (Path(path) == locked and mode & os.W_OK)

    monkeypatch.setattr(os, "access", access)
    code, _, err = run(capsys, *args, "-o", locked / "new" / "job")
    assert code == 2 and f"cannot be created: '{locked}' is not writable" in one_line(err)
    code, _, err = run(capsys, *args, "-o", locked)
    assert code == 2 and f"output '{locked}': the folder is not writable" in one_line(err)
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "locked", "pic.png"] and os.listdir(locked) == []


def test_a_video_larger_than_the_memory_is_refused_by_its_header(tmp_path, monkeypatch):
    """A video is a pixel bomb of its kind (frames x width x height, held as float32): refused by its
    header's size before a frame is read, in one line naming the file."""
    import paintcam.calibrate.video as video
    from paintcam.base import ResourceError
    from paintcam.calibrate.manifest import Tone, VideoEntry

    f = tmp_path / "burst.avi"
    out = cv2.VideoWriter(str(f), cv2.VideoWriter_fourcc(*"MJPG"), 8, (64, 48), False)
    for k in range(10):
        out.write(np.full((48, 64), 20 * k, np.uint8))
    out.release()
    entry = VideoEntry("burst.avi", f, 100.0, 8.0, 1.0, Tone(), None, ())
    assert video.read_video(entry).shape == (10, 48, 64)
    # 10 frames of 64 x 48 float32 = 123 kB: with 200 kB available (half of it the budget) it is refused
    monkeypatch.setattr(video, "available_memory_bytes", lambda: 200_000)
    with pytest.raises(ResourceError, match=r"burst.avi': 10 frames of 64 x 48 px need about"):
        video.read_video(entry)
