"""Where the fixtures go on the wall: the ArUco markers and the step wedge, in canvas mm, outside the picture.

The picture covers ``[0, width_mm] x [0, height_mm]`` (canvas frame: origin bottom-left, +y up). The markers
sit in a ring outside it, ``gap_mm`` clear of its edge: one at each corner and one at the middle of the left
and right edges (six, the default), so that a photo that shows the picture shows them too. The wedge's
bursts sit in the top margin, on the row of the top markers, between them; on a picture too narrow for
that, in a row of their own above the markers. (Above, not below: a gantry's travel often starts at the
picture's bottom-left corner, and the wedge must be sprayed by the machine.)

A marker's corners are listed in OpenCV's order, as the marker is printed and seen upright (its top edge at
+y): top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base import InputError

__all__ = ["DICTIONARY", "Layout", "Marker", "WedgeStep", "default_layout"]

DICTIONARY = "DICT_4X4_50"   # OpenCV's predefined dictionary: 4x4 bits, ids 0-49; robust at low resolution


@dataclass(frozen=True)
class Marker:
    """One printed ArUco marker: its id in :data:`DICTIONARY`, its centre and its side (black square, mm)."""

    id: int
    x_mm: float
    y_mm: float
    size_mm: float
    name: str          # where it goes, for the sheet and the error messages: "bottom-left", "mid-right", ...

    def corners_mm(self) -> np.ndarray:
        """(4, 2) corners in canvas mm: top-left, top-right, bottom-right, bottom-left (OpenCV's order)."""
        h = self.size_mm / 2
        x, y = self.x_mm, self.y_mm
        return np.array([[x - h, y + h], [x + h, y + h], [x + h, y - h], [x - h, y - h]])


@dataclass(frozen=True)
class WedgeStep:
    """One burst of the step wedge: a spot dwell of ``dwell_s`` at ``(x_mm, y_mm)`` with the finest stroke."""

    x_mm: float
    y_mm: float
    dwell_s: float


@dataclass(frozen=True)
class Layout:
    """The markers and the wedge of one job's wall (canvas mm)."""

    width_mm: float
    height_mm: float
    markers: tuple[Marker, ...]
    wedge: tuple[WedgeStep, ...]
    wedge_diameter_mm: float      # the stroke the wedge is sprayed with (the plan's finest)
    dictionary: str = DICTIONARY

    def extent_mm(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the box that holds the picture, the markers and the wedge."""
        r = self.wedge_diameter_mm / 2
        xs = [0.0, self.width_mm] + [m.x_mm + s * m.size_mm / 2 for m in self.markers for s in (-1, 1)]
        ys = [0.0, self.height_mm] + [m.y_mm + s * m.size_mm / 2 for m in self.markers for s in (-1, 1)]
        xs += [w.x_mm + s * r for w in self.wedge for s in (-1, 1)]
        ys += [w.y_mm + s * r for w in self.wedge for s in (-1, 1)]
        return min(xs), min(ys), max(xs), max(ys)

    def marker(self, marker_id: int) -> Marker | None:
        return next((m for m in self.markers if m.id == marker_id), None)

    def as_dict(self) -> dict:
        return {"width_mm": self.width_mm, "height_mm": self.height_mm, "dictionary": self.dictionary,
                "markers": [{"id": m.id, "name": m.name, "x_mm": m.x_mm, "y_mm": m.y_mm, "size_mm": m.size_mm}
                            for m in self.markers],
                "wedge": {"diameter_mm": self.wedge_diameter_mm,
                          "steps": [{"x_mm": s.x_mm, "y_mm": s.y_mm, "dwell_s": s.dwell_s} for s in self.wedge]}}

    @staticmethod
    def from_dict(d: dict) -> Layout:
        markers = tuple(Marker(int(m["id"]), float(m["x_mm"]), float(m["y_mm"]), float(m["size_mm"]), str(m["name"]))
                        for m in d["markers"])
        wedge = tuple(WedgeStep(float(s["x_mm"]), float(s["y_mm"]), float(s["dwell_s"])) for s in d["wedge"]["steps"])
        return Layout(float(d["width_mm"]), float(d["height_mm"]), markers, wedge, float(d["wedge"]["diameter_mm"]),
                      str(d["dictionary"]))


# the wedge's intended intensities, as the calibrated gun would lay them at a burst's centre; the last two
# saturate even a gun that is half as strong as its calibration, and give photometry its "1"
WEDGE_LEVELS = (0.1, 0.2, 0.35, 0.5, 0.65, 0.8, 2.5, 4.0)


def default_layout(width_mm: float, height_mm: float, wedge_diameter_mm: float, wedge_peak_rate_per_s: float,
                   size_mm: float | None = None, gap_mm: float | None = None, mid_edges: bool = True) -> Layout:
    """Six markers (four corners, the middle of the left and right edges) and an eight-step wedge.

    ``size_mm``: the markers' side (default 6 % of the shorter edge, 20-100 mm); ``gap_mm``: their clearance
    from the picture (default 2 % of the shorter edge, at least 10 mm and at least the wedge stroke's
    diameter). ``wedge_peak_rate_per_s``: the finest stroke's peak rate (intensity per s), which sets each
    burst's dwell (:data:`WEDGE_LEVELS` over it).
    """
    for name, v in (("width_mm", width_mm), ("height_mm", height_mm), ("wedge_diameter_mm", wedge_diameter_mm),
                    ("wedge_peak_rate_per_s", wedge_peak_rate_per_s)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"markers: {name} must be a positive number, got {v}")
    short = min(width_mm, height_mm)
    s = size_mm if size_mm is not None else min(100.0, max(20.0, round(0.06 * short)))
    g = gap_mm if gap_mm is not None else max(10.0, round(0.02 * short), wedge_diameter_mm)
    if not (math.isfinite(s) and s > 0 and math.isfinite(g) and g >= 0):
        raise InputError(f"markers: the marker size ({s} mm) must be positive and the gap ({g} mm) not negative")
    lo, hx, hy = -g - s / 2, width_mm + g + s / 2, height_mm + g + s / 2
    places = [("bottom-left", lo, lo), ("bottom-right", hx, lo), ("top-right", hx, hy), ("top-left", lo, hy)]
    if mid_edges:
        places += [("mid-left", lo, height_mm / 2), ("mid-right", hx, height_mm / 2)]
    markers = tuple(Marker(k, x, y, s, name) for k, (name, x, y) in enumerate(places))
    n = len(WEDGE_LEVELS)
    pitch = 3.0 * wedge_diameter_mm
    span = (n - 1) * pitch
    # between the top markers when it fits there, else in a row of its own above them: above the picture, where
    # a gantry whose travel starts at the picture's bottom-left corner still reaches
    between = span + wedge_diameter_mm <= width_mm - 2 * g
    row = hy if between else hy + s / 2 + g + wedge_diameter_mm / 2
    # centred on the picture; a row wider than the picture starts at its left edge (x >= 0, as y is) and runs
    # on to the right
    x0 = width_mm / 2 - span / 2 if between else max(width_mm / 2 - span / 2, wedge_diameter_mm / 2)
    wedge = tuple(WedgeStep(x0 + k * pitch, row, level / wedge_peak_rate_per_s) for k, level in enumerate(WEDGE_LEVELS))
    return Layout(float(width_mm), float(height_mm), markers, wedge, float(wedge_diameter_mm))
