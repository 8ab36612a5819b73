"""The closed loop as commands: ``paintcam markers``, ``measure`` and ``touchup``.

- :func:`markers_job`: the printable markers of a job's wall and the sheet that says where they go; the
  layout is kept in the job folder (``markers.json``), so that a later measurement uses the same one.
- :func:`measure_job`: a photograph of the wall -> ``measured.npz`` (the paint intensity on the job's
  canvas grid), ``measured.png``, and how far the gun was from its calibration (dose and sigma factors,
  from the measured canvas against the plan that painted it, and from the wedge).
- :func:`touchup_job`: measure, then plan what is still missing (``max(T - I_measured, 0)``) with the
  last two strokes (or the last ``layers``, or every layer from ``from_layer`` on for a photo taken part-way), with
  the gun's profile corrected by the fitted factors; motion and the cell checks as in ``paintcam plan``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, atomic_write_bytes, read_image, write_figure, write_json
from ..measure import (
    Measured,
    default_layout,
    fit_gun,
    measure_photo,
    write_markers,
)
from ..plan import Target, corrected_profile_text, load_profile, profile_path, simulate
from .folder import MotionOptions, Progress, _cell_painting, _check_output_dir, write_report
from .markerfile import LAYOUT_FILE, job_layout
from .planfile import read_plan
from .planning import StartCanvas, plan_target_job
from .programs import _report, _target_canvas, job_cell
from .wedge import write_wedge_programs

__all__ = ["markers_job", "measure_job", "tone_curve", "touchup_job"]

def _one_piece(report: dict[str, Any], job: Path, command: str) -> None:
    """The closed loop works on one job's wall: a wall in stations is refused, naming a station's job."""
    stations = report.get("stations")
    if stations:
        raise InputError(f"job '{job}': a wall in {len(stations)} station(s); {command} works on one station's "
                         f"wall at a time: give its job, e.g. {job / stations[0]['folder']}")


def markers_job(job_dir: str | Path, out_dir: str | Path, size_mm: float | None = None,
                gap_mm: float | None = None, dpi: float = 300.0, wedge_targets: list[str] | None = None,
                post_dir: str | Path | None = None, name: str | None = None) -> dict[str, Any]:
    """Write the printable markers of the job in ``job_dir`` into ``out_dir`` (``marker-<id>.png`` at ``dpi``,
    ``sheet.png``, ``sheet.txt``, ``markers.json``) and keep the layout as ``job_dir/markers.json``.

    ``wedge_targets``: also write the step wedge's programs for these targets (:func:`write_wedge_programs`,
    ``job_dir/wedge/programs/<target>/``) and record them in the job's ``report.json`` (``wedge``); a wedge
    the job's machine cannot spray (a job without motion, a step out of reach) is a warning in the result,
    not an error: the markers are written all the same."""
    job = Path(job_dir)
    report = _report(job)
    _one_piece(report, job, "paintcam markers")
    layers = [la for la in report.get("layers", []) if la.get("diameter_mm")]
    if not layers:
        raise InputError(f"job '{job}': its report has no layers, so no wedge stroke; plan it first")
    if not (math.isfinite(dpi) and 50 <= dpi <= 2400):
        raise InputError(f"--dpi {dpi:g}: must be within 50-2400")
    finest = min(layers, key=lambda la: la["diameter_mm"])
    canvas = report["canvas"]
    layout = default_layout(canvas["width_mm"], canvas["height_mm"], finest["diameter_mm"],
                            finest["peak_rate_per_s"], size_mm=size_mm, gap_mm=gap_mm)
    written = write_markers(layout, out_dir, dpi=dpi)
    write_json(job / LAYOUT_FILE, layout.as_dict())
    out: dict[str, Any] = {"layout": layout.as_dict(), "files": [str(p) for p in written],
                           "job_layout": str(job / LAYOUT_FILE), "wedge": None, "warnings": []}
    if wedge_targets:
        try:
            wedge = write_wedge_programs(job, wedge_targets, post_dir, name, layout=layout)
        except InputError as exc:
            out["warnings"].append(f"no wedge programs: {exc}")
        else:
            report = _report(job)
            report["wedge"] = wedge
            write_report(job, report)
            out["wedge"] = wedge
    return out


def _photo(path: str | Path | None, what: str) -> np.ndarray | None:
    """The photo at ``path`` as 8-bit gray or BGR (an alpha channel dropped), or None."""
    if path is None:
        return None
    px = read_image(path, what).pixels
    if px.dtype == np.uint16:
        px = np.round(px.astype(np.float32) / 257.0).astype(np.uint8)
    elif px.dtype != np.uint8:
        raise InputError(f"{what} '{path}': {px.dtype} pixels; give the camera's 8- or 16-bit JPEG, PNG or TIFF")
    if px.ndim == 3 and px.shape[2] == 4:
        px = px[:, :, :3]
    return px


def tone_curve(text: str | Path | None) -> str | tuple[np.ndarray, np.ndarray]:
    """``--tone-curve``: ``srgb`` (the default), ``linear``, or a CSV file of two columns, the camera's 8-bit
    code (0-255, increasing) and its linear value (0-1, not decreasing)."""
    if text is None or str(text) in ("srgb", "linear"):
        return "srgb" if text is None else str(text)
    path = Path(text)
    try:
        table = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
    except (OSError, ValueError) as exc:
        raise InputError(f"--tone-curve {path}: cannot be read as a CSV of two numeric columns ({exc})") from None
    if table.shape[1] != 2 or len(table) < 2:
        raise InputError(f"--tone-curve {path}: needs two columns (code 0-255, linear 0-1) and at least 2 rows")
    codes, linear = table[:, 0], table[:, 1]
    if not (np.all(np.isfinite(table)) and np.all(np.diff(codes) > 0) and np.all(np.diff(linear) >= 0)
            and codes[0] >= 0 and codes[-1] <= 255 and linear[0] >= 0 and linear[-1] <= 1):
        raise InputError(f"--tone-curve {path}: codes must increase within 0-255 and linear values not decrease "
                         "within 0-1")
    return codes, linear


def _measure(photo: str | Path, job: Path, bare_photo: str | Path | None, bound_mm: float,
             after_layer: int | None, curve: str | tuple[np.ndarray, np.ndarray] = "srgb"
             ) -> tuple[Measured, Any, dict[str, Any], Any, int]:
    """Measure ``photo`` of the job's wall and fit the gun on the layers painted before it."""
    report = _report(job)
    _one_piece(report, job, "the closed loop (paintcam measure, touchup)")
    plan = read_plan(job / "plan.npz")
    n = len(plan.layers)
    done = n if after_layer is None else after_layer
    if not 1 <= done <= n:
        raise InputError(f"--after-layer {after_layer}: the job has layers 1-{n}")
    layout = job_layout(job, report)
    finest = min((la.stroke for la in plan.layers), key=lambda st: st.diameter_mm)
    measured = measure_photo(_photo(photo, "photo"), layout, plan.shape, plan.px_per_mm, finest,
                             bare_photo=_photo(bare_photo, "bare photo"), bound_mm=bound_mm, source=str(photo),
                             curve=curve)
    gun = fit_gun(plan, measured.intensity, layers=done)
    return measured, gun, report, plan, done


CORRECTED = "spray_corrected.toml"   # the touch-up job's corrected spray profile
OFFSET_WARNING_MM = 0.5   # a gun this far off its programmed place is a frame or tool error worth fixing


def _figures(measured: Measured, gun, done: int) -> dict[str, Any]:
    warnings = []
    off = math.hypot(*gun.offset_mm)
    if off > OFFSET_WARNING_MM:
        warnings.append(f"the gun painted ({gun.offset_mm[0]:.2f}, {gun.offset_mm[1]:.2f}) mm off its programmed "
                        f"place ({off:.2f} mm): correct the tool (TCP) or the canvas frame on the robot before "
                        "painting again; the touch-up's programs are not shifted")
    return {**measured.figures(), "after_layer": done, "gun": gun.as_dict(), "warnings": warnings}


def _corrected_text(job: Path, photo: str | Path, report: dict[str, Any], plan, gun, done: int) -> tuple[str, Any]:
    """The job's spray profile corrected by the fitted gun (TOML text), and the calibrated profile."""
    source = profile_path(report.get("spray", plan.spray_name))
    profile = load_profile(source)
    note = (f"{profile.name} corrected by paintcam from a photo of job '{job}' ({photo}):\n"
            f"dose x {gun.dose_factor:.4f}, sigma x {gun.sigma_factor:.4f} (fitted over layers 1-{done}; "
            f"RMSE {gun.rmse_calibrated:.4f} -> {gun.rmse_fitted:.4f})")
    return corrected_profile_text(source.read_text(encoding="utf-8"), gun.dose_factor, gun.sigma_factor,
                                  f"{profile.name}-corrected", note), profile


def _check_writable(update_profile: str | Path | None) -> None:
    if update_profile is not None:
        where = Path(update_profile).absolute().parent
        if not (where.is_dir() and os.access(where, os.W_OK)):
            raise InputError(f"--update-profile {update_profile}: its folder {where} is not a writable folder")


def measure_job(photo: str | Path, job_dir: str | Path, out: str | Path, bare_photo: str | Path | None = None,
                bound_mm: float = 0.5, after_layer: int | None = None,
                curve: str | Path | None = None, update_profile: str | Path | None = None) -> dict[str, Any]:
    """``paintcam measure``: ``photo`` of the wall of the job in ``job_dir`` -> ``out`` (``measured.npz``: the
    intensity on the job's grid, canvas frame) and ``measured.png`` beside it. ``after_layer``: the photo was
    taken after this layer (default: after the last); ``update_profile``: also write the job's spray profile
    corrected by the fitted gun there. Returns the figures (also in the npz)."""
    job = Path(job_dir)
    out = Path(out)
    if out.suffix != ".npz":
        raise InputError(f"-o {out}: give a .npz file to write")
    _check_writable(update_profile)
    measured, gun, report, plan, done = _measure(photo, job, bare_photo, bound_mm, after_layer, tone_curve(curve))
    text = _corrected_text(job, photo, report, plan, gun, done)[0] if update_profile is not None else None
    out.parent.mkdir(parents=True, exist_ok=True)
    figures = _figures(measured, gun, done)
    target = _target_canvas(job)
    planned = simulate(plan)[done - 1]
    from . import plots

    write_figure(out.with_suffix(".png"), plots.measured_figure(plan, target, planned, measured.intensity, figures))
    measured.write(out, figures)
    if text is not None:
        atomic_write_bytes(update_profile, text.encode("utf-8"))
    return figures


def touchup_job(job_dir: str | Path, photo: str | Path, out_dir: str | Path, bare_photo: str | Path | None = None,
                layers: int = 2, from_layer: int | None = None, bound_mm: float = 0.5, correct: bool = True,
                update_profile: str | Path | None = None, motion: MotionOptions | None = None,
                progress: Progress | None = None, curve: str | Path | None = None) -> dict[str, Any]:
    """``paintcam touchup``: measure ``photo`` of the job's wall and plan what is still missing into the job
    folder ``out_dir``.

    ``layers``: after the whole job, touch up with the last this many strokes (1: the finest; at most the
    job's). ``from_layer``:
    the photo was taken before this layer (after ``from_layer - 1``); re-plan the job's layers from it on.
    ``correct``: plan with the profile scaled by the fitted dose and sigma factors (written as
    ``out_dir/spray_corrected.toml``, and to ``update_profile`` when given). Returns the new job's report."""
    job = Path(job_dir)
    out = Path(out_dir)
    _one_piece(_report(job), job, "paintcam touchup")
    _check_output_dir(out)
    _check_writable(update_profile)
    base = read_plan(job / "plan.npz")
    n = len(base.layers)
    if from_layer is not None and not 2 <= from_layer <= n:
        raise InputError(f"--from-layer {from_layer}: must be 2-{n} (the photo is taken after layer 1 at the earliest)")
    layers = min(layers, n)
    if from_layer is None and not 1 <= layers <= n:
        raise InputError(f"--layers {layers}: must be 1-{n} (the job's strokes {base.settings.strokes_mm})")
    if progress:
        progress("measuring the photo", 0.02)
    measured, gun, report, plan, done = _measure(photo, job, bare_photo, bound_mm,
                                                 None if from_layer is None else from_layer - 1, tone_curve(curve))
    notes = []
    text, profile = _corrected_text(job, photo, report, plan, gun, done)
    if not correct:
        text = None
    first = from_layer if from_layer is not None else n - layers + 1
    start = StartCanvas(measured.intensity, first, str(photo))
    motion = motion or MotionOptions()
    if not report.get("cell"):   # the job had no motion stage: neither has its touch-up
        motion = dataclasses.replace(motion, enabled=False)
        notes.append("the job was planned without the motion stage (--no-motion), and so is its touch-up")
    the_cell = job_cell(report, job) if motion.enabled else None
    settings, motion, cell_notes = _cell_painting(the_cell, base.settings, motion)
    target = _target_canvas(job)
    files: tuple[tuple[str, bytes], ...] = ()
    if text is not None:
        with tempfile.TemporaryDirectory() as tmp:   # read back through the loader: the file is checked
            (Path(tmp) / CORRECTED).write_text(text, encoding="utf-8")
            profile = load_profile(Path(tmp) / CORRECTED)
        files = ((CORRECTED, text.encode("utf-8")),)
        if update_profile is not None:
            notes.append(f"wrote the corrected spray profile to {update_profile}")
    for d in settings.strokes_mm[first - 1:]:
        profile.stroke_for_diameter(d)
    figures = _figures(measured, gun, done)
    notes += figures["warnings"]
    extra = {"touchup_of": str(job), "photo": str(photo), "measurement": figures,
             "spray_corrected": CORRECTED if text is not None else None}

    def part(what: str, f: float) -> None:
        if progress:
            progress(what, 0.1 + 0.9 * f)

    report = plan_target_job(Target(target, base.px_per_mm), out, profile, settings, the_cell, motion,
                             list(cell_notes) + notes, extra, progress=part, start=start, files=files)
    if text is not None and update_profile is not None:   # the job is whole; the profile for later jobs
        atomic_write_bytes(update_profile, text.encode("utf-8"))
    return report
