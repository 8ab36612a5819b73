"""The printed fixtures: one PNG per ArUco marker at an exact physical size, and the sheet that says where each
one goes on the wall (canvas mm, origin at the picture's bottom-left corner, +y up).

A marker image is the black ArUco square (``marker.size_mm`` on a side) in a white quiet zone one module wide
(a module is one bit: 1/6 of the side for a 4x4 dictionary, whose 4 bits sit inside a one-bit black border),
with a strip under it that names the marker (id, place, side). Cut the print along the quiet zone's edge or
not at all: only the black square's centre and side are measured, and both are exact in the file at its dpi.
"""

from __future__ import annotations

import math
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from ..base import InputError, atomic_write_bytes, write_figure, write_json
from .layout import Layout, Marker

__all__ = ["aruco_dictionary", "marker_image", "placement_lines", "write_markers"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_MM_PER_INCH = 25.4


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined dictionary called ``name`` (``"DICT_4X4_50"``)."""
    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        raise InputError(f"markers: unknown ArUco dictionary {name!r}; use one of OpenCV's DICT_* names, "
                         f"such as DICT_4X4_50")
    return cv2.aruco.getPredefinedDictionary(code)


def _modules(dictionary: cv2.aruco.Dictionary) -> int:
    """Modules across the black square: the bits and the one-bit border on each side."""
    return int(dictionary.markerSize) + 2


def marker_image(marker: Marker, dictionary: str | cv2.aruco.Dictionary, px_per_mm: float) -> np.ndarray:
    """The print of one marker: uint8 gray, row 0 at the top, ``W`` wide and ``W + label`` tall.

    ``W = round(size_mm * (n + 2) / n * px_per_mm)`` pixels, ``n`` modules across the square (6 for 4x4): the
    square and a quiet zone of one module on each side. Each pixel takes the module its centre falls in, so
    every module edge is within half a pixel of its true place and the square's side is ``size_mm`` to within
    a pixel at ``px_per_mm``. The square's centre is ``(W/2, W/2)`` px from the image's top-left corner; the
    white strip below the quiet zone holds the label (id, name, side in mm).
    """
    if not (math.isfinite(px_per_mm) and px_per_mm > 0):
        raise InputError(f"markers: px_per_mm must be a positive number, got {px_per_mm}")
    d = aruco_dictionary(dictionary) if isinstance(dictionary, str) else dictionary
    if not 0 <= marker.id < d.bytesList.shape[0]:
        raise InputError(f"markers: marker id {marker.id} ({marker.name}) is not in the dictionary "
                         f"(ids 0-{d.bytesList.shape[0] - 1})")
    n = _modules(d)
    total = n + 2   # with the quiet zone
    width = round(marker.size_mm * total / n * px_per_mm)
    if width < 2 * total:
        raise InputError(f"markers: {px_per_mm:g} px/mm is too coarse to print a {marker.size_mm:g} mm marker "
                         f"(under 2 px per module)")
    bits = np.full((total, total), 255, np.uint8)
    bits[1:-1, 1:-1] = cv2.aruco.generateImageMarker(d, marker.id, n, borderBits=1)
    idx = np.minimum(((np.arange(width) + 0.5) * total / width).astype(int), total - 1)
    square = bits[idx[:, None], idx[None, :]]

    text = f"id {marker.id}  {marker.name}  {marker.size_mm:g} mm"
    label_h = max(12, round(0.6 * width / total))
    thickness = max(1, label_h // 12)
    scale = cv2.getFontScaleFromHeight(_FONT, round(0.6 * label_h), thickness)
    (tw, th), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    if tw > width - 4:   # a long name: shrink the text to the width, never widen the print
        scale *= (width - 4) / tw
        (tw, th), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    label = np.full((label_h, width), 255, np.uint8)
    cv2.putText(label, text, ((width - tw) // 2, (label_h + th) // 2), _FONT, scale, 0, thickness, cv2.LINE_AA)
    return np.vstack([square, label])


def _png_with_dpi(image: np.ndarray, dpi: float) -> bytes:
    """PNG bytes of ``image`` with a pHYs chunk, so that a viewer prints it at ``dpi``."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError("could not encode a marker image as PNG")
    data = buf.tobytes()
    ppm = round(dpi / _MM_PER_INCH * 1000.0)   # pixels per metre
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    ihdr_end = 8 + 4 + 4 + 13 + 4   # signature, then IHDR: length, type, 13 bytes, crc
    return data[:ihdr_end] + chunk + data[ihdr_end:]


def placement_lines(layout: Layout, dpi: float | None = None) -> list[str]:
    """The placement table, one line per fixture, in canvas mm (origin: the picture's bottom-left corner)."""
    lines = [(f"picture: {layout.width_mm:g} x {layout.height_mm:g} mm; canvas frame: origin at the picture's "
              f"bottom-left corner, +x right, +y up, mm"),
             f"markers: ArUco {layout.dictionary}; place each with its printed top edge up (towards +y)"]
    if dpi is not None:
        lines.append(f"print marker-<id>.png at {dpi:g} dpi (100 % scale, no fit-to-page): the black square "
                     f"must measure its side in mm; check it with a ruler")
    for m in layout.markers:
        lines.append(f"marker {m.id} {m.name}: centre ({m.x_mm:g}, {m.y_mm:g}) mm, side {m.size_mm:g} mm")
    for k, s in enumerate(layout.wedge, 1):
        lines.append(f"wedge step {k}: centre ({s.x_mm:g}, {s.y_mm:g}) mm, dwell {s.dwell_s:.4g} s, "
                     f"stroke {layout.wedge_diameter_mm:g} mm")
    return lines


def _sheet_figure(layout: Layout, lines: list[str]):
    from matplotlib.figure import Figure  # imported when a sheet is drawn: it is slow to import
    from matplotlib.patches import Circle, Rectangle

    x0, y0, x1, y1 = layout.extent_mm()
    pad = 0.12 * max(x1 - x0, y1 - y0)
    table_in = 0.4 + 0.13 * len(lines)   # inches of text under the drawing
    fig = Figure(figsize=(11.0, 7.0 + table_in), dpi=120)
    h_in = 7.0 + table_in
    ax = fig.add_axes((0.08, (table_in + 0.5) / h_in, 0.88, 6.1 / h_in))
    ax.set_aspect("equal")
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)   # +y up, as on the wall
    ax.add_patch(Rectangle((0.0, 0.0), layout.width_mm, layout.height_mm, fill=False, lw=1.5, color="k"))
    ax.text(layout.width_mm / 2, layout.height_mm / 2, f"picture\n{layout.width_mm:g} x {layout.height_mm:g} mm",
            ha="center", va="center", fontsize=10)
    ax.plot([0.0], [0.0], "k+", ms=12)
    ax.annotate("origin (0, 0)", (0.0, 0.0), xytext=(6, 6), textcoords="offset points", fontsize=8)
    for m in layout.markers:
        h = m.size_mm / 2
        ax.add_patch(Rectangle((m.x_mm - h, m.y_mm - h), m.size_mm, m.size_mm, color="k"))
        ax.text(m.x_mm, m.y_mm, str(m.id), color="w", ha="center", va="center", fontsize=9, weight="bold")
        # the label on the side away from the picture, so that it never crosses the picture's edge
        above = m.y_mm > layout.height_mm
        left = m.x_mm < layout.width_mm / 2
        ax.annotate(f"{m.id} {m.name}\n({m.x_mm:g}, {m.y_mm:g}) mm, side {m.size_mm:g}",
                    (m.x_mm + (h if left else -h), m.y_mm + (h if above else -h)),
                    xytext=(0, 3 if above else -3), textcoords="offset points", ha="right" if left else "left",
                    va="bottom" if above else "top", fontsize=7)
    for k, s in enumerate(layout.wedge, 1):
        ax.add_patch(Circle((s.x_mm, s.y_mm), layout.wedge_diameter_mm / 2, fill=False, color="tab:blue"))
        ax.text(s.x_mm, s.y_mm + layout.wedge_diameter_mm / 2, str(k), ha="center", va="bottom", fontsize=7,
                color="tab:blue")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"Marker placement ({layout.dictionary}); wedge steps in blue", fontsize=11)
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.text(0.06, (table_in + 0.05) / h_in, "\n".join(lines), family="monospace", fontsize=7, va="top")
    return fig


def write_markers(layout: Layout, out_dir: str | Path, dpi: float = 300) -> list[Path]:
    """Write the prints and the placement of ``layout`` into ``out_dir`` (created if missing); return the paths.

    - ``marker-<id>.png``: :func:`marker_image` at ``dpi`` (its pHYs chunk says so, for viewers that print it
      at its physical size);
    - ``markers.json``: ``layout.as_dict()``;
    - ``sheet.png``: a drawing of the picture rectangle, the markers and the wedge steps, with the table;
    - ``sheet.txt``: the table (:func:`placement_lines`).

    Every file is written atomically.
    """
    if not (math.isfinite(dpi) and dpi > 0):
        raise InputError(f"markers: dpi must be a positive number, got {dpi}")
    out = Path(out_dir)
    d = aruco_dictionary(layout.dictionary)
    seen: set[int] = set()
    for m in layout.markers:
        if m.id in seen:
            raise InputError(f"markers: the layout lists marker id {m.id} twice")
        seen.add(m.id)
    images = {m.id: marker_image(m, d, dpi / _MM_PER_INCH) for m in layout.markers}   # all checked before a write
    lines = placement_lines(layout, dpi)
    out.mkdir(parents=True, exist_ok=True)
    paths = [atomic_write_bytes(out / f"marker-{k}.png", _png_with_dpi(img, dpi)) for k, img in images.items()]
    paths.append(write_json(out / "markers.json", layout.as_dict()))
    paths.append(write_figure(out / "sheet.png", _sheet_figure(layout, lines)))
    paths.append(atomic_write_bytes(out / "sheet.txt", ("\n".join(lines) + "\n").encode("utf-8")))
    return paths
