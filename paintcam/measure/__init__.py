"""The closed loop's eye: a photo of the painted wall in, the measured canvas out.

**In.** A photograph (uint8, gray or BGR, row 0 at the top; sRGB-encoded, as a camera's plain JPEG is) of a
wall that carries the job's printed ArUco markers and its sprayed step wedge, laid out by a :class:`Layout`
(:func:`default_layout`: six markers in a ring outside the picture and eight bursts of the finest stroke in
the top margin, in canvas mm); optionally a photo of the bare wall from the same place (the flat field).

**Out.** A :class:`Measured` canvas (:func:`measure_photo`): the paint intensity (0 bare wall, 1 saturated)
on the job's canvas grid (canvas frame: origin at the picture's bottom-left corner, +x right, +y up; arrays
with row 0 at the bottom), with the registration (:class:`Registration`: homography canvas mm -> photo px,
marker residuals in mm) and the photometry (:class:`Photometry`, :class:`WedgeFit`). :func:`fit_gun`
compares a measured canvas with the plan that painted it: the real gun's dose and sigma factors and offset
(:class:`GunFit`).

Inside: ``layout`` (where the fixtures go), ``markers`` (the printable markers and the sheet),
``register`` (detection, homography, warp), ``photometry`` (grey levels -> intensity, the wedge),
``measure`` (the composition, ``measured.npz``), ``gun`` (the real gun against its calibration), ``synth``
(realistic photos of a simulated wall, for tests and benchmarks: perspective, lens, light, noise, JPEG, and a
real gun that differs from its calibration). This stage imports :mod:`paintcam.plan` (the stroke model and
the canvas) and :mod:`paintcam.base`.
"""

from __future__ import annotations

from .gun import GunFit, corrected_profile, fit_gun, paint_with, plan_with_gun
from .layout import DICTIONARY, WEDGE_LEVELS, Layout, Marker, WedgeStep, default_layout
from .markers import marker_image, placement_lines, write_markers
from .measure import Measured, measure_photo, measured_figures, read_measured
from .photometry import Photometry, WedgeFit, linearise, measure_intensity, unpainted_mask
from .register import Registration, detect_markers, photo_scale_px_per_mm, register, warp_to_canvas
from .synth import Camera, Gun, Shot, Wall, paint_wall, photograph, project, real_stroke

__all__ = [
    "DICTIONARY", "WEDGE_LEVELS", "Camera", "Gun", "GunFit", "Layout", "Marker", "Measured", "Photometry",
    "Registration", "Shot", "Wall", "WedgeFit", "WedgeStep", "corrected_profile", "default_layout", "detect_markers", "fit_gun",
    "linearise", "marker_image", "measure_intensity", "measure_photo", "paint_wall", "paint_with",
    "measured_figures", "photo_scale_px_per_mm", "photograph", "placement_lines", "plan_with_gun", "project", "read_measured",
    "real_stroke", "register", "unpainted_mask", "warp_to_canvas", "write_markers",
]
