"""The summaries the CLI prints (rich tables on stdout), one per command, from the report each command returns.

Figures only, in the report's units (mm, s, mm/s): nothing here computes, reads or writes a file.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["calibration_summary", "closed_loop_line", "measure_summary", "plan_summary", "touchup_summary", "programs_table", "run_summary", "run_wall_summary", "verify_table",
           "wall_summary"]


def _console():
    """Summaries on stdout: the terminal's width, or 120 columns into a file or a pipe (tables stay legible)."""
    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=120)


def plan_summary(report: dict, out_dir: Path) -> None:
    from rich.table import Table

    console = _console()
    c = report["canvas"]
    table = Table(title=f"{report['strategy']} plan, {c['width_mm']:g} x {c['height_mm']:g} mm canvas "
                        f"at {c['px_per_mm']:g} px/mm")
    for col in ("layer", "stroke (mm)", "standoff (mm)", "paths", "path (m)", "paint (s)", "passes"):
        table.add_column(col, justify="right")
    for k, layer in enumerate(report["layers"], start=1):
        table.add_row(str(k), f"{layer['diameter_mm']:g}", f"{layer['standoff_mm']:.0f}", str(layer["paths"]),
                      f"{layer['path_length_mm'] / 1000:,.1f}", f"{layer['paint_time_s']:,.0f}", str(layer["passes"]))
    console.print(table)
    q = report["quality"]
    console.print(f"paint time {report['paint_time_s']:,.0f} s (+ travel ~{report['travel_time_s_at_vmax']:,.0f} s)"
                  f" | RMSE {q['rmse']:.4f}  SSIM {q['ssim']:.3f}  over-paint {100 * q['overpaint_fraction']:.2f} %"
                  f" | compute {report['compute_s']:.1f} s")
    sched = report.get("schedule")
    if sched:
        weight = f" at time weight {sched['chosen_time_weight']:g}" if sched.get("chosen_time_weight") else ""
        if sched.get("chosen_over_weight"):
            weight += f", over-paint weight {sched['chosen_over_weight']:g}"
        bounds = f"RMSE bound {sched['rmse_bound']:.4f}"
        if sched.get("overpaint_bound") is not None:
            bounds += f", over-paint bound {100 * sched['overpaint_bound']:.2f} %"
        if sched.get("ssim_bound") is not None:
            bounds += f", SSIM floor {sched['ssim_bound']:.4f}"
        console.print(f"{'chose' if sched['met'] else 'closest to the bounds:'} "
                      f"{'/'.join(f'{d:g}' for d in sched['chosen'])} mm{weight} of "
                      f"{len(sched['candidates'])} plans ({bounds}); see front.png")
    base = report.get("raster_baseline")
    if base:
        ratio = base["paint_time_ratio"]
        console.print(f"raster baseline: {base['paint_time_s']:,.0f} s, RMSE {base['quality']['rmse']:.4f}"
                      f"; ratio {ratio:.3f}" if ratio is not None else "raster baseline: nothing to paint")
    ex, cell = report.get("execution"), report.get("cell")
    if ex:
        console.print(f"execution on {cell['name']}: {ex['time_s']:,.0f} s (instant speed changes: "
                      f"{ex['instant_time_s']:,.0f} s) | RMSE vs plan {ex['rmse_vs_plan']:.4f} | max "
                      f"{ex['max_speed_mm_s']:,.0f} mm/s, {ex['max_accel_mm_s2']:,.0f} mm/s^2, "
                      f"{ex['max_jerk_mm_s3']:,.0f} mm/s^3 | reachable {100 * cell['reachable_fraction']:.1f} %, "
                      f"{cell['findings_total']} finding(s) | compute {ex['compute_s']:.1f} s")
        if ex.get("breakdown", {}).get("total"):
            console.print(f"execution time: {_breakdown_line(ex['breakdown']['total'])}")
    for msg in report["messages"]:
        console.print(f"note: {msg}")
    console.print(f"job folder: {out_dir}" + (" (open report.html; timelapse.mp4 films the painting)"
                                              if "timelapse" in report else " (open report.html)"))


def wall_summary(report: dict, out_dir: Path) -> None:
    """paintcam plan's summary for a wall in stations: one row per station, then the wall's figures."""
    from rich.table import Table

    console = _console()
    c = report["canvas"]
    table = Table(title=f"{len(report['stations'])} station(s) of at most {report['station_width_mm']:g} mm, "
                        f"overlap {report['station_overlap_mm']:g} mm, on a {c['width_mm']:g} x {c['height_mm']:g} mm "
                        f"wall at {c['px_per_mm']:g} px/mm")
    for col in ("station", "x (mm)", "paint (s)", "execution (s)", "RMSE vs its target", "findings", "folder"):
        table.add_column(col, justify="right")
    for st in report["stations"]:
        ex = st["execution_time_s"]
        table.add_row(f"{st['index']:02d}", f"{st['x0_mm']:g}-{st['x1_mm']:g}", f"{st['paint_time_s']:,.0f}",
                      f"{ex:,.0f}" if ex is not None else "-", f"{st['quality_vs_station_target']['rmse']:.4f}",
                      str(st["cell_findings"]) if st["cell_findings"] is not None else "-", st["folder"])
    console.print(table)
    q, sm = report["quality"], report["seams"]
    seam = (f" | seams: RMSE {sm['rmse_in_seams']:.4f} in the overlaps, {sm['rmse_elsewhere']:.4f} elsewhere"
            if sm["rmse_in_seams"] is not None and sm["rmse_elsewhere"] is not None else "")
    console.print(f"wall: paint time {report['paint_time_s']:,.0f} s | RMSE {q['rmse']:.4f}  SSIM {q['ssim']:.3f}  "
                  f"over-paint {100 * q['overpaint_fraction']:.2f} %{seam} | compute {report['compute_s']:.1f} s")
    ex, cell = report.get("execution"), report.get("cell")
    if ex and cell:
        console.print(f"execution on {cell['name']}: {ex['time_s']:,.0f} s over the stations (moving between them "
                      f"not counted) | reachable {100 * cell['reachable_fraction']:.1f} %, "
                      f"{cell['findings_total']} finding(s)")
    for msg in report["messages"]:
        console.print(f"note: {msg}")
    console.print(f"job folder: {out_dir} (stations.png shows the strips; each station's job in stations/NN/)")


def programs_table(programs: dict, verified: dict, job_dir: Path) -> None:
    from rich.table import Table

    table = Table(title="programs")
    for col in ("target", "files", "parts", "moves", "lines", "time (s)", "RMSE vs target", "vs motion", "dry run"):
        table.add_column(col, justify="right")
    for target, p in programs.items():
        v = verified.get(target)
        table.add_row(target, f"{p['folder']}/{p['main']}" + (f" +{len(p['files']) - 1}" if len(p["files"]) > 1 else ""),
                      str(p["parts"]), f"{p['moves']:,}", f"{p['lines']:,}", f"{p['time_s']:,.0f}",
                      f"{v['rmse_vs_target']:.4f}" if v else "-", f"{v['rmse_vs_executed']:.5f}" if v else "-",
                      ("passed" if v["passed"] else "FAILED") if v else "-")
    _console().print(table)


def verify_table(results: dict) -> None:
    from rich.table import Table

    table = Table(title="dry run, on each target's controller model (the ideal model's RMSE vs motion beside)")
    for col in ("program", "controller", "moves", "time (s)", "vs motion (s)", "RMSE vs target", "vs plan",
                "vs motion (ideal)", "stops", "largest vs plan (at mm)", "result"):
        table.add_column(col, justify="right")
    for label, r in results.items():
        dev = r["largest_deviation_vs_plan"]
        ctrl = r.get("controller", {})
        ideal = r.get("ideal", {}).get("rmse_vs_executed")
        table.add_row(label, str(ctrl.get("name", "ideal")), f"{r['moves']:,}", f"{r['time_s']:,.1f}",
                      f"{r['time_s'] - r['executed_time_s']:+.1f}" if r["executed_time_s"] else "-",
                      f"{r['rmse_vs_target']:.4f}", f"{r['rmse_vs_plan']:.4f}",
                      f"{r['rmse_vs_executed']:.5f}" + (f" ({ideal:.5f})" if ideal is not None else ""),
                      f"{ctrl.get('predicted_stops', 0):,}",
                      f"{dev['value']:+.3f} ({dev['xy_mm'][0]:.0f}, {dev['xy_mm'][1]:.0f})",
                      "passed" if r["passed"] else "FAILED: " + "; ".join(r["problems"]))
    _console().print(table)


def run_summary(report: dict, programs: dict, verified: dict, out_dir: Path) -> None:
    """One table: the plan, its execution on the cell, the findings, and per target the files and dry run."""
    from rich.table import Table

    c, q = report["canvas"], report["quality"]
    ex, cell = report.get("execution") or {}, report.get("cell") or {}
    strokes = "/".join(f"{layer['diameter_mm']:g}" for layer in report["layers"])
    table = Table(title=f"paintcam run: {c['width_mm']:g} x {c['height_mm']:g} mm, {strokes} mm strokes")
    table.add_column("", style="bold")
    table.add_column("figure")
    table.add_column("where", overflow="fold")
    base = report.get("raster_baseline")
    ratio = f", {base['paint_time_ratio']:.3f} x the raster's" if base and base.get("paint_time_ratio") else ""
    table.add_row("paint time", f"{report['paint_time_s']:,.0f} s{ratio}", "report.json")
    table.add_row("quality", f"RMSE {q['rmse']:.4f}, SSIM {q['ssim']:.3f}, over-paint {100 * q['overpaint_fraction']:.2f} %",
                  "preview.png")
    if ex:
        table.add_row("execution", f"{ex['time_s']:,.0f} s on {cell.get('name', '?')} (instant: {ex['instant_time_s']:,.0f} s), "
                      f"RMSE vs plan {ex['rmse_vs_plan']:.4f}", "executed.png, motion.npz")
        if ex.get("breakdown", {}).get("total"):
            table.add_row("time split", _breakdown_line(ex["breakdown"]["total"]), "report.json execution.breakdown")
    if cell:
        kinds = ", ".join(f"{n} {k}" for k, n in cell.get("counts", {}).items() if n) or "none"
        table.add_row("cell findings", f"{cell.get('findings_total', 0)} ({kinds}); reachable "
                      f"{100 * cell.get('reachable_fraction', 1.0):.1f} %", "report.json cell.findings")
    for target, p in programs.items():
        v = verified.get(target, {})
        files = p["main"] + (f" + {len(p['files']) - 1} files" if len(p["files"]) > 1 else "")
        result = ("passed" if v.get("passed") else "FAILED") if v else "not run"
        run_s = v.get("time_s", p["time_s"])
        table.add_row(target, f"{p['moves']:,} moves, {run_s:,.0f} s on its controller; dry run {result}: RMSE vs target "
                      f"{v.get('rmse_vs_target', float('nan')):.4f}, vs motion {v.get('rmse_vs_executed', float('nan')):.5f}",
                      f"{p['folder']}/{files}")
    table.add_row("compute", f"{report['compute_s']:.1f} s plan and motion", str(out_dir))
    table.add_row("report", "every figure and picture on one page; the painting filmed" if "timelapse" in report
                  else "every figure and picture on one page",
                  "report.html" + (", timelapse.mp4" if "timelapse" in report else ""))
    _console().print(table)
    for msg in report["messages"]:
        _console().print(f"note: {msg}")


def run_wall_summary(report: dict, programs: dict, verified: dict, out_dir: Path) -> None:
    """paintcam run's table for a wall in stations: the wall's figures, then one row per station and target."""
    from rich.table import Table

    c, q, sm = report["canvas"], report["quality"], report["seams"]
    strokes = "/".join(f"{layer['diameter_mm']:g}" for layer in report["layers"])
    table = Table(title=f"paintcam run: {c['width_mm']:g} x {c['height_mm']:g} mm wall in {len(report['stations'])} "
                        f"station(s), {strokes} mm strokes")
    table.add_column("", style="bold")
    table.add_column("figure")
    table.add_column("where", overflow="fold")
    table.add_row("paint time", f"{report['paint_time_s']:,.0f} s", "report.json")
    table.add_row("quality", f"RMSE {q['rmse']:.4f}, SSIM {q['ssim']:.3f}, over-paint {100 * q['overpaint_fraction']:.2f} %",
                  "preview.png")
    if sm["rmse_in_seams"] is not None and sm["rmse_elsewhere"] is not None:
        table.add_row("seams", f"RMSE {sm['rmse_in_seams']:.4f} in the overlaps, {sm['rmse_elsewhere']:.4f} elsewhere",
                      "stations.png")
    ex, cell = report.get("execution") or {}, report.get("cell") or {}
    if ex:
        table.add_row("execution", f"{ex['time_s']:,.0f} s on {cell.get('name', '?')} over the stations",
                      "stations/NN/executed.png")
    if cell:
        kinds = ", ".join(f"{n} {k}" for k, n in cell.get("counts", {}).items() if n) or "none"
        table.add_row("cell findings", f"{cell.get('findings_total', 0)} ({kinds}); reachable "
                      f"{100 * cell.get('reachable_fraction', 1.0):.1f} %", "stations/NN/report.json")
    for st in report["stations"]:
        label = st["folder"].rsplit("/", 1)[-1]
        for target, p in programs.get(label, {}).items():
            v = verified.get(label, {}).get(target, {})
            result = ("passed" if v.get("passed") else "FAILED") if v else "not run"
            files = p["main"] + (f" + {len(p['files']) - 1} files" if len(p["files"]) > 1 else "")
            table.add_row(f"{label} {target}", f"x {st['x0_mm']:g}-{st['x1_mm']:g} mm: {p['moves']:,} moves, "
                          f"{p['time_s']:,.0f} s; dry run {result}: RMSE vs target "
                          f"{v.get('rmse_vs_target', float('nan')):.4f}, vs motion "
                          f"{v.get('rmse_vs_executed', float('nan')):.5f}", f"{st['folder']}/{p['folder']}/{files}")
    table.add_row("compute", f"{report['compute_s']:.1f} s plan and motion", str(out_dir))
    _console().print(table)
    for msg in report["messages"]:
        _console().print(f"note: {msg}")


def calibration_summary(report: dict, out_dir: Path) -> None:
    from rich.table import Table

    console = _console()
    p = report["profile"]
    table = Table(title=f"spray profile '{p['name']}'")
    for col in ("scan", "d (mm)", "bursts", "sigma (mm)", "peak rate (/s)", "ellipticity", "trunc."):
        table.add_column(col, justify="right")
    for s in report["scans"]:
        table.add_row(s["file"], f"{s['distance_mm']:g}", str(len(s["bursts"])),
                      f"{s['sigma_mm']:.3f} ± {s['sigma_mm_err']:.3f}",
                      f"{s['peak_rate_per_s']:.4f} ± {s['peak_rate_per_s_err']:.4f}",
                      f"{s['ellipticity']:.3f}", f"{s['truncation_suggested']:g} σ")
    console.print(table)
    c, r = report["cone"], report["rate"]
    res = f"{c['residual_mm']:.3f} mm" if c["residual_mm"] is not None else "none (two distances)"
    console.print(f"cone: sigma = {c['sigma_at_0_mm']:.3f} + {c['slope']:.5f} * distance (mm), residual {res}")
    console.print(f"flow law: {report['flow_law']} (RMS misfit {100 * r['constant_peak_rms']:.1f} % constant peak, "
                  f"{100 * r['constant_flow_rms']:.1f} % constant flow); {p['peak_rate_per_s']:.4f} /s at "
                  f"{p['reference_standoff_mm']:g} mm; truncation {p['truncation_sigma']:g} sigma")
    lo, hi = p["diameter_range_mm"]
    console.print(f"strokes {lo:.1f}-{hi:.1f} mm across at standoffs {p['standoff_min_mm']:.0f}-"
                  f"{p['standoff_max_mm']:.0f} mm")
    for v in report["videos"]:
        sat = f"{v['saturation']:.3f}" if v["saturation"] is not None else "not reached"
        dis = (f", rates vs scans {100 * v['disagreement_rms']:.1f} % RMS" if v["disagreement_rms"] is not None
               else "")
        console.print(f"video {v['file']} at {v['distance_mm']:g} mm: saturation {sat}, linear for "
                      f"{v['linear_until_s']:.2f} s{dis}")
    console.print(f"profile: {out_dir / 'profile.toml'} (paintcam plan --spray {out_dir / 'profile.toml'})")


def _breakdown_line(t: dict) -> str:
    """The execution time split (``execution.breakdown.total``) in one line, in seconds."""
    return (f"spray on {t['spray_on_s']:,.0f} s, along the lines with the spray off {t['lines_spray_off_s']:,.0f} s, "
            f"links {t['link_s']:,.0f} s, approach and retract {t['approach_s'] + t['retract_s']:,.0f} s, travel "
            f"{t['travel_s']:,.0f} s; the machine {t['dynamics_s']:+,.0f} s against the plan's "
            f"{t['plan_lines_s']:,.0f} s along the lines")


def closed_loop_line(report: dict) -> None:
    """A plan on a measured wall: the measured and the predicted wall against the whole target."""
    cl = report["closed_loop"]
    m, p = cl["measured"], cl["predicted"]
    _console().print(f"on the measured wall: RMSE {m['rmse']:.4f} -> {p['rmse']:.4f} predicted, over-paint "
                     f"{100 * m['overpaint_fraction']:.2f} % -> {100 * p['overpaint_fraction']:.2f} % "
                     f"(against the whole target); see closed_loop.png")


def _gun_line(fig: dict) -> str:
    g = fig["gun"]
    return (f"gun against its calibration: dose x {g['dose_factor']:.3f}, sigma x {g['sigma_factor']:.3f}, offset "
            f"({g['offset_mm'][0]:.2f}, {g['offset_mm'][1]:.2f}) mm (measured vs planned RMSE {g['rmse_calibrated']:.4f}"
            f" -> {g['rmse_fitted']:.4f} with the fitted gun)")


def measure_summary(fig: dict, out: Path) -> None:
    """paintcam measure: the registration, the photometry and the gun."""
    console = _console()
    r, w = fig["registration"], fig["wedge"]
    console.print(f"registration: {len(r['found'])} markers, residual mean {r['mean_mm']:.3f} mm, max "
                  f"{r['max_mm']:.3f} mm")
    console.print(f"wedge: dose x {w['dose_factor']:.3f}, sigma x {w['sigma_factor']:.3f}, residual of the linear model "
                  f"{w['rms_residual']:.4f}")
    console.print(_gun_line(fig))
    console.print(f"wrote {out} and {out.with_suffix('.png')}")


def touchup_summary(report: dict, out_dir: Path) -> None:
    """paintcam touchup: the measurement, the plan, and the predicted wall."""
    console = _console()
    fig = report["measurement"]
    console.print(_gun_line(fig))
    plan_summary(report, out_dir)
    closed_loop_line(report)
