"""The step wedge's programs: the job's machine sprays the wedge of its marker layout, for the closed loop.

The wedge (:class:`paintcam.measure.Layout`'s ``wedge``, in the picture's top margin, canvas frame) is a
row of spot bursts of the job's finest stroke: at each step the gun stands still at the step's point at that
stroke's standoff, sprays for the step's ``dwell_s``, stops, and moves on. A photo of the wall measures them
(:func:`paintcam.measure.measure_photo`) to calibrate the photometry and the gun.

The programs are made as the job's own are (:func:`paintcam.job.post_job`): the bursts are a one-layer plan
of one-point paths with the finest stroke, timed by the motion stage on the cell's limits
(:func:`paintcam.motion.plan_motion`: the approach from the clearance above the first step, straight
spray-off links between the steps at the standoff, the retract), its move rows
(:func:`paintcam.motion.moves`, the format of ``motion.npz``) built into a :class:`paintcam.post.Program` by
:func:`paintcam.post.build_program`, fitted to each target's controller and emitted through the target's
profile and its pre-flight checks. A burst is, in the Program's verbs, a move that ends in an exact stop at
the step, ``SprayOn``, ``Dwell(dwell_s)``, ``SprayOff``: each template writes that with an output that acts
while the machine stands (G-code: ``M64 P0 / G4 P<t> / M65 P0``, the immediate outputs, since a queued
M62 would switch only when the next move starts, after the dwell; RAPID: ``SetDO`` after a fine point
around ``WaitTime \\InPos``; KRL: a ``TRIGGER WHEN DISTANCE=1`` at the exact-stop end point, ``WAIT SEC``,
then a plain ``$OUT``; URScript: ``set_standard_digital_out`` after a blocking ``movep(..., r=0)``,
``sleep``).

Valve delays (``motion.npz``'s ``valve_on_delay_s`` / ``valve_off_delay_s``): the job sends its commands
early on the move; a burst stands still instead. The spray-on command is given on arrival, the dwell is
``dwell_s + on_delay - off_delay`` (the paint itself lasts ``dwell_s``), and after the spray-off command the
gun stands ``off_delay`` more with the spray off (a second, spray-off dwell) before it moves on.

Files: ``JOB/wedge/programs/<target>/`` (one folder per target, swapped in whole, as ``programs/<target>/``),
program name ``<name>_wedge``. Nothing is written if any step is outside the cell's reach or travel, if a
target's pre-flight check fails, or if a program read back does not spray the wedge as laid out.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..base import InputError, write_folder

if TYPE_CHECKING:
    from ..measure import Layout

__all__ = ["WEDGE_FOLDER", "write_wedge_programs"]

WEDGE_FOLDER = Path("wedge") / "programs"


def write_wedge_programs(job_dir: str | Path, targets: Sequence[str] = ("all",), post_dir: str | Path | None = None,
                         name: str | None = None, layout: Layout | None = None) -> dict[str, Any]:
    """Write the programs that spray the wedge of the job in ``job_dir`` into ``JOB/wedge/programs/<target>/``.

    ``targets``: target names, ``"all"`` the shipped ones (:data:`paintcam.job.SHIPPED_TARGETS`); ``post_dir``:
    a folder of the user's own post-processors (as ``paintcam post --post-dir``); ``name``: the job's name
    (default: the job folder's), the programs are ``<name>_wedge``; ``layout``: the marker layout (default:
    :func:`paintcam.job.job_layout`, the job's ``markers.json`` or the default layout).

    Every target is rendered and its program read back (``paintcam.verify.read_program``) and checked before
    any is written: one spray-on dwell per step, in the layout's order, each standing at the step's point
    (within the output's length precision) for the step's dwell (within its time precision), the spray off
    during every move. Returns, for report.json: the stroke, the steps, the cell check, and per target the
    files and those checks (``targets[<target>]["checks"]``, ``passed``). Raises :class:`InputError` (one
    line, nothing written) for a job without motion, a step outside the cell's reach or travel, or a failed
    pre-flight check.
    """
    from ..post import load_profile
    from .markerfile import job_layout
    from .motionfile import read_motion_file
    from .planfile import read_plan
    from .programs import _report, _targets, job_cell

    job = Path(job_dir)
    if not job.is_dir():
        raise InputError(f"job '{job}': no such folder")
    report = _report(job)
    if report.get("stations") is not None:
        first = job / report["stations"][0]["folder"]
        raise InputError(f"job '{job}': a wall in {len(report['stations'])} station(s); the wedge is sprayed by one "
                         f"station's machine: write it for a station's job, e.g. {first}")
    cell = job_cell(report, job)
    plan = read_plan(job / "plan.npz")
    if plan.flow_law is not None:
        raise InputError(f"job '{job}': planned with --modulate flow; the wedge's bursts are full-flow spot dwells "
                         "and its programs do not set the flow regulator's output: plan the job with --modulate speed "
                         "to spray the wedge from it")
    meta, _ = read_motion_file(job / "motion.npz")
    source = "given" if layout is not None else "markers.json" if (job / "markers.json").is_file() else "default"
    layout = layout if layout is not None else job_layout(job, report)
    if not layout.wedge:
        raise InputError(f"job '{job}': its marker layout has no wedge")
    k, finest = min(enumerate(plan.layers), key=lambda kl: kl[1].stroke.diameter_mm)
    if not math.isclose(layout.wedge_diameter_mm, finest.stroke.diameter_mm, rel_tol=1e-6, abs_tol=1e-6):
        raise InputError(f"job '{job}': its wedge is laid out for a {layout.wedge_diameter_mm:g} mm stroke, but the "
                         f"job's finest is {finest.stroke.diameter_mm:g} mm; write the markers again "
                         "(paintcam markers)")
    delays = (float(meta.get("valve_on_delay_s", 0.0)), float(meta.get("valve_off_delay_s", 0.0)))
    motion, rows = _wedge_motion(plan, finest, layout.wedge, cell, delays, job)
    checked = _check_reach(cell, motion, layout.wedge, job)
    names = _targets(list(targets), post_dir)
    job_name = name if name is not None else job.resolve().name
    wedge_name = f"{job_name}_wedge"
    motion_meta = {"cell": meta.get("cell", cell.name), "valve_on_delay_s": delays[0], "valve_off_delay_s": delays[1]}
    rendered = []
    for target in names:
        profile = load_profile(target, post_dir)
        program, em, fit = _emit(profile, target, post_dir, cell, wedge_name, motion_meta, {k + 1: rows},
                                 report.get("layers", []), layout.wedge, finest.stroke)
        checks = _check_program(em, profile, layout.wedge, finest.stroke.standoff_mm, delays)
        if not checks["passed"]:
            raise InputError(f"target {target}: the wedge's program does not read back as laid out: "
                             f"{checks['problems'][0]}; nothing was written")
        rendered.append((target, program, em, fit, checks))
    out: dict[str, Any] = {}
    for target, program, em, fit, checks in rendered:
        folder = WEDGE_FOLDER / target
        files = write_folder(job / folder, {n: t.encode("ascii") for n, t in em.files.items()})
        out[target] = {"folder": str(folder), "main": em.main, "files": [f.name for f in files], "parts": em.parts,
                       "moves": len(program.moves), "lines": sum(t.count("\n") for t in em.files.values()),
                       "programmed_time_s": program.time_s,
                       "time_s": fit.get("modelled_time_s", program.time_s),
                       "warnings": em.meta.get("warnings", []), "checks": checks}
    return {
        "folder": str(WEDGE_FOLDER),
        "program": wedge_name,
        "layout": source,
        "stroke": {"layer": k + 1, "diameter_mm": finest.stroke.diameter_mm, "sigma_mm": finest.stroke.sigma_mm,
                   "standoff_mm": finest.stroke.standoff_mm, "peak_rate_per_s": finest.stroke.peak_rate_per_s},
        "steps": [{"step": i + 1, "x_mm": s.x_mm, "y_mm": s.y_mm, "dwell_s": s.dwell_s}
                  for i, s in enumerate(layout.wedge)],
        "valve_on_delay_s": delays[0], "valve_off_delay_s": delays[1],
        "spray_time_s": float(sum(s.dwell_s for s in layout.wedge)),
        "motion_time_s": float(rows["t_s"][-1]),
        "cell": checked,
        "targets": out,
        "passed": all(t["checks"]["passed"] for t in out.values()),
    }


# ---------------------------------------------------------------------------------------------------------------
# the motion: a one-layer plan of one-point paths, timed on the cell

def _wedge_motion(plan, finest, steps, cell, delays: tuple[float, float], job: Path):
    """The wedge's motion (one layer: approach, a burst per step, links, retract) and its move rows in
    ``motion.npz``'s format, the bursts standing still for the valve delays (module docstring)."""
    from ..motion import MotionSettings, moves, plan_motion
    from ..plan import Layer, Toolpath

    xy = np.array([[s.x_mm, s.y_mm] for s in steps], float)
    dwell = np.array([s.dwell_s for s in steps], float)
    for i, s in enumerate(steps):
        if not (math.isfinite(s.x_mm) and math.isfinite(s.y_mm) and math.isfinite(s.dwell_s) and s.dwell_s > 0):
            raise InputError(f"job '{job}': wedge step {i + 1} ({s.x_mm}, {s.y_mm}) mm, {s.dwell_s} s: a step needs "
                             "a finite point and a positive dwell")
    if len(xy) > 1 and (np.linalg.norm(np.diff(xy, axis=0), axis=1) <= 1e-6).any():
        raise InputError(f"job '{job}': two consecutive wedge steps on one point; every burst needs a spot of its own")
    on_d, off_d = delays
    short = next((i for i, d in enumerate(dwell) if d + on_d - off_d <= 0), None)
    if short is not None:
        raise InputError(f"job '{job}': wedge step {short + 1}'s dwell {dwell[short]:g} s is shorter than the valve "
                         f"delays allow (on {on_d:g} s, off {off_d:g} s)")
    paths = Toolpath.from_paths([p[None] for p in xy], [False] * len(xy))
    layer = Layer(finest.stroke, paths, dwell, 1, 0.0, 0.0)
    pseudo = dataclasses.replace(plan, layers=(layer,), flow_law=None)
    settings = MotionSettings(limits=cell.limits, loop_iterations=0,
                              bounds_mm=cell.travel_mm if cell.kind == "gantry" else cell.envelope_mm)
    motion = plan_motion(pseudo, settings)
    # commands at the trajectory's own points (no early commands): the valve delays are stood out below
    rows = moves(motion.layers[0], 0.0, 0.0)
    return motion, _stand_out_delays(rows, on_d, off_d)


def _stand_out_delays(rows: dict[str, np.ndarray], on_d: float, off_d: float) -> dict[str, np.ndarray]:
    """Rows with every burst's spray-on dwell ``dwell + on_d - off_d`` and a spray-off dwell of ``off_d``
    after it (the paint, ``on_d`` after its command and ``off_d`` after its stop, lasts ``dwell`` and ends
    before the gun moves); later rows shifted by the time added."""
    if on_d == 0.0 and off_d == 0.0:
        return rows
    xyz, speed, kind, spray, t = (rows[c] for c in ("xyz_mm", "speed_mm_s", "kind", "spray", "t_s"))
    dt = np.diff(t, prepend=t[0])
    out: dict[str, list] = {c: [] for c in ("xyz_mm", "speed_mm_s", "kind", "spray", "dt")}

    def add(i: int, dt_i: float, sp: bool) -> None:
        out["xyz_mm"].append(xyz[i])
        out["speed_mm_s"].append(0.0 if dt_i <= 0 or i == 0 else speed[i])
        out["kind"].append(kind[i])
        out["spray"].append(sp)
        out["dt"].append(dt_i)

    for i in range(len(t)):
        burst_end = i > 0 and spray[i - 1] and not spray[i]   # the spray-off row, a dwell of the burst after the on
        if burst_end:
            add(i, float(dt[i]) + on_d - off_d, False)
            if off_d > 0:
                add(i, off_d, False)
        else:
            add(i, float(dt[i]), bool(spray[i]))
    return {"xyz_mm": np.array(out["xyz_mm"], float), "speed_mm_s": np.array(out["speed_mm_s"], float),
            "kind": np.array(out["kind"], np.int8), "spray": np.array(out["spray"], bool),
            "t_s": float(t[0]) + np.cumsum(out["dt"])}


def _step_of(xyz: tuple[float, float, float], steps) -> int:
    """The (0-based) step whose point is nearest ``xyz`` in x and y."""
    return int(np.argmin([math.hypot(xyz[0] - s.x_mm, xyz[1] - s.y_mm) for s in steps]))


def _check_reach(cell, motion, steps, job: Path) -> dict[str, Any]:
    """The cell's checks on the wedge's motion (every step, the approach and the retract): one line naming the
    first step the machine cannot reach, and the limit, else the check's figures."""
    from ..motion import BLOCKING_FINDINGS, check_motion

    checked = check_motion(cell, motion)
    # a step's own point first (its approach or retract above it: only when the step itself is fine)
    bad = sorted((f for f in checked["findings"] if f["kind"] in BLOCKING_FINDINGS), key=lambda f: f["point"] < 0)
    if bad:
        f = bad[0]
        xyz = tuple(f["xyz_mm"])
        k = f["point"] if f["point"] >= 0 else _step_of(xyz, steps)
        where = (f"wedge step {k + 1} of {len(steps)}" if f["point"] >= 0 else
                 f"the {'approach' if k == 0 else 'retract'} above wedge step {k + 1} of {len(steps)}")
        at = ", ".join(f"{c:.1f}" for c in xyz)
        more = len(bad) - 1
        also = f" (and {more} more point{'s' if more > 1 else ''})" if more else ""
        raise InputError(f"job '{job}': {where} at ({at}) mm (canvas frame) {_limit(cell, f)}{also}; "
                         "nothing was written. The wedge lies outside the picture, in its top margin: spray it with a "
                         "cell whose travel or reach holds it (docs/cells.md), or move it with paintcam markers --gap-mm")
    return {"name": cell.name, "kind": cell.kind, "source": cell.source, "checked_points": checked["checked_points"],
            "counts": checked["counts"],
            "warnings": [f"{n} wedge point(s) with finding '{kind}'" for kind, n in checked["counts"].items() if n]}


def _limit(cell, finding: dict[str, Any]) -> str:
    """What limit the finding's point breaks, in words."""
    xyz = finding["xyz_mm"]
    box, what = ((cell.travel_mm, "axis travel (axes.travel_mm)") if finding["kind"] == "travel" else
                 (cell.envelope_mm, "work envelope (safety.envelope_mm)") if finding["kind"] == "envelope" else
                 (None, ""))
    if box is None:
        return f"is out of cell '{cell.name}''s reach: {finding['detail']}"
    axes = [f"{'xyz'[a]} {xyz[a]:.1f} {'<' if xyz[a] < lo else '>'} {lo if xyz[a] < lo else hi:g}"
            for a, (lo, hi) in enumerate(box) if not lo - 1e-9 <= xyz[a] <= hi + 1e-9]
    return (f"is outside cell '{cell.name}''s {what} {[list(b) for b in box]} mm: {', '.join(axes)} mm")


# ---------------------------------------------------------------------------------------------------------------
# the programs

def _emit(profile, target: str, post_dir, cell, wedge_name: str, meta: dict, layers: dict, layer_table: list,
          steps, stroke):
    """The wedge's Program for ``profile``'s target (the job's builder and fit), with a comment before every
    step, and its rendered files (pre-flight checked)."""
    from ..post import build_program, emit, fit_settings, fit_to_controller, program_settings

    program = build_program(wedge_name, meta, layers, layer_table, program_settings(profile, cell))
    program = _annotated(program, steps, stroke)
    program, fit = fit_to_controller(program, profile.controller, cell, fit_settings(profile))
    em = emit(program, target, cell, post_dir, wedge_name)
    return program, em, fit


def _annotated(program, steps, stroke):
    """``program`` with its comments saying what it sprays: a header, and one before the move to every step
    (not between a move and its burst: a template reads the burst from the instructions beside the switch)."""
    from ..post import Comment

    ins = list(program.instructions)
    # short: a comment is cut at the profile's comments.max_length (RAPID: 78), which must not leave a trailing space
    out = [Comment(f"wedge: {len(steps)} spot bursts, stroke {stroke.diameter_mm:g} mm at standoff "
                   f"{stroke.standoff_mm:g} mm")]
    bursts = [i for i, x in enumerate(ins) if x.op == "Dwell" and i > 0 and ins[i - 1].op == "SprayOn"]
    before = {}
    for n, i in enumerate(bursts[:len(steps)]):
        j = i - 1
        while j >= 0 and ins[j].op not in ("MoveL", "MoveJ"):
            j -= 1
        s = steps[n]
        before[j] = Comment(f"wedge step {n + 1}: spot burst of {s.dwell_s:.3f} s at x {s.x_mm:.3f} y {s.y_mm:.3f} mm")
    for i, x in enumerate(ins):
        if x.op == "Comment":
            continue   # build_program's job and layer comments: the header above says it for the wedge
        if i in before:
            out.append(before[i])
        out.append(x)
    return dataclasses.replace(program, instructions=tuple(out))


def _check_program(em, profile, steps, standoff_mm: float, delays: tuple[float, float]) -> dict[str, Any]:
    """Read the rendered files back with paintcam's reader of the profile's language (from a temporary folder)
    and check them against the steps: the numbers for report.json, ``passed`` and the ``problems``."""
    from ..verify import read_program

    with tempfile.TemporaryDirectory(prefix="paintcam-wedge-") as d:
        for fname, text in em.files.items():
            (Path(d) / fname).write_text(text, encoding="ascii")
        rb = read_program([Path(d) / em.main], profile["target.language"])
    unit = {"mm": 1.0, "m": 1e3}[profile["units.length"]]
    tol_mm = 0.5 * 10.0 ** -profile["precision.length"] * unit + 1e-9
    tol_s = 0.5 * 10.0 ** -profile["precision.time"] + 1e-9
    on_d, off_d = delays
    problems: list[str] = []
    spray_dwells = np.flatnonzero(rb.is_dwell & rb.spray)
    if len(spray_dwells) != len(steps):
        problems.append(f"{len(spray_dwells)} spray-on dwell(s), not the wedge's {len(steps)}")
    moving_on = np.flatnonzero(~rb.is_dwell & rb.spray)
    if len(moving_on):
        problems.append(f"the spray is on during {len(moving_on)} move(s), the first to "
                        f"({', '.join(f'{c:.3f}' for c in rb.xyz_mm[moving_on[0]])}) mm")
    bursts = []
    for n, (r, s) in enumerate(zip(spray_dwells, steps)):
        xyz = rb.xyz_mm[r]
        pos_err = float(np.max(np.abs(xyz - np.array([s.x_mm, s.y_mm, standoff_mm]))))
        dwell = float(rb.dwell_s[r])
        # stood with the spray off after the burst, before the next move (the valve's off delay)
        j, settle = r + 1, 0.0
        while j < len(rb.is_dwell) and rb.is_dwell[j] and not rb.spray[j]:
            settle += float(rb.dwell_s[j])
            j += 1
        paint = dwell - on_d + off_d
        bursts.append({"step": n + 1, "x_mm": float(xyz[0]), "y_mm": float(xyz[1]), "z_mm": float(xyz[2]),
                       "dwell_s": dwell, "paint_s": paint, "expected_dwell_s": s.dwell_s,
                       "time_error_s": paint - s.dwell_s, "position_error_mm": pos_err, "settle_s": settle})
        if abs(paint - s.dwell_s) > tol_s:
            problems.append(f"step {n + 1} sprays {paint:.4f} s, not {s.dwell_s:.4f} s")
        if pos_err > tol_mm:
            problems.append(f"step {n + 1}'s burst stands at ({', '.join(f'{c:.4f}' for c in xyz)}) mm, "
                            f"{pos_err:.4f} mm from ({s.x_mm:g}, {s.y_mm:g}, {standoff_mm:g})")
        if settle < off_d - tol_s:
            problems.append(f"step {n + 1}: the gun moves {off_d - settle:.3f} s before the paint stops")
    moves = ~rb.is_dwell
    return {
        "language": profile["target.language"],
        "spray_dwells": int(len(spray_dwells)),
        "dwells": int(np.count_nonzero(rb.is_dwell)),
        "moves": int(np.count_nonzero(moves)) - 1,
        "spray_on_moves": int(len(moving_on)),
        "tolerance_s": tol_s, "tolerance_mm": tol_mm,
        "max_time_error_s": max((abs(b["time_error_s"]) for b in bursts), default=None),
        "max_position_error_mm": max((b["position_error_mm"] for b in bursts), default=None),
        "bursts": bursts,
        "passed": not problems,
        "problems": problems,
    }
