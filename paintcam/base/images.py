"""Reading the user's pictures: one checked decoder that every picture paintcam reads goes through.

:func:`read_image` (a file) and :func:`decode_image` (its bytes) give a :class:`Picture`: the pixels as the
file stores them (8/16-bit or float; 1, 3 or 4 channels in OpenCV's BGR(A) order), turned the way the
picture's EXIF orientation says it is shown, row 0 = top. Before a pixel is decoded the header's size is
checked against OpenCV's decoder limits and against the memory available, so that an absurd header is one
clear line, not an OpenCV assertion or an exhausted machine. A NaN or an infinity in a float picture is
refused: it has no gray value. Every failure is an :class:`InputError` (too big for this machine: a
:class:`ResourceError`) naming the file and what is wrong.

Formats: PNG, JPEG, TIFF (and BigTIFF), BMP, GIF, WebP and PNM; the EXIF orientation is read from JPEG
(APP1), TIFF (tag 274) and PNG (eXIf).
"""

from __future__ import annotations

import os
import re
import struct
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .errors import InputError, ResourceError

__all__ = ["ORIENTATIONS", "ImageHeader", "Picture", "available_memory_bytes", "check_image_file",
           "decode_image", "image_header", "read_image"]

# Memory to read one pixel beyond the decoded pixel itself (bytes): the float32 copy of up to 4 channels that
# paintcam.plan.load_gray makes (16), its gray result and the luma's temporaries (16).
READ_BYTES_PER_PIXEL = 32

# EXIF orientation (TIFF tag 274): what is done to the stored pixels (row 0 = top) to show the picture.
ORIENTATIONS: dict[int, tuple[str, Callable[[np.ndarray], np.ndarray]]] = {
    1: ("none: stored upright", lambda a: a),
    2: ("mirrored left-right", lambda a: a[:, ::-1]),
    3: ("rotated 180 degrees", lambda a: a[::-1, ::-1]),
    4: ("mirrored top-bottom", lambda a: a[::-1]),
    5: ("transposed (mirrored left-right, then rotated 90 degrees counter-clockwise)", lambda a: a.swapaxes(0, 1)),
    6: ("rotated 90 degrees clockwise", lambda a: np.rot90(a, -1)),
    7: ("transversed (mirrored left-right, then rotated 90 degrees clockwise)",
        lambda a: a[::-1, ::-1].swapaxes(0, 1)),
    8: ("rotated 90 degrees counter-clockwise", lambda a: np.rot90(a, 1)),
}
_ORIENTATION_TAG = 0x0112


@dataclass(frozen=True)
class ImageHeader:
    """What a picture's header says, before any pixel is decoded."""

    format: str                     # "PNG", "JPEG", "TIFF", "BMP", "GIF", "WebP", "PNM"
    width_px: int
    height_px: int
    channels: int                   # as decoded (at most 4)
    bytes_per_sample: int           # as decoded (1, 2, 4 or 8)
    orientation: int | None = None  # the EXIF orientation tag, None if there is none
    # TIFF: where the orientation's value is, and the bytes that say 1 (OpenCV's TIFF decoder turns the picture
    # itself; with the tag set to 1 there it returns the stored pixels, and all formats are turned here alike)
    upright: tuple[int, bytes] | None = None


@dataclass(frozen=True)
class Picture:
    """A decoded picture. ``pixels``: (rows, cols) or (rows, cols, channels), BGR(A), the file's own dtype
    (uint8, uint16, float32 ...), already turned by its EXIF orientation; row 0 = top."""

    source: str
    format: str
    pixels: np.ndarray
    orientation: int | None = None  # the EXIF orientation tag as found (None: none in the file)

    def orientation_report(self) -> dict[str, Any]:
        """For report.json: the EXIF tag and what was done to the stored pixels."""
        if self.orientation is None:
            return {"exif_tag": None, "applied": "none: no EXIF orientation in the file"}
        if self.orientation not in ORIENTATIONS:
            return {"exif_tag": self.orientation,
                    "applied": f"none: {self.orientation} is not an EXIF orientation (1-8), ignored"}
        return {"exif_tag": self.orientation, "applied": ORIENTATIONS[self.orientation][0]}


def available_memory_bytes() -> int:
    """The memory this machine has available now (Linux: MemAvailable; else the physical memory), bytes."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _opencv_limits() -> tuple[int, int, int]:
    """OpenCV's decoder limits (max width, max height, max pixels), as its environment variables set them."""
    def env(name: str, default: int) -> int:
        try:
            return int(os.environ.get(name, default))
        except ValueError:
            return default

    return (env("OPENCV_IO_MAX_IMAGE_WIDTH", 1 << 20), env("OPENCV_IO_MAX_IMAGE_HEIGHT", 1 << 20),
            env("OPENCV_IO_MAX_IMAGE_PIXELS", 1 << 30))


def check_image_file(path: str | Path, what: str = "image") -> Path:
    """Refuse a picture path that does not exist, is not a file, or is empty."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{what} '{path}': no such file")
    if not path.is_file():
        raise InputError(f"{what} '{path}': not a file")
    if path.stat().st_size == 0:
        raise InputError(f"{what} '{path}': the file is empty (0 bytes)")
    return path


def read_image(path: str | Path, what: str = "image") -> Picture:
    """Read and decode the picture at ``path`` (see :func:`decode_image`); ``what`` names it in messages."""
    path = check_image_file(path, what)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise InputError(f"{what} '{path}': cannot be read ({exc.strerror})") from None
    return decode_image(data, path, what)


@contextmanager
def _c_stderr(lines: list[str]) -> Iterator[None]:
    """While decoding: what the C libraries print on file descriptor 2 (libpng's, libjpeg's and libtiff's
    complaints about a damaged file, OpenCV's log) goes into ``lines`` instead of the terminal, where it
    would stand beside paintcam's one line."""
    level = cv2.utils.logging.getLogLevel()
    try:
        saved = os.dup(2)
    except OSError:   # no descriptor 2 (a daemon): nothing to keep clean
        yield
        return
    with tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        os.dup2(sink.fileno(), 2)
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        try:
            yield
        finally:
            cv2.utils.logging.setLogLevel(level)
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read(4096).decode("utf-8", "replace")
            lines.extend(ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("["))


def decode_image(data: bytes, source: str | Path, what: str = "image") -> Picture:
    """Decode a picture file's bytes, checked: header size first, then the pixels, then their values.

    ``source`` names the file in messages. Refuses an unknown or cut-short header, a size beyond OpenCV's
    decoder limits (:class:`InputError`) or the memory available (:class:`ResourceError`), a file OpenCV
    cannot decode, and NaN or infinite pixels. Applies the EXIF orientation.
    """
    name = f"{what} '{source}'"
    header = image_header(data, name)
    w, h = header.width_px, header.height_px
    if w <= 0 or h <= 0:
        raise InputError(f"{name}: its {header.format} header gives a size of {w}x{h} px")
    max_w, max_h, max_px = _opencv_limits()
    if w > max_w or h > max_h or w * h > max_px:
        side = int(max_px**0.5)
        raise InputError(f"{name}: its header gives {w}x{h} px ({w * h / 1e6:,.0f} Mpx), more than the decoder reads "
                         f"(at most {max_px / 1e6:,.0f} Mpx, e.g. {side}x{side} px, and {max(max_w, max_h)} px a "
                         "side); scale the picture down")
    need = w * h * (header.channels * header.bytes_per_sample + READ_BYTES_PER_PIXEL) + len(data)
    have = available_memory_bytes()
    if need > 0.9 * have:
        raise ResourceError(f"{name}: {w}x{h} px needs about {need / 2**30:.1f} GiB to read, but only "
                            f"{have / 2**30:.1f} GiB is available; scale the picture down")
    if header.upright is not None:
        at, one = header.upright
        data = data[:at] + one + data[at + len(one):]
    said: list[str] = []
    try:  # IMREAD_UNCHANGED: the file's depth and channels; it ignores JPEG's and PNG's EXIF orientation
        with _c_stderr(said):
            img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        reason = (str(exc).strip().splitlines() or ["OpenCV error"])[-1].strip()
        raise InputError(f"{name}: cannot be decoded as {header.format} ({reason})") from None
    if img is None or img.size == 0:
        why = f": {said[0]}" if said else ""
        raise InputError(f"{name}: not a readable {header.format} image (cut short or corrupt{why})")
    orientation = header.orientation
    if orientation in ORIENTATIONS and orientation != 1:
        img = np.ascontiguousarray(ORIENTATIONS[orientation][1](img))
    if np.issubdtype(img.dtype, np.floating):
        finite = np.isfinite(img)
        bad = ~(finite.all(axis=2) if finite.ndim == 3 else finite)
        n_bad = int(np.count_nonzero(bad))
        if n_bad:
            row, col = (int(v) for v in np.argwhere(bad)[0])
            raise InputError(f"{name}: {n_bad} of {bad.size} pixels {'is' if n_bad == 1 else 'are'} NaN or infinite "
                             f"(the first at row {row}, column {col}); a picture needs finite values")
    return Picture(str(source), header.format, img, orientation)


def image_header(data: bytes, name: str = "image") -> ImageHeader:
    """The format, size, channels, sample size and EXIF orientation from a picture's first bytes."""
    parsers = ((b"\x89PNG\r\n\x1a\n", _png), (b"\xff\xd8", _jpeg), (b"II*\x00", _tiff), (b"MM\x00*", _tiff),
               (b"II+\x00", _tiff), (b"MM\x00+", _tiff), (b"BM", _bmp), (b"GIF87a", _gif), (b"GIF89a", _gif))
    for magic, parse in parsers:
        if data.startswith(magic):
            break
    else:
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            parse = _webp
        elif re.match(rb"P[1-6]\s", data[:3]):
            parse = _pnm
        else:
            raise InputError(f"{name}: not a readable PNG, JPEG or TIFF image (nor BMP, GIF, WebP or PNM: "
                             "the file does not start like any of them)")
    try:
        return parse(data)
    except (struct.error, IndexError, KeyError, ValueError):   # KeyError: a TIFF without its size tags
        fmt = {_png: "PNG", _jpeg: "JPEG", _tiff: "TIFF", _bmp: "BMP", _gif: "GIF", _webp: "WebP", _pnm: "PNM"}[parse]
        raise InputError(f"{name}: not a readable {fmt} image (its header is cut short or corrupt)") from None


def _png(data: bytes) -> ImageHeader:
    if data[12:16] != b"IHDR":
        raise ValueError("no IHDR")
    w, h, depth, colour = struct.unpack(">IIBB", data[16:26])
    channels = {0: 1, 2: 3, 3: 4, 4: 4, 6: 4}.get(colour, 4)
    orientation = None
    pos = 8
    while pos + 8 <= len(data):  # walk the chunks (lengths only) for an eXIf
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"eXIf":
            orientation = _exif_orientation(data[pos + 8:pos + 8 + length])
            break
        if kind == b"IEND":
            break
        pos += 12 + length
    return ImageHeader("PNG", w, h, channels, 2 if depth == 16 else 1, orientation)


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg(data: bytes) -> ImageHeader:
    pos, orientation, size = 2, None, None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ValueError("not a marker")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # stand-alone markers
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: the header is over
            break
        (length,) = struct.unpack(">H", data[pos + 2:pos + 4])
        segment = data[pos + 4:pos + 2 + length]
        if marker == 0xE1 and segment.startswith(b"Exif\x00\x00") and orientation is None:
            orientation = _exif_orientation(segment[6:])
        elif marker in _SOF and size is None:
            _, h, w, components = struct.unpack(">BHHB", segment[:6])
            size = (w, h, 3 if components >= 3 else 1)
        pos += 2 + length
    if size is None:
        raise ValueError("no frame header")
    return ImageHeader("JPEG", size[0], size[1], size[2], 1, orientation)


def _ifd0(data: bytes) -> dict[int, tuple[int, int]]:
    """The first value of every entry of a TIFF's (or an EXIF block's) first directory, and where that value
    is (bytes from the block's start), by tag."""
    order = {b"II": "<", b"MM": ">"}[data[:2]]
    (magic,) = struct.unpack(order + "H", data[2:4])
    big = magic == 43
    if big:
        (offset,) = struct.unpack(order + "Q", data[8:16])
        (count,) = struct.unpack(order + "Q", data[offset:offset + 8])
        entries, size, start = "HHQ8s", 20, offset + 8
    else:
        (offset,) = struct.unpack(order + "I", data[4:8])
        (count,) = struct.unpack(order + "H", data[offset:offset + 2])
        entries, size, start = "HHI4s", 12, offset + 2
    widths = {1: "B", 3: "H", 4: "I", 16: "Q"}  # BYTE, SHORT, LONG, LONG8
    out: dict[int, tuple[int, int]] = {}
    for k in range(min(count, 4096)):
        entry = start + k * size
        tag, kind, n, value = struct.unpack(order + entries, data[entry:entry + size])
        if kind not in widths or n < 1:
            continue
        fmt = order + widths[kind]
        width = struct.calcsize(fmt)
        at = entry + size - len(value)
        if n * width > len(value):  # the values are elsewhere: the first one at the offset
            (at,) = struct.unpack(order + ("Q" if big else "I"), value)
        (first,) = struct.unpack(fmt, data[at:at + width])
        out[tag] = (first, at)
    return out


def _exif_orientation(block: bytes) -> int | None:
    try:
        return _ifd0(block).get(_ORIENTATION_TAG, (None, 0))[0]
    except (struct.error, KeyError, IndexError, ValueError):
        return None  # an unreadable EXIF block: the picture is shown as stored, as most viewers do


def _tiff(data: bytes) -> ImageHeader:
    entries = _ifd0(data)
    tags = {tag: value for tag, (value, _) in entries.items()}
    bits = tags.get(258, 1)
    bytes_per_sample = 8 if bits > 32 else 4 if bits > 16 else 2 if bits > 8 else 1
    upright = None
    if _ORIENTATION_TAG in entries:
        value, at = entries[_ORIENTATION_TAG]
        order = "little" if data[:2] == b"II" else "big"
        if int.from_bytes(data[at:at + 2], order) == value:  # a SHORT, as the standard has it
            upright = (at, (1).to_bytes(2, order))
    return ImageHeader("TIFF", tags[256], tags[257], min(tags.get(277, 1), 4), bytes_per_sample,
                       tags.get(_ORIENTATION_TAG), upright)


def _bmp(data: bytes) -> ImageHeader:
    (info,) = struct.unpack("<I", data[14:18])
    if info == 12:
        w, h, _, bits = struct.unpack("<HHHH", data[18:26])
    else:
        w, h, _, bits = struct.unpack("<iiHH", data[18:30])
    return ImageHeader("BMP", w, abs(h), 4 if bits == 32 else 3, 1)


def _gif(data: bytes) -> ImageHeader:
    w, h = struct.unpack("<HH", data[6:10])
    return ImageHeader("GIF", w, h, 4, 1)


def _webp(data: bytes) -> ImageHeader:
    chunk = data[12:16]
    if chunk == b"VP8X":
        w = 1 + int.from_bytes(data[24:27], "little")
        h = 1 + int.from_bytes(data[27:30], "little")
    elif chunk == b"VP8L":
        if data[20] != 0x2F:
            raise ValueError("bad VP8L signature")
        (bits,) = struct.unpack("<I", data[21:25])
        w, h = 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
    elif chunk == b"VP8 ":
        if data[23:26] != b"\x9d\x01\x2a":
            raise ValueError("bad VP8 start code")
        w, h = (v & 0x3FFF for v in struct.unpack("<HH", data[26:30]))
    else:
        raise ValueError("unknown WebP chunk")
    return ImageHeader("WebP", w, h, 4, 1)


def _pnm(data: bytes) -> ImageHeader:
    head = re.sub(rb"#[^\n]*", b" ", data[2:512])  # comments
    fields = head.split()
    kind = data[1:2]
    w, h = int(fields[0]), int(fields[1])
    maxval = 1 if kind in (b"1", b"4") else int(fields[2])
    return ImageHeader("PNM", w, h, 3 if kind in (b"3", b"6") else 1, 2 if maxval > 255 else 1)
