"""``paintcam calibrate``: manifest -> scans, videos and flow bursts analysed -> profile.toml, report.json, pictures.

The profile's peak rate is fitted from the ``[[scan]]`` sheets, which are sprayed at full command (1.0)
of a flow regulator; ``[[flow]]`` sheets at several commands give its ``[flow]`` law (``flow.py``).

Everything is computed first; the files are written into a temporary folder beside the output folder,
which then takes the output folder's place, so a failed run leaves no half-written folder.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, atomic_write_bytes, replace_folder, temp_folder_for, write_figure, write_json
from ..plan import SprayProfile, load_profile
from .cone import ConeFit, FlowLawFit, fit_cone, fit_flow_law, make_profile, profile_toml
from .fit import fit_gaussian, majority
from .flow import FlowSheet, RegulatorFit, fit_regulator, regulator_toml
from .manifest import Manifest, load_manifest
from .scan import ScanResult, analyse_scan, load_scan
from .video import VideoResult, analyse_video, read_video

__all__ = ["Calibration", "calibrate", "calibrate_job"]

Progress = Callable[[str, float], None]
OUTPUTS = ("profile.toml", "report.json", "profiles.png", "cone.png")
FULL_COMMAND_TOLERANCE = 0.10  # the flow sheets' peak rate at command 1.0 against the scans': more warns


def _check_output_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(f"output '{out}': exists and is not a folder")
    if out.is_dir():
        others = sorted(p.name for p in out.iterdir()
                        if p.name not in OUTPUTS and not (p.name.startswith("deposition_") and p.suffix == ".png"))
        if others:
            raise InputError(f"output '{out}': holds other files ({', '.join(others[:3])}); give a new or empty "
                             "folder, or one that a previous calibration wrote")


def _expected_rates(profile: SprayProfile, video: VideoResult) -> np.ndarray | None:
    d = video.entry.distance_mm
    if not profile.standoff_min_mm <= d <= profile.standoff_max_mm:
        return None
    s = profile.stroke_at(d)
    r = video.radii_mm
    return np.where(r <= s.radius_mm, s.peak_rate_per_s * np.exp(-0.5 * (r / s.sigma_mm) ** 2), 0.0)


def _compare(video: VideoResult, expected: np.ndarray | None, profile: SprayProfile) -> dict[str, Any]:
    """How far the video's rate against radius lies from the scans' Gaussian at that distance."""
    if expected is None:
        return {"scan_rate_per_s": None, "disagreement_rms": None, "disagreement_max": None,
                "sigma_ratio": None, "peak_ratio": None}
    scale = float(expected.max())
    diff = (video.rate_per_s - expected) / scale
    out: dict[str, Any] = {"scan_rate_per_s": expected.tolist(), "disagreement_rms": float(np.sqrt(np.mean(diff**2))),
                           "disagreement_max": float(np.abs(diff).max()), "sigma_ratio": None, "peak_ratio": None}
    s = profile.stroke_at(video.entry.distance_mm)
    inside = video.radii_mm <= s.radius_mm
    fit = fit_gaussian(video.radii_mm[inside], video.rate_per_s[inside], None, scale, s.sigma_mm, background=0.0)
    if fit is not None:
        out["sigma_ratio"] = fit.sigma / s.sigma_mm
        out["peak_ratio"] = fit.peak / s.peak_rate_per_s
    return out


@dataclass(frozen=True)
class Calibration:
    """What a campaign gives: per scan and video results, the cone, the flow law, the profile, the regulator's law
    (None without ``[[flow]]`` sheets; the profile's ``[flow]`` table is written from it), the warnings."""

    manifest: Manifest
    scans: tuple[ScanResult, ...]
    cone: ConeFit
    flow: FlowLawFit
    profile: SprayProfile
    videos: tuple[tuple[VideoResult, np.ndarray | None], ...]   # with the scans' rates at its radii
    regulator: RegulatorFit | None
    warnings: tuple[str, ...]


def calibrate(manifest: Manifest, progress: Progress | None = None) -> Calibration:
    """Analyse every scan, video and flow sheet of ``manifest`` and fit the profile; writes nothing."""
    where = f"manifest '{manifest.path}'"
    warnings: list[str] = []
    steps = len(manifest.scans) + len(manifest.videos) + len(manifest.flows) + 2

    def tick(what: str, k: int) -> None:
        if progress:
            progress(what, k / steps)

    scans: list[ScanResult] = []
    for k, entry in enumerate(manifest.scans):
        tick(f"scan {entry.file}", k)
        result = analyse_scan(load_scan(entry), entry)
        warnings.extend(result.warnings)
        scans.append(result)
    d = [s.entry.distance_mm for s in scans]
    cone = fit_cone(d, [s.sigma_mm[0] for s in scans], [s.sigma_mm[1] for s in scans], where)
    if cone.residual_mm is None:
        warnings.append(f"{where}: scans at only two distances ({cone.distances_mm[0]:g}, {cone.distances_mm[1]:g} "
                        "mm): the cone goes exactly through them and nothing checks that it is straight; "
                        "scan a third distance")
    flow = fit_flow_law(d, [s.peak_rate_per_s[0] for s in scans], cone)
    if not flow.decided:
        warnings.append(f"{where}: sigma varies too little over the distances to tell constant peak from constant "
                        f"flow; took {flow.law}")
    votes = [s.truncation_suggested for s in scans]
    truncation = majority(votes)
    if len(set(votes)) > 1:
        warnings.append(f"{where}: the scans suggest different truncations ({', '.join(f'{v:g}' for v in votes)} "
                        f"sigma); took {truncation:g}")
    for s in scans:
        e, ee = s.ellipticity
        if e > 0.1 and e > 3 * ee:
            warnings.append(f"scan '{s.entry.file}': elliptical spray: ellipticity {e:.2f}, major axis at "
                            f"{s.axis_angle_deg:.0f} deg: a tilted gun or a half-clogged nozzle? The profile is "
                            "round")
    profile = make_profile(manifest.name, cone, flow, truncation)

    videos: list[tuple[VideoResult, np.ndarray | None]] = []
    for k, ventry in enumerate(manifest.videos):
        tick(f"video {ventry.file}", len(manifest.scans) + k)
        v = analyse_video(read_video(ventry), ventry)
        warnings.extend(v.warnings)
        expected = _expected_rates(profile, v)
        if expected is None:
            warnings.append(f"video '{ventry.file}': {ventry.distance_mm:g} mm is outside the calibrated range "
                            f"{profile.standoff_min_mm:g}-{profile.standoff_max_mm:g} mm: not compared with the scans")
        else:
            rms = float(np.sqrt(np.mean((v.rate_per_s - expected) ** 2))) / float(expected.max())
            if rms > 0.15:
                warnings.append(f"video '{ventry.file}': its rates disagree with the scans' Gaussian by "
                                f"{100 * rms:.0f} % of the peak (RMS)")
        videos.append((v, expected))

    regulator = None
    if manifest.flows:
        sheets = []
        for k, fentry in enumerate(manifest.flows):
            tick(f"flow {fentry.scan.file}", len(manifest.scans) + len(manifest.videos) + k)
            result = analyse_scan(load_scan(fentry.scan), fentry.scan)
            warnings.extend(result.warnings)
            sheets.append(FlowSheet(fentry, result))
        regulator = fit_regulator(sheets, manifest.flow, where)
        warnings.extend(regulator.warnings)
        mismatch = _full_command_check(profile, regulator, where)
        if mismatch:
            warnings.append(mismatch)
    return Calibration(manifest, tuple(scans), cone, flow, profile, tuple(videos), regulator, tuple(warnings))


def _full_command_check(profile: SprayProfile, regulator: RegulatorFit, where: str) -> str | None:
    """The [[scan]] sheets are sprayed at command 1.0: the flow sheets' peak rate there should be the profile's.
    A warning if it is not (or cannot be compared), else None."""
    d = regulator.distance_mm
    if not profile.standoff_min_mm <= d <= profile.standoff_max_mm:
        return (f"{where}: the [[flow]] sheets' distance {d:g} mm is outside the calibrated range "
                f"{profile.standoff_min_mm:g}-{profile.standoff_max_mm:g} mm: their rate at command 1.0 is not "
                "compared with the scans'")
    ratio = regulator.peak_rate_at_full / profile.peak_rate_per_s_at(d)
    if abs(ratio - 1.0) > FULL_COMMAND_TOLERANCE:
        return (f"{where}: at command 1.0 the [[flow]] sheets give a peak rate {100 * (ratio - 1.0):+.0f} % from the "
                f"[[scan]] sheets' at {d:g} mm: were the scans sprayed at full command?")
    return None


def calibrate_job(manifest_path: str | Path, out_dir: str | Path, progress: Progress | None = None) -> dict[str, Any]:
    """Fit a spray profile from the campaign in ``manifest_path``; write it with its report into ``out_dir``.

    Returns the report (also written as ``report.json``); ``report["warnings"]`` lists what looked wrong.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    manifest = load_manifest(manifest_path)
    _check_output_dir(out)
    cal = calibrate(manifest, progress)
    if progress:
        progress("writing", 0.9)
    report = _report(cal)
    _write(out, cal, report, started)
    if progress:
        progress("done", 1.0)
    return report


def _report(cal: Calibration) -> dict[str, Any]:
    manifest, scans, cone, flow, profile, videos = cal.manifest, cal.scans, cal.cone, cal.flow, cal.profile, cal.videos
    lo, hi = profile.diameter_range_mm
    strokes = []
    for diameter in np.linspace(lo, hi, 5):
        s = profile.stroke_for_diameter(float(diameter))
        strokes.append({"diameter_mm": s.diameter_mm, "standoff_mm": s.standoff_mm, "sigma_mm": s.sigma_mm,
                        "peak_rate_per_s": s.peak_rate_per_s})
    video_entries = []
    for v, expected in videos:
        entry = v.as_dict()
        entry.update(_compare(v, expected, profile))
        video_entries.append(entry)
    return {
        "manifest": str(manifest.path),
        "profile": {"name": profile.name, "truncation_sigma": profile.truncation_sigma,
                    "standoff_min_mm": profile.standoff_min_mm, "standoff_max_mm": profile.standoff_max_mm,
                    "diameter_range_mm": [lo, hi], "sigma_at_0_mm": profile.sigma_at_0_mm, "slope": profile.slope,
                    "law": profile.law, "peak_rate_per_s": profile.peak_rate_per_s,
                    "reference_standoff_mm": profile.reference_standoff_mm},
        "scans": [s.as_dict() for s in scans],
        "cone": cone.as_dict(),
        "flow_law": flow.law,
        "rate": flow.as_dict(),
        "truncation_sigma": profile.truncation_sigma,
        "strokes": strokes,
        "videos": video_entries,
        "regulator": _regulator_report(cal.regulator, profile),
        "warnings": list(cal.warnings),
    }


def _regulator_report(regulator: RegulatorFit | None, profile: SprayProfile) -> dict[str, Any] | None:
    if regulator is None:
        return None
    out = regulator.as_dict()
    d = regulator.distance_mm
    inside = profile.standoff_min_mm <= d <= profile.standoff_max_mm
    out["scan_peak_rate_per_s"] = profile.peak_rate_per_s_at(d) if inside else None
    return out


def _notes(manifest, scans, videos, cone, flow, regulator: RegulatorFit | None) -> tuple[str, str, list[str]]:
    ds = sorted(s.entry.distance_mm for s in scans)
    res = f"{cone.residual_mm:.3g} mm" if cone.residual_mm is not None else "none (two distances)"
    source = (f"paintcam calibrate {manifest.path.name}: {len(scans)} scan(s) at {ds[0]:g}-{ds[-1]:g} mm, "
              f"{len(videos)} video(s)")
    notes = [f"Fitted by `paintcam calibrate {manifest.path.name}` (see report.json beside it).",
             (f"Cone residual {res}; flow law {flow.law} (RMS log residual {100 * flow.constant_peak_rms:.1f} % "
              f"constant peak, {100 * flow.constant_flow_rms:.1f} % constant flow; exponent {flow.exponent:.2f})."),
             "The standoff range is the calibrated distances widened by 10 % of their span."]
    for v, _ in videos:
        sat = f"{v.saturation:.3f}" if v.saturation is not None else "not reached"
        notes.append(f"Video {v.entry.file} at {v.entry.distance_mm:g} mm: saturation {sat}, linear for "
                     f"{v.linear_until_all_s:.2f} s at every radius.")
    if regulator is not None:
        law = (f"zero command {regulator.zero_command:.3g}" if regulator.law == "linear"
               else f"a table of {len(regulator.commands)} commands")
        notes.append(f"Flow regulator: {regulator.law}, {law}, from {len(regulator.sheets)} sheet(s) at "
                     f"{regulator.distance_mm:g} mm; sigma spread {100 * regulator.sigma_spread:.1f} % over the "
                     "commands. The [[scan]] sheets are at command 1.0.")
    description = manifest.description or f"fitted from {manifest.path.name}"
    return description, source, notes


def _write(out: Path, cal: Calibration, report: dict[str, Any], started: float) -> None:
    from . import plots

    scans, videos, profile = list(cal.scans), cal.videos, cal.profile
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_folder_for(out)   # modes 0777/0666 less the umask, swept if a kill leaves it
    try:
        description, source, notes = _notes(cal.manifest, scans, videos, cal.cone, cal.flow, cal.regulator)
        text = profile_toml(profile, description, source, notes)
        if cal.regulator is not None:
            text += "\n" + regulator_toml(cal.regulator)
        atomic_write_bytes(tmp / "profile.toml", text.encode("utf-8"))
        load_profile(tmp / "profile.toml")  # what plan --spray will read
        files = ["profile.toml", "report.json"]
        write_figure(tmp / "profiles.png", plots.profiles_figure(scans))
        write_figure(tmp / "cone.png", plots.cone_figure(scans, cal.cone, cal.flow, profile, cal.regulator))
        files += ["profiles.png", "cone.png"]
        for k, (v, expected) in enumerate(videos, start=1):
            write_figure(tmp / f"deposition_{k}.png", plots.deposition_figure(v, expected))
            files.append(f"deposition_{k}.png")
        report["files"] = sorted(files)
        report["compute_s"] = time.perf_counter() - started
        write_json(tmp / "report.json", _finite(report))
        replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _finite(obj: Any) -> Any:
    """JSON has no nan or inf: they become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj
