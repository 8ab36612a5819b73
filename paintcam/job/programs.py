"""``paintcam post``, ``verify`` and ``run`` as functions: a job folder in, programs and checks out.

``post_job`` renders every asked target before it writes any, so a failing target (a profile error, a
pre-flight finding) leaves the job's programs as they were. ``verify_job`` reads programs back, simulates
the canvas as the controller would run them and compares it with the target, the plan and the executed
motion.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, PaintcamError, ResourceError, submit, write_figure, write_json
from .folder import write_report

__all__ = ["SHIPPED_TARGETS", "post_job", "post_stations", "verify_job", "verify_stations"]

Progress = Callable[[str, float], None]
SHIPPED_TARGETS = ("gcode", "abb_rapid", "kuka_krl", "ur_script")
# a program read back must paint the executed motion's canvas within this RMSE, and take its time within this
ROUND_TRIP_RMSE = 0.002
TIME_TOLERANCE = 0.01
# on the target's controller model (issue 16's bars for speed mode)
MODELLED_RMSE = 0.005
MODELLED_FLOW_RMSE = 0.003   # flow mode: the issue-16 bar (the flow follows the controller, the speed barely changes)
MODELLED_TIME_TOLERANCE = 0.02
# paint at a standoff no layer has, above float rounding (a spray switch inside a move left 5.6e-17 s)
UNMATCHED_SPRAY_S = 1e-9


def _report(job: Path) -> dict[str, Any]:
    f = job / "report.json"
    if not f.is_file():
        raise InputError(f"job '{job}': no report.json; not a job folder (run paintcam plan first)")
    try:
        return json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"job '{job}': report.json cannot be read ({exc})") from None


def job_cell(report: dict[str, Any], job: Path):
    """The cell the job was planned for (report.json's ``cell.source``)."""
    from ..motion import default_gantry, load_cell

    info = report.get("cell")
    if not info:
        raise InputError(f"job '{job}': planned without the motion stage (--no-motion); plan it again without "
                         "--no-motion to emit programs")
    src = info.get("source", "default")
    if src == "default":
        return default_gantry()
    if not Path(src).is_file():
        raise InputError(f"job '{job}': its cell file {src} is gone; plan the job again with --cell")
    return load_cell(src)


def _targets(targets: list[str], post_dir: str | Path | None) -> list[str]:
    from ..post import known_targets

    out: list[str] = []
    for t in targets:
        out += list(SHIPPED_TARGETS) if t == "all" else [t]
    known = known_targets(post_dir)
    for t in out:
        if t not in known:
            raise InputError(f"--target '{t}': unknown; known targets: {', '.join(known)}, all")
    return list(dict.fromkeys(out))


def _check_findings(report: dict[str, Any], job: Path, accept: bool) -> list[str]:
    """The cell checks' findings: points the machine cannot reach, or only past a joint limit or outside
    its envelope or travel, stop the post unless ``accept``; singularity and joint-speed findings are
    returned as warnings."""
    from ..motion import BLOCKING_FINDINGS

    counts = (report.get("cell") or {}).get("counts", {})
    blocking = {k: n for k, n in counts.items() if k in BLOCKING_FINDINGS and n}
    warn = [f"{n} point(s) with finding '{k}' (report.json cell.findings)" for k, n in counts.items()
            if n and k not in BLOCKING_FINDINGS]
    if blocking and not accept:
        what = ", ".join(f"{n} {k}" for k, n in blocking.items())
        first = next((f for f in report["cell"].get("findings", []) if f["kind"] in blocking), None)
        where = (f"; the first: layer {first['layer']} path {first['path']} point {first['point']} at "
                 f"({', '.join(f'{c:.1f}' for c in first['xyz_mm'])}) mm") if first else ""
        raise InputError(f"job '{job}': the cell check found {what} point(s){where}. Move the cell's base or the "
                         "canvas (reach.png shows where), or pass --accept-findings to write the programs anyway")
    return warn + [f"written despite {n} point(s) with finding '{k}'" for k, n in blocking.items()]


def post_job(job_dir: str | Path, targets: list[str], post_dir: str | Path | None = None,
             name: str | None = None, progress: Progress | None = None,
             accept_findings: bool = False) -> dict[str, Any]:
    """Render the job's motion into programs under ``JOB_DIR/programs/<target>/``; returns, per target,
    the files (main first), parts, moves, lines and the programmed time. ``name``: the job's name in the
    programs (default: the job folder's), made a valid identifier per language. A wall in stations is
    posted station by station with :func:`post_stations`."""
    job = Path(job_dir)
    rendered = _render(job, targets, post_dir, name, progress, accept_findings)
    out = _write_rendered(job, *rendered)
    if progress:
        progress("done", 1.0)
    return out


def _render(job: Path, targets: list[str], post_dir: str | Path | None, name: str | None,
            progress: Progress | None, accept_findings: bool = False) -> tuple[dict[str, Any], list, list[str]]:
    """The job's report, per target its Program and rendered files, and the cell findings' warnings;
    writes nothing."""
    from ..post import build_program, emit, fit_flow, fit_settings, fit_to_controller, load_profile, program_settings
    from .motionfile import read_motion_file

    if not job.is_dir():
        raise InputError(f"job '{job}': no such folder")
    report = _report(job)
    _refuse_wall(report, job, "paintcam post")
    cell = job_cell(report, job)
    warnings = _check_findings(report, job, accept_findings)
    meta, layers = read_motion_file(job / "motion.npz")
    names = _targets(targets, post_dir)
    job_name = name if name is not None else job.resolve().name
    emitted = []
    for i, target in enumerate(names):
        if progress:
            progress(f"{target}: program", i / len(names))
        profile = load_profile(target, post_dir)
        program = build_program(job_name, meta, layers, report["layers"], program_settings(profile, cell))
        if "flow" in meta:
            if not profile["flow.output"]:
                raise InputError(f"target {target}: its profile declares no flow output ([flow] output), so it "
                                 "cannot run this --modulate flow job; plan with --modulate speed for it")
            program, fit = fit_flow(program, profile.controller, cell, fit_settings(profile))
            fit["flow_output"] = {"output": profile["flow.output"], "scale": profile["flow.scale"],
                                  "resolution": profile["flow.resolution"]}
        else:
            program, fit = fit_to_controller(program, profile.controller, cell, fit_settings(profile))
        em = emit(program, target, cell, post_dir, job_name)
        _reads_back(profile, em)
        em.meta["fit"] = fit
        # the program's figures, not the program: a wall's stations are all rendered before any is written,
        # and on a cluster every station's result comes back to the client (a million moves a station)
        emitted.append((target, _Figures(len(program.moves), program.time_s), em))
    return report, emitted, warnings


@dataclass(frozen=True)
class _Figures:
    """What the job's report takes of a rendered program: its moves and programmed time (s)."""

    moves: int
    time_s: float


def _reads_back(profile, em) -> None:
    """A profile of the user's own (``--post-dir``: its ``[options]`` and templates write code): what it
    renders must read back with paintcam's reader of its language, or nothing is written. The shipped
    profiles' programs are read back by the test suite."""
    import tempfile

    from ..base import data_dir
    from ..verify import read_program

    shipped = data_dir("postprocessors").resolve()
    if Path(profile.source).resolve().is_relative_to(shipped):
        return
    with tempfile.TemporaryDirectory(prefix="paintcam-readback-") as d:
        for name, text in em.files.items():
            (Path(d) / name).write_text(text, encoding="ascii")
        try:
            read_program([Path(d) / em.main], profile["target.language"])
        except InputError as exc:
            reason = str(exc).replace(d + "/", "")
            raise InputError(f"target {profile.name} ({profile.source}): its program does not read back ({reason}); "
                             "the profile's [options] and templates must write the code paintcam emits "
                             "(postprocessors/README.md)") from None


def _write_rendered(job: Path, report: dict[str, Any], emitted: list, warnings: list[str]) -> dict[str, Any]:
    from ..base import write_folder

    out: dict[str, Any] = {}
    for target, program, em in emitted:
        # what post.write_programs writes, through base.files (one rename swaps the folder; umask modes)
        files = write_folder(job / "programs" / target, {n: t.encode("ascii") for n, t in em.files.items()})
        out[target] = {"folder": str(Path("programs") / target), "main": em.main, "files": [f.name for f in files],
                       "parts": em.parts,
                       "moves": program.moves,
                       # the controller model's time (the programmed one: every move at its speed)
                       "time_s": em.meta.get("fit", {}).get("modelled_time_s", program.time_s),
                       "programmed_time_s": program.time_s,
                       "lines": sum(t.count("\n") for t in em.files.values()),
                       "bytes": sum(len(t) for t in em.files.values()),
                       "warnings": warnings + em.meta.get("warnings", []),
                       "controller": em.meta.get("controller", {}),
                       "fit": em.meta.get("fit", {})}
    report.setdefault("programs", {}).update(out)
    write_report(job, report)
    return out


def _refuse_wall(report: dict[str, Any], job: Path, command: str) -> None:
    stations = report.get("stations")
    if stations is None:
        return
    first = job / stations[0]["folder"]
    if command == "paintcam post":
        raise InputError(f"job '{job}': a wall in {len(stations)} station(s); post every station with "
                         f"post_stations (paintcam post {job} does)")
    raise InputError(f"job '{job}': a wall in {len(stations)} station(s); verify a station's programs against "
                     f"that station's job, e.g. --job {first}")


def post_stations(wall_dir: str | Path, targets: list[str], post_dir: str | Path | None = None,
                  name: str | None = None, progress: Progress | None = None,
                  accept_findings: bool = False, client: Any = None) -> dict[str, dict[str, Any]]:
    """Post every station of a wall job (``paintcam plan --station-width-mm``): programs under
    ``WALL/stations/NN/programs/<target>/``, named ``<name>_NN`` (default name: the wall folder's). Every
    station is rendered before any is written, so a pre-flight finding in one leaves all as they were.
    Returns, per station folder name (``"01"``...), what :func:`post_job` returns; the wall's report.json
    gains each station's main files (``stations[].programs``). With ``client`` (a Dask client) the stations
    are rendered in parallel on its cluster."""
    wall = Path(wall_dir)
    if not wall.is_dir():
        raise InputError(f"job '{wall}': no such folder")
    report = _report(wall)
    if "stations" not in report:
        raise InputError(f"job '{wall}': not a wall in stations (no stations in its report.json); use post_job")
    base = name if name is not None else wall.resolve().name
    folders = [wall / s["folder"] for s in report["stations"]]
    rendered = _per_station(client, folders, progress, "post", _render,
                            [(folder, targets, post_dir, f"{base}_{folder.name}") for folder in folders],
                            {"accept_findings": accept_findings})
    out = {folder.name: _write_rendered(folder, *r) for folder, r in zip(folders, rendered)}
    for entry, folder in zip(report["stations"], folders):
        entry.setdefault("programs", {}).update(
            {t: f"{entry['folder']}/{p['folder']}/{p['main']}" for t, p in out[folder.name].items()})
    write_json(wall / "report.json", report)
    if progress:
        progress("done", 1.0)
    return out


def _per_station(client: Any, folders: list[Path], progress: Progress | None, what: str, fn, args: list[tuple],
                 kwargs: dict[str, Any]) -> list:
    """``fn(*args[k], progress, **kwargs)`` for every station, in order: here one after another, or on
    ``client``'s cluster all at once (no progress within a station; a failure is one line naming it)."""
    if client is None:
        return [fn(*a, _station_part(progress, k, len(folders)), **kwargs) for k, a in enumerate(args)]
    futures = [submit(client, fn, *a, None, pure=False, retries=1, **kwargs) for a in args]
    out = []
    for k, (folder, f) in enumerate(zip(folders, futures)):
        try:
            out.append(f.result())
        except PaintcamError:
            raise
        except Exception as e:  # noqa: BLE001 - one line naming the station
            reason = str(e).splitlines()[0] if str(e) else ""
            raise ResourceError(f"station {folder.name}: its {what} failed on the cluster: "
                                f"{type(e).__name__}{': ' + reason if reason else ''}") from None
        if progress:
            progress(f"{what}: station {k + 1}/{len(folders)} done", (k + 1) / len(folders))
    return out


def _station_part(progress: Progress | None, k: int, n: int) -> Progress | None:
    if progress is None:
        return None
    return lambda what, f: progress(f"station {k + 1}/{n}: {what}", (k + f) / n)


def verify_stations(wall_dir: str | Path, programs: dict[str, dict[str, Any]],
                    progress: Progress | None = None, client: Any = None) -> dict[str, dict[str, Any]]:
    """Dry-run every station's programs (``programs``: what :func:`post_stations` returned) against that
    station's job; returns, per station folder name, what :func:`verify_job` returns. The wall's
    report.json gains ``stations[].verify`` (per target: passed, RMSE against the station's target and its
    executed motion). With ``client`` (a Dask client) the stations run in parallel on its cluster."""
    wall = Path(wall_dir)
    report = _report(wall)
    out: dict[str, dict[str, Any]] = {}
    folders = [wall / entry["folder"] for entry in report["stations"]]
    results = _per_station(client, folders, progress, "dry run", verify_job,
                           [([folder / p["folder"] / p["main"] for p in programs.get(folder.name, {}).values()],
                             folder) for folder in folders], {})
    for entry, folder, result in zip(report["stations"], folders, results):
        out[folder.name] = result
        entry.setdefault("verify", {}).update(
            {t: {"passed": r["passed"], "rmse_vs_target": r["rmse_vs_target"],
                 "rmse_vs_executed": r["rmse_vs_executed"]} for t, r in out[folder.name].items()})
    write_json(wall / "report.json", report)
    if progress:
        progress("done", 1.0)
    return out


def _target_canvas(job: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(job / "target.png"), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16:
        raise InputError(f"job '{job}': target.png is missing or not 16-bit")
    out = np.ascontiguousarray(np.flipud(img), dtype=np.float32) / 65535.0
    try:
        canvas = json.loads((job / "report.json").read_text(encoding="utf-8"))["canvas"]
        shape = (int(canvas["height_px"]), int(canvas["width_px"]))
    except (OSError, ValueError, KeyError, TypeError):
        return out
    if out.shape != shape:
        # a canvas larger than a picture (report.MAX_PICTURE_PX) has its target.png reduced: brought back to the
        # grid, the figures against it are those of the target smoothed at the picture's scale
        out = cv2.resize(out, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return out


def _executed_canvas(job: Path, plan) -> tuple[np.ndarray, float]:
    from ..motion import layer_deposit
    from .motionfile import read_motion

    meta, lms = read_motion(job / "motion.npz")
    painted = [layer for layer in plan.layers if len(layer.paths)]
    canvas = np.zeros(plan.shape, np.float32)
    for layer, lm in zip(painted, lms.values()):
        canvas = np.minimum(canvas + layer_deposit(lm, layer, plan.px_per_mm, plan.shape, 0.004), 1.0)
    return canvas, float(meta.get("time_s", sum(lm.time_s for lm in lms.values())))


def _controller(report: dict[str, Any], label: str):
    """The controller model of the program in ``programs/<label>``: the one its profile declared when it was
    posted, else the shipped target's of that name, else the ideal one (with a note that says so)."""
    from ..motion import Controller
    from ..post import load_profile

    table = report.get("programs", {}).get(label, {}).get("controller")
    if table:
        return Controller(**table), "from the profile the program was posted with"
    if label in SHIPPED_TARGETS:
        return load_profile(label).controller, f"the shipped {label} profile's"
    return Controller(), "no controller model known for this program: every move at its programmed speed"


def _flow_model(report: dict[str, Any], label: str, plan):
    """A flow-mode job's regulator for the program in ``programs/<label>``: the plan's law, the output's
    scale the program was posted with (else the shipped target's); None for a speed-mode job."""
    from ..post import load_profile
    from ..verify import FlowModel

    if plan.flow_law is None:
        return None
    out = report.get("programs", {}).get(label, {}).get("fit", {}).get("flow_output")
    if out:
        return FlowModel(plan.flow_law, float(out["scale"]))
    if label in SHIPPED_TARGETS:
        return FlowModel(plan.flow_law, float(load_profile(label)["flow.scale"]))
    raise InputError(f"program '{label}': a flow-mode job, but the flow output's scale it was posted with is not "
                     "known (post it with paintcam post first)")


def verify_job(programs: list[str | Path], job_dir: str | Path, progress: Progress | None = None) -> dict[str, Any]:
    """Read each program (a main file; its parts are found beside it), simulate it, compare. Writes
    ``JOB_DIR/verify_<label>.png`` and ``report.json``'s ``verify``. Each program runs through its target's
    controller model (the profile's ``[controller]``) and through the ideal one (every move at its
    programmed speed, under ``ideal``). ``passed``: on its controller model the program paints the executed
    motion's canvas within RMSE 0.005 and takes its time within 2 % (with no model: 0.002 and 1 %)."""
    from ..plan import simulate as plan_canvases
    from ..verify import compare, read_program, simulate
    from . import plots
    from .planfile import read_plan

    job = Path(job_dir)
    report = _report(job)
    _refuse_wall(report, job, "paintcam verify")
    cell = job_cell(report, job)
    plan = read_plan(job / "plan.npz")
    target = _target_canvas(job)
    canvases = plan_canvases(plan)
    planned = canvases[-1] if canvases else np.zeros(plan.shape, np.float32)
    executed, executed_time = _executed_canvas(job, plan)
    strokes = [layer.stroke for layer in plan.layers if len(layer.paths)]
    from .motionfile import read_motion

    meta, _ = read_motion(job / "motion.npz")
    results: dict[str, Any] = {}
    for i, prog in enumerate(programs):
        path = Path(prog)
        label = path.parent.name if path.parent.parent.name == "programs" else path.suffix.lstrip(".")
        if progress:
            progress(f"{label}: reading", i / len(programs))
        t0 = time.perf_counter()
        rb = read_program([path])
        controller, model_note = _controller(report, label)
        flow = _flow_model(report, label, plan)
        delays = (float(meta.get("valve_on_delay_s", 0.0)), float(meta.get("valve_off_delay_s", 0.0)))
        ideal = simulate(rb, strokes, plan.shape, plan.px_per_mm, cell, *delays, flow=flow)
        sim = simulate(rb, strokes, plan.shape, plan.px_per_mm, cell, *delays, controller=controller, flow=flow)
        fig = compare(sim, target, planned, executed, plan.px_per_mm, plan.paint_time_s, executed_time)
        fig["ideal"] = {k: v for k, v in compare(ideal, target, planned, executed, plan.px_per_mm, plan.paint_time_s,
                                                 executed_time).items() if k != "plan_paint_time_s"}
        fig["ideal"]["time_vs_executed"] = ideal.time_s / executed_time - 1.0 if executed_time else None
        fig["controller"] = {"name": controller.name, "source": controller.source, "note": model_note,
                             **sim.controller}
        fig["rmse_modelled_vs_ideal"] = float(np.sqrt(np.mean((sim.canvas.astype(np.float64) - ideal.canvas) ** 2)))
        fig["program"] = str(path)
        fig["files_read"] = len(rb.files)
        fig["moves"] = rb.n_moves
        fig["time_vs_executed"] = sim.time_s / executed_time - 1.0 if executed_time else None
        rmse_bound, time_bound = (ROUND_TRIP_RMSE, TIME_TOLERANCE) if controller.ideal else (
            MODELLED_FLOW_RMSE if flow is not None else MODELLED_RMSE, MODELLED_TIME_TOLERANCE)
        fig["modulate"] = "flow" if flow is not None else "speed"
        fig["bounds"] = {"rmse_vs_executed": rmse_bound, "time_vs_executed": time_bound}
        problems = []
        on = "" if controller.ideal else f" on its controller model ({controller.name})"
        if fig["rmse_vs_executed"] > rmse_bound:
            problems.append(f"paints the executed motion's canvas only within RMSE {fig['rmse_vs_executed']:.4f}{on} "
                            f"(bound {rmse_bound})")
        if fig["time_vs_executed"] is not None and abs(fig["time_vs_executed"]) > time_bound:
            what = (f"takes {sim.time_s:,.1f} s{on} against the motion's {executed_time:,.1f} s "
                    f"(bound {100 * time_bound:g} %)")
            if flow is None:
                problems.append(what)
            else:
                # flow mode: the flow follows the controller's own speed, so its time law is not the paint's
                fig.setdefault("warnings", []).append(what + ": in flow mode the dose does not depend on it")
        if sim.unmatched_spray_s > UNMATCHED_SPRAY_S:
            problems.append(f"sprays {sim.unmatched_spray_s:.2f} s at standoffs no layer has")
        stops = sim.controller.get("predicted_stops", 0)
        if stops:
            fig.setdefault("warnings", []).append(
                f"{stops:,} stops the program did not ask for{on}: " + ", ".join(
                    f"{k.replace('_', ' ')} {v:,}" for k, v in sim.controller["stops"].items() if v))
        fig["passed"] = not problems
        fig["problems"] = problems
        fig["compute_s"] = time.perf_counter() - t0
        picture = f"verify_{label}.png"
        write_figure(job / picture, plots.verify_figure(
            plan, sim.canvas, planned, executed,
            f"dry run of {path.name} on {controller.name}: {sim.time_s:,.0f} s, RMSE vs target "
            f"{fig['rmse_vs_target']:.4f}", None if controller.ideal else ideal.canvas, sim.speed_ratio))
        fig["picture"] = picture
        results[label] = fig
    report = _report(job)
    report.setdefault("verify", {}).update(results)
    write_report(job, report)
    if progress:
        progress("done", 1.0)
    return results
