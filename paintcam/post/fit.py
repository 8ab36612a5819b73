"""A :class:`Program` made for the controller that runs it (speed mode).

A controller plans its own speed over the moves it has buffered (:mod:`paintcam.motion.controller`), so a
program whose every move carries the plan's mean speed does not paint what the plan computed: it slows
where speeds change, where moves are shorter than its cycle, and where its look-ahead is too short to stop
in. :func:`fit_to_controller` changes the program so that the controller's time law reproduces the plan's
time along the path:

1. **Merge.** Within a run of straight moves of one kind with no command between them, a move too short for
   the controller (its time under ``time_margin`` x the controller's shortest move, or shorter than its
   share of the look-ahead needs to stop from its speed: v² / (2 a N)) merges into the neighbour whose
   speed is closer, while every point they pass stays within ``chord_mm`` of the merged move. The merged
   move takes the same time over the same path: the paint moves along it by at most its length.
2. **Speeds.** The controller model times the program; every straight move's speed is scaled by its
   modelled time over its planned time (to the power ``gain``), and again, ``iterations`` times (the
   motion loop does the same through Ruckig); the best round is kept. Speeds stay within
   [``min_speed_mm_s``, ``max_speed_mm_s``] and the machine's limit along the move, and no move is
   programmed shorter than the controller's shortest move (nor, with 5 % margin, too short to blend).
3. **Stuck moves.** A move still more than ``stuck_error`` off its time (the plan changes speed from move
   to move faster than the controller, which joins moves at the slower one's speed, follows) merges into a
   neighbour as in 1, and 2 runs again; ``stuck_rounds`` times at most.

Units: mm, s, mm/s. A fitted move's ``time_s`` is its programmed time (length over speed); the controller
model's time is in the figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..motion import Controller, FlowLaw, position_at, time_at_distance, time_moves
from .program import Dwell, MoveJ, MoveL, Program, SprayOff, SprayOn

__all__ = ["FitSettings", "fit_flow", "fit_to_controller"]


@dataclass(frozen=True)
class FitSettings:
    chord_mm: float = 0.2            # merged moves pass within this of every point they replace
    time_margin: float = 1.05        # a move shorter than this x the controller's shortest move merges
    lookahead_margin: float = 1.2    # ... or shorter than this x its share of the stopping distance
    iterations: int = 8
    gain: float = 0.7                # the loop scales speeds by (modelled / planned time) ** gain
    stuck_error: float = 0.1         # a move still this far off its time after the loop merges into a neighbour
    stuck_rounds: int = 2            # ... and the loop runs again, this many times at most
    min_speed_mm_s: float = 0.01
    max_speed_mm_s: float = 5000.0
    flow_per_move: int = 0           # flow mode: most flow commands on one move (0: no limit)
    flow_step: float = 0.01          # flow mode: a command closer than this (of the range) to the one in force is left out
    flow_resolution: float = 0.0     # flow mode: the output's step (of the range)
    flow_cut_blend_mm: float = -1.0  # flow mode: >= 0 when the target cuts a move at each command (G-code: M67 before a G1 piece): the fit cuts them itself, the pieces blending by this
    flow_exact: bool = True          # flow mode: each command's value from the paint its interval must lay, on the final program's time law


def _rows(program: Program, start: tuple[float, float, float]):
    """The program's moves and dwells as controller rows (paintcam.verify's Readback layout)."""
    xyz, speed, blend, dwell, is_dwell, index = [start], [0.0], [0.0], [0.0], [False], [-1]
    for k, ins in enumerate(program.instructions):
        if isinstance(ins, MoveL | MoveJ):
            xyz.append(ins.xyz_mm)
            speed.append(ins.speed_mm_s)
            blend.append(ins.blend_mm)
            dwell.append(0.0)
            is_dwell.append(False)
            index.append(k)
        elif isinstance(ins, Dwell):
            xyz.append(xyz[-1])
            speed.append(0.0)
            blend.append(0.0)
            dwell.append(ins.time_s)
            is_dwell.append(True)
            index.append(k)
    return (np.asarray(xyz, float), np.asarray(speed, float), np.asarray(blend, float), np.asarray(dwell, float),
            np.asarray(is_dwell, bool), np.asarray(index))


def _accel(cell, xyz: np.ndarray) -> np.ndarray:
    d = np.diff(xyz, axis=0, prepend=xyz[:1])
    n = np.linalg.norm(d, axis=1)
    u = np.divide(d, n[:, None], out=np.tile([1.0, 0.0, 0.0], (len(d), 1)), where=n[:, None] > 0)
    return cell.limits.along(u)[1]


def _within_chord(points: list[tuple[float, ...]], a: tuple[float, ...], b: tuple[float, ...], chord_mm: float) -> bool:
    """Whether every point lies within ``chord_mm`` of the segment a-b, strictly between its ends."""
    ab = [bj - aj for aj, bj in zip(a, b)]
    n2 = sum(x * x for x in ab)
    if n2 <= 0:
        return False
    for p in points:
        ap = [pj - aj for aj, pj in zip(a, p)]
        t = sum(x * y for x, y in zip(ap, ab)) / n2
        if not 0.0 < t < 1.0 or math.dist([t * x for x in ab], ap) > chord_mm:
            return False
    return True


def _merge_run(run: list[MoveL], start: tuple[float, float, float], too_short, chord_mm: float, stuck: set[int]
               ) -> list[MoveL]:
    """Merge the short moves of one run (consecutive straight moves from ``start``), and those in ``stuck``
    (by ``id``), each into the neighbour whose speed is closer (the paint it moves along the path is the
    smaller), while the chord allows."""
    pts = [tuple(float(x) for x in start)] + [m.xyz_mm for m in run]
    # each merged move: [first point index, last point index, time, stuck]
    moves: list[list] = [[k, k + 1, m.time_s, id(m) in stuck] for k, m in enumerate(run)]

    def length(m) -> float:
        return math.dist(pts[m[1]], pts[m[0]])

    def speed(m) -> float:
        return length(m) / m[2] if m[2] > 0 else math.inf

    def can(a, b) -> bool:
        return a[2] > 0 and b[2] > 0 and _within_chord(pts[a[0] + 1:b[1]], pts[a[0]], pts[b[1]], chord_mm)

    i = 0
    while i < len(moves):
        m = moves[i]
        if m[2] <= 0 or not (m[3] or too_short(length(m), m[2])):
            i += 1
            continue
        # the neighbour of closer speed first; the chord check (the costly part) only as far as needed
        v = speed(m)
        near = sorted((j for j in (i - 1, i + 1) if 0 <= j < len(moves)), key=lambda j: abs(speed(moves[j]) - v))
        j = next((j for j in near if can(moves[min(i, j)], moves[max(i, j)])), None)
        if j is None:
            i += 1
            continue
        a, b = min(i, j), max(i, j)
        moves[a:b + 1] = [[moves[a][0], moves[b][1], moves[a][2] + moves[b][2], False]]
        i = a   # look at the merged move again
    out = []
    for first, last, t, _ in moves:
        end = run[last - 1]
        out.append(MoveL(end.xyz_mm, math.dist(pts[last], pts[first]) / t if t > 0 else end.speed_mm_s,
                         t, end.blend_mm, end.kind))
    return out


def _merge(program: Program, c: Controller, cell, s: FitSettings, stuck: set[int] | None = None
           ) -> tuple[list, int]:
    """Step 1 of the module docstring: the instructions with short moves (and the ``stuck`` ones, by
    ``id``) merged, and how many merged."""
    t_min = max(c.min_move_s, c.stop_below_s) * s.time_margin
    a_path = float(min(cell.limits.accel_mm_s2)) if c.accel_mm_s2 <= 0 else c.accel_mm_s2
    n_ahead = max(0, c.lookahead_moves)

    def too_short(length: float, time_s: float) -> bool:
        if time_s < t_min:
            return True
        v = length / time_s
        return n_ahead > 0 and length * n_ahead < s.lookahead_margin * v * v / (2.0 * a_path)

    out: list = []
    merged = 0
    run: list[MoveL] = []
    run_start: tuple[float, float, float] | None = None
    position: tuple[float, float, float] | None = None

    def flush() -> None:
        nonlocal merged, run, run_start
        if run:
            new = _merge_run(run, run_start, too_short, s.chord_mm, stuck or set()) if run_start is not None else run
            merged += len(run) - len(new)
            out.extend(new)
        run, run_start = [], None

    for ins in program.instructions:
        if ins.op == "Comment":
            if run:
                flush()
            out.append(ins)
            continue
        if isinstance(ins, MoveL) and run and ins.kind == run[-1].kind:
            run.append(ins)
        elif isinstance(ins, MoveL):
            flush()
            run, run_start = [ins], position
        else:
            flush()
            out.append(ins)
        if isinstance(ins, MoveL | MoveJ):
            position = ins.xyz_mm
    flush()
    return out, merged


def _loop(program: Program, instructions: list, controller: Controller, cell, settings: FitSettings, start):
    """Step 2: the speeds looped through the controller model; (rows' program index, the best speeds, their
    timing, the RMS history, the relative time error per row, the row lengths, which rows are straight)."""
    prog = replace(program, instructions=tuple(instructions))
    xyz, speed, blend, dwell, is_dwell, index = _rows(prog, start)
    accel = _accel(cell, xyz)
    d = np.diff(xyz, axis=0, prepend=xyz[:1])
    length = np.linalg.norm(d, axis=1)
    u = np.divide(d, length[:, None], out=np.zeros_like(d), where=length[:, None] > 0)
    v_machine = cell.limits.along(np.where(length[:, None] > 0, u, np.array([[1.0, 0.0, 0.0]])))[0]
    straight = np.array([k >= 0 and instructions[k].op == "MoveL" for k in index]) & (length > 0)
    planned = np.array([instructions[k].time_s if k >= 0 and instructions[k].op in ("MoveL", "MoveJ") else 0.0
                        for k in index])
    straight &= planned > 0
    hi = np.minimum(settings.max_speed_mm_s, v_machine)
    shortest = max(controller.stop_below_s * 1.05, controller.min_move_s)
    if shortest > 0:
        # no move programmed shorter than the controller's shortest (nor, with a margin, too short to blend)
        hi = np.minimum(hi, np.where(length > 0, length / shortest, hi))
    v = np.where(straight, np.clip(speed, settings.min_speed_mm_s, hi), speed)
    history: list[float] = []
    best = None
    for it in range(settings.iterations + 1):
        tm = time_moves(controller, xyz, v, blend, dwell, is_dwell, accel)
        modelled = tm.per_row_time(len(xyz))
        rel = np.where(straight, modelled / np.where(planned > 0, planned, 1.0) - 1.0, 0.0)
        rms = float(np.sqrt(np.mean(rel[straight] ** 2))) if straight.any() else 0.0
        history.append(rms)
        if best is None or rms < best[0]:
            best = (rms, v.copy(), tm, rel)
        if it == settings.iterations:
            break
        # damped: a move's speed also moves its neighbours' joins
        v = np.where(straight, np.clip(v * (1.0 + rel) ** settings.gain, settings.min_speed_mm_s, hi), v)
    assert best is not None   # the loop runs at least once
    _, v, tm, rel = best
    return index, v, tm, history, rel, length, straight


def fit_to_controller(program: Program, controller: Controller, cell, settings: FitSettings = FitSettings(),
                      start_xyz_mm: tuple[float, float, float] | None = None) -> tuple[Program, dict]:
    """The program made for ``controller`` (module docstring) and the figures of the fit: moves merged, the
    RMS relative time error per straight move before and after, the modelled time."""
    if controller.ideal:
        return program, {"merged_moves": 0, "iterations": 0}
    instructions, merged = _merge(program, controller, cell, settings)
    moves = [i for i in instructions if i.op in ("MoveL", "MoveJ")]
    start = start_xyz_mm if start_xyz_mm is not None else (moves[0].xyz_mm if moves else (0.0, 0.0, 0.0))
    index, v, tm, history, rel, length, straight = _loop(program, instructions, controller, cell, settings, start)
    rounds = [history]
    for _ in range(settings.stuck_rounds):
        # moves the loop could not bring within stuck_error of their time (a speed change faster than the
        # controller follows from move to move): merged into a neighbour, then looped again
        stuck = {id(instructions[k]) for r, k in enumerate(index) if k >= 0 and straight[r]
                 and abs(rel[r]) > settings.stuck_error}
        if not stuck:
            break
        again, more = _merge(replace(program, instructions=tuple(instructions)), controller, cell, settings, stuck)
        if more == 0:
            break
        instructions, merged = again, merged + more
        index, v, tm, history, rel, length, straight = _loop(program, instructions, controller, cell, settings,
                                                             start)
        rounds.append(history)
    history = [h for r in rounds for h in r]
    err_before = (float(np.abs(history[0])), history[0])
    out = list(instructions)
    for r, k in enumerate(index):
        if k >= 0 and out[k].op == "MoveL" and straight[r]:
            # the renderers write a move's speed as its length over its time: the programmed time
            out[k] = replace(out[k], speed_mm_s=float(v[r]), time_s=float(length[r] / v[r]))
    figures = {
        "controller": controller.name,
        "merged_moves": merged,
        "iterations": settings.iterations,
        "time_error_before_rms": err_before[1],
        "time_error_after": {"worst": float(np.abs(rel).max()) if straight.any() else 0.0,
                             "rms": float(np.sqrt(np.mean(rel[straight] ** 2))) if straight.any() else 0.0},
        "rms_history": history,
        "rounds": len(rounds),
        "modelled_time_s": tm.total_s,
        "predicted_stops": int(sum(tm.stops().values())),
        "distinct_speeds": len(np.unique(np.round(v[straight], 3))) if straight.any() else 0,
    }
    return replace(program, instructions=tuple(out)), figures



def _with_flow(m: MoveL, flow: tuple[tuple[float, float], ...]) -> MoveL:
    """``m`` with other flow commands (``dataclasses.replace`` without its introspection: it runs once or more
    per move)."""
    return MoveL(m.xyz_mm, m.speed_mm_s, m.time_s, m.blend_mm, m.kind, tuple(flow))


_COS_COLLINEAR = math.cos(math.radians(0.01))


def _collinear(a_start: tuple[float, ...], a: MoveL, b: MoveL) -> bool:
    """Whether b continues a (which starts at ``a_start``) within 0.01 degree (plain floats: it runs once
    per move)."""
    da = [p - q for p, q in zip(a.xyz_mm, a_start)]
    db = [p - q for p, q in zip(b.xyz_mm, a.xyz_mm)]
    na, nb = math.hypot(*da), math.hypot(*db)
    return na > 0 and nb > 0 and sum(x * y for x, y in zip(da, db)) >= na * nb * _COS_COLLINEAR


def _changes(flows: list[tuple[float, float]], step: float) -> int:
    """How many of ``flows`` a move keeps after thinning (:func:`_thin`, from its first command)."""
    if not flows:
        return 0
    return len(_thin(flows[1:], flows[0][1], step)) + 1


def _thin(flows: list[tuple[float, float]], last: float, step: float) -> list[tuple[float, float]]:
    """The commands of one move that change the one in force (``last``) by ``step`` or more (and every
    switch to or from 0)."""
    out = []
    for d, c in flows:
        if abs(c - last) >= step or (c == 0.0) != (last == 0.0):
            out.append((d, c))
            last = c
    return out


def _law(meta: dict) -> FlowLaw | None:
    """The regulator the motion's flow commands were computed for (``motion.npz``'s meta ``flow``)."""
    law = meta.get("flow")
    if not law:
        return None
    fields = {"law", "zero_command", "min_command", "lag_s", "commands", "rates"}
    return FlowLaw(**{k: tuple(v) if isinstance(v, list) else v for k, v in law.items() if k in fields})


def _rescale(flows: tuple[tuple[float, float], ...], factor: float, law: FlowLaw | None
             ) -> tuple[tuple[float, float], ...]:
    """The commands for the same paint per millimetre at ``factor`` times the speed (the rate times it,
    within the regulator's range; 0 stays 0)."""
    if law is None or abs(factor - 1.0) < 1e-12 or not flows:
        return flows
    d = np.array([f[0] for f in flows])
    c = np.array([f[1] for f in flows])
    q = np.clip(law.rate(c) * factor, law.min_rate, 1.0)
    return tuple(zip(d.tolist(), np.where(c > 0, law.command(q), 0.0).tolist()))


def _explicit(instructions) -> list:
    """Every straight move with the command in force at its start written out (a merged or rescaled move
    must not lean on a command its neighbour carries)."""
    out, cmd = [], None
    for ins in instructions:
        if isinstance(ins, MoveL) and cmd is not None and not (ins.flow and ins.flow[0][0] <= 1e-12):
            ins = _with_flow(ins, ((0.0, cmd), *ins.flow))
        if isinstance(ins, MoveL) and ins.flow:
            cmd = ins.flow[-1][1]
        out.append(ins)
    return out


def fit_flow(program: Program, controller: Controller, cell, settings: FitSettings = FitSettings()
             ) -> tuple[Program, dict]:
    """Flow mode: the program made for its controller.

    1. **Merge.** Straight moves of one kind in a row, collinear, at one speed, with no other instruction
       between them become one move while it keeps its commands within the target's (two spare), or while
       it is too short for the look-ahead to stop in (N moves of v² / (2 a N)); commands closer than one
       output cycle at the move's speed are left out (only the later would act). Moves at two speeds are
       not merged: one speed for both would slow the faster part below what the flow can follow. A move
       still shorter than the controller can blend (``time_margin`` x ``stop_below_cycles``: beside a
       spray switch or a corner) is slowed to last that long instead of stopping the controller. Commands
       on moves with the valve closed are left out.
    2. **The flow follows the controller.** The controller model times the program; every move's commands
       are scaled by its modelled mean speed over its programmed one. Where that asks for less than the
       regulator's least flow, the move over-paints: counted.
    3. **Early.** Every command is sent the regulator's lag early on the controller's time law (moved back
       along the path to where the TCP is that much earlier, within the run of straight moves it is in).
    4. **Thin.** A command that changes the one in force by less than ``flow_step`` of the range (at least
       the output's resolution) is left out, and a move keeps at most ``flow_per_move`` (those that change
       the least go first).
    5. **Cut** (``flow_cut_blend_mm`` >= 0, a target that cuts a move at each command, as G-code's M67
       before each G1 piece): the moves are cut at their commands here, as the template would, so that the
       controller model times the pieces the controller will plan (no piece under 1.5 cycles).
    6. **Exact values** (``flow_exact``): the final program is timed again, and every positive command
       takes the paint its interval must lay over the time the valve is open in it: it fires where the TCP
       passes its point (on the output's grid) and acts ``lag_s`` later until the next one acts; the paint
       is what the program laid on that stretch of path at its own programmed speeds before any of this
       (:func:`_paint_per_mm`). Steps 2-4 then only place the commands.

    Figures: moves merged, commands kept and left out, the controller model's time, predicted stops and
    the moves whose flow the regulator's range could not follow."""
    law = _law(program.meta)
    t_min = controller.stop_below_s * settings.time_margin   # shorter ones would stop the controller
    step = max(settings.flow_step, settings.flow_resolution)
    most = settings.flow_per_move
    out: list = []
    merged = 0
    start: tuple[float, float, float] | None = None      # where the move out[-1] starts
    position: tuple[float, float, float] | None = None   # where out[-1] ends
    explicit = _explicit(program.instructions)
    # the paint the program lays along its path (before any change: the truth the commands must keep)
    paint = _paint_per_mm(explicit, law) if law is not None and settings.flow_exact and not controller.ideal else None
    gap_s = controller.io_quantum_s if paint is not None else 0.0
    a_path = float(min(cell.limits.accel_mm_s2)) if controller.accel_mm_s2 <= 0 else controller.accel_mm_s2
    n_ahead = max(0, controller.lookahead_moves)
    for ins in explicit:
        if not isinstance(ins, MoveL):
            out.append(ins)
            if isinstance(ins, MoveJ):
                start, position = position, ins.xyz_mm
            continue
        prev = out[-1] if out else None
        same = isinstance(prev, MoveL) and abs(prev.speed_mm_s - ins.speed_mm_s) <= 1e-9 * max(prev.speed_mm_s, 1e-9)
        # at one speed, only while the merged move keeps its commands within the target's (two spare for the
        # commands the lag brings in from the next move)
        if isinstance(prev, MoveL) and gap_s > 0 and start is not None:
            # commands closer than one output cycle apart at the move's speed: only the later one would act
            # (the values are laid again from the paint at the end)
            thinned = _cycle_thin(prev.flow, ins.flow, math.dist(prev.xyz_mm, start),
                                  gap_s * max(prev.speed_mm_s, ins.speed_mm_s))
            if thinned != ins.flow:
                ins = _with_flow(ins, thinned)
        room = not most or _changes([*prev.flow, *ins.flow], step) <= max(1, most - 2) if isinstance(prev, MoveL) else True
        # a move too short for the look-ahead to stop in from its speed (v^2 / (2 a N) a move) merges with its
        # neighbour at the same speed even beyond the commands a move may carry (the fewest-commands rule then
        # keeps those that change most): detail lost in the flow costs less than the controller slowing down
        ahead = isinstance(prev, MoveL) and same and n_ahead > 0 and paint is not None and (
            math.dist(prev.xyz_mm, start) * n_ahead < settings.lookahead_margin * prev.speed_mm_s ** 2 / (2.0 * a_path)
            if start is not None else False)
        if (isinstance(prev, MoveL) and start is not None and prev.kind == ins.kind and _collinear(start, prev, ins)
                and same and (room or ahead)):
            base = math.dist(prev.xyz_mm, start)
            v = prev.speed_mm_s
            total = math.dist(ins.xyz_mm, start) / v if v > 0 else prev.time_s + ins.time_s
            joined = prev.flow + tuple((base + d, c) for d, c in ins.flow)
            out[-1] = MoveL(ins.xyz_mm, v, total, ins.blend_mm, ins.kind, joined)
            merged += 1
        else:
            out.append(ins)
            start = position
        position = ins.xyz_mm
    figures: dict = {"controller": controller.name, "merged_moves": merged, "flow_step": step}
    # a move still shorter than the controller can blend (next to a spray switch or a corner, where it cannot
    # merge) is slowed to last that long: a stop there would pile paint up (its commands keep its paint per mm)
    slowed = 0
    if t_min > 0:
        here = None
        for k, ins in enumerate(out):
            if isinstance(ins, MoveL) and here is not None and 0 < ins.time_s < t_min and ins.speed_mm_s > 0:
                length = math.dist(ins.xyz_mm, here)
                v = length / t_min
                out[k] = replace(ins, speed_mm_s=v, time_s=t_min, flow=_rescale(ins.flow, v / ins.speed_mm_s, law))
                slowed += 1
            if isinstance(ins, MoveL | MoveJ):
                here = ins.xyz_mm
    figures["slowed_moves"] = slowed
    # a command on a move with the valve closed does nothing (the first sprayed move carries its own, which
    # the lag brings back into the move before the valve opens)
    valve = False
    for k, ins in enumerate(out):
        if isinstance(ins, SprayOn | SprayOff):
            valve = isinstance(ins, SprayOn)
        elif isinstance(ins, MoveL) and ins.flow and not valve:
            out[k] = _with_flow(ins, ())
    fitted = replace(program, instructions=tuple(out))
    moves = [i for i in out if i.op in ("MoveL", "MoveJ")]
    xyz, speed, blend, dwell, is_dwell, index = _rows(fitted, moves[0].xyz_mm if moves else (0.0, 0.0, 0.0))
    length = np.linalg.norm(np.diff(xyz, axis=0, prepend=xyz[:1]), axis=1)
    tm = None if controller.ideal else time_moves(controller, xyz, speed, blend, dwell, is_dwell, _accel(cell, xyz))
    if tm is None:
        t_row = np.where(is_dwell, dwell, np.divide(length, speed, out=np.zeros_like(length), where=speed > 0))
        t_row[0] = 0.0
    else:
        t_row = tm.per_row_time(len(xyz))
    t0 = np.concatenate([[0.0], np.cumsum(t_row)[:-1]])

    def when(r: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The time the TCP is ``d`` into row ``r``'s move (the controller's time law, or linear)."""
        lin = t0[r] + np.divide(t_row[r] * d, length[r], out=np.zeros(len(r)), where=length[r] > 0)
        if tm is None:
            return lin
        t = time_at_distance(tm, r, d)
        return np.where(np.isfinite(t), t, lin)

    rows_of = {int(k): r for r, k in enumerate(index) if k >= 0}
    if tm is not None:
        # the flow follows the controller: each command's stretch (to the next command or the move's end)
        # scaled by the controller's mean speed over it against the programmed one (all at once: one
        # inversion of the time law for every command of the program)
        ks = [k for k, ins in enumerate(out) if isinstance(ins, MoveL) and ins.flow and ins.speed_mm_s > 0
              and k in rows_of]
        counts = np.array([len(out[k].flow) + 1 for k in ks], np.int64)
        r_all = np.repeat(np.array([rows_of[k] for k in ks], np.int64), counts)
        d_all = np.concatenate([[f[0] for f in out[k].flow] + [length[rows_of[k]]] for k in ks]) if ks else np.zeros(0)
        t_all = when(r_all, np.asarray(d_all, np.float64)) if ks else np.zeros(0)
        clipped = 0
        at = 0
        for k, n in zip(ks, counts.tolist()):
            ins = out[k]
            d, t = d_all[at:at + n], t_all[at:at + n]
            at += n
            dt, dd = np.diff(t), np.diff(d)
            v = np.divide(dd, dt, out=np.full(len(dd), ins.speed_mm_s), where=dt > 1e-12)
            factor = np.minimum(v / ins.speed_mm_s, 1.0)
            c = np.array([f[1] for f in ins.flow])
            if law is not None:
                q = law.rate(c) * factor
                clipped += int(np.any((c > 0) & (q < law.min_rate - 1e-9)))
                c = np.where(c > 0, law.command(np.clip(q, law.min_rate, 1.0)), 0.0)
            out[k] = _with_flow(ins, tuple(zip(d[:-1].tolist(), c.tolist())))
        figures.update({"modelled_time_s": tm.total_s, "predicted_stops": int(sum(tm.stops().values())),
                        "moves_below_least_flow": clipped,
                        "distinct_speeds": len(np.unique(np.round(speed[~is_dwell & (speed > 0)], 3)))})
    if law is not None:
        # sent the regulator's lag early, and half the output's cycle (the command waits for the next)
        early = law.lag_s + 0.5 * controller.io_quantum_s
        if early > 0:
            out = _send_early(out, index, xyz, length, when, t0, t_row, early, tm)
    # thin: against the command in force, then at most ``most`` per move
    positions: list = []     # where each instruction's move starts
    here = None
    for ins in out:
        positions.append(here)
        if isinstance(ins, MoveL | MoveJ):
            here = ins.xyz_mm
    last, dropped = -1.0, 0
    for k, ins in enumerate(out):
        if isinstance(ins, MoveL) and ins.flow:
            flows = _thin(list(ins.flow), last, step)
            if most and len(flows) > most:
                move_len = math.dist(ins.xyz_mm, positions[k]) if positions[k] is not None else flows[-1][0]
                flows = _fewer(flows, most, move_len, law)
            dropped += len(ins.flow) - len(flows)
            out[k] = _with_flow(ins, tuple(flows))
            if flows:
                last = flows[-1][1]
    if settings.flow_cut_blend_mm >= 0:
        out = _cut(out, settings.flow_cut_blend_mm, max(1.5 * controller.min_move_s, controller.io_quantum_s))
    if paint is not None:
        out, clipped, tm_final = _exact_values(out, law, controller, cell, paint)
        figures.update({"commands_below_least_flow": clipped, "modelled_time_s": tm_final.total_s,
                        "predicted_stops": int(sum(tm_final.stops().values()))})
    figures["flow_commands"] = sum(len(i.flow) for i in out if isinstance(i, MoveL))
    figures["flow_commands_left_out"] = dropped
    return replace(program, instructions=tuple(out)), figures


def _cycle_thin(before: tuple[tuple[float, float], ...], flows: tuple[tuple[float, float], ...], offset_mm: float,
                gap_mm: float) -> tuple[tuple[float, float], ...]:
    """``flows`` (of the move after one ``offset_mm`` long whose commands are ``before``) without the
    commands closer than ``gap_mm`` to the last one kept, switches to or from 0 and the move's first
    command excepted when nothing came before."""
    if not flows or gap_mm <= 0:
        return flows
    last_d = before[-1][0] - offset_mm if before else -math.inf
    last_c = before[-1][1] if before else None
    out = []
    for d, c in flows:
        if last_c is None or d - last_d >= gap_mm or (c == 0.0) != (last_c == 0.0):
            out.append((d, c))
            last_d, last_c = d, c
    return tuple(out)


def _spray_rows(out: list, index: np.ndarray) -> np.ndarray:
    """Whether the valve is open during each controller row (a row's instruction index ``index``)."""
    state, on = False, np.zeros(len(out), bool)
    for k, ins in enumerate(out):
        if isinstance(ins, SprayOn):
            state = True
        elif isinstance(ins, SprayOff):
            state = False
        on[k] = state
    return np.where(index >= 0, on[np.maximum(index, 0)], False)


def _paint_per_mm(out: list, law: FlowLaw) -> tuple[np.ndarray, np.ndarray]:
    """The paint the program lays along its path at its own programmed speeds, as (arc length (mm), paint
    (s of full flow) up to there): every straight move with the valve open lays ``rate(command) / speed``
    per millimetre between its commands; other moves, dwells and closed-valve moves lay none."""
    xyz, _, _, _, _, index = _rows(Program("", tuple(out), (), ""), _first_point(out))
    length = np.linalg.norm(np.diff(xyz, axis=0, prepend=xyz[:1]), axis=1)
    s0 = np.cumsum(length) - length
    on = _spray_rows(out, index)
    knots, commands, speeds = [0.0], [], []   # a stretch ends at each knot: its command (-1: none) and speed
    for r in range(1, len(index)):
        ins = out[index[r]]
        if length[r] <= 0:
            continue
        if not (isinstance(ins, MoveL) and on[r] and ins.flow and ins.speed_mm_s > 0):
            knots.append(s0[r] + length[r])
            commands.append(-1.0)
            speeds.append(1.0)
            continue
        if ins.flow[0][0] > 1e-9:
            knots.append(s0[r] + min(ins.flow[0][0], length[r]))
            commands.append(-1.0)
            speeds.append(1.0)
        for j, (d, c) in enumerate(ins.flow):
            end = ins.flow[j + 1][0] if j + 1 < len(ins.flow) else length[r]
            knots.append(s0[r] + min(max(end, d), length[r]))
            commands.append(c)
            speeds.append(ins.speed_mm_s)
    ks = np.asarray(knots)
    if not commands:
        return ks, np.zeros(1)
    c = np.asarray(commands)
    dens = np.where(c > 0, law.rate(np.maximum(c, 0.0)), 0.0) / np.asarray(speeds)
    return ks, np.concatenate([[0.0], np.cumsum(dens * np.diff(ks))])


def _first_point(out: list) -> tuple[float, float, float]:
    for ins in out:
        if isinstance(ins, MoveL | MoveJ):
            return ins.xyz_mm
    return (0.0, 0.0, 0.0)


def _cut(out: list, blend_mm: float, min_piece_s: float) -> list:
    """Every straight move with commands along it cut into collinear pieces at them, each piece carrying
    its command from its start (as a target that cuts moves emits them; the pieces between cuts blend by
    ``blend_mm``, the last ends as the move does). No piece lasts less than ``min_piece_s`` at the move's
    speed: of two commands closer than that the later one stays; one that close to the move's start goes
    to it, and one that close to its end to the start of the next straight move (unless that one has a
    command there: it would override it)."""
    out = list(out)
    new, here = [], None
    for k, ins in enumerate(out):
        if isinstance(ins, MoveL) and ins.flow and here is not None:
            a, b = np.asarray(here), np.asarray(ins.xyz_mm)
            total = float(np.linalg.norm(b - a))
            gap = min_piece_s * ins.speed_mm_s
            kept: list[tuple[float, float]] = []
            for d, c in ins.flow:
                d = 0.0 if d < gap else d
                while kept and d - kept[-1][0] < gap and (kept[-1][1] == 0.0) == (c == 0.0):
                    kept.pop()
                kept.append((d, c))
            tail = [f for f in kept if f[0] > total - gap and f[0] > 0]
            kept = [f for f in kept if not (f[0] > total - gap and f[0] > 0)]
            if tail:
                nxt = next((j for j in range(k + 1, len(out)) if isinstance(out[j], MoveL | MoveJ)), None)
                if nxt is not None and isinstance(out[nxt], MoveL) and not (out[nxt].flow and out[nxt].flow[0][0] <= 1e-9):
                    out[nxt] = _with_flow(out[nxt], ((0.0, tail[-1][1]), *out[nxt].flow))
                elif nxt is None or not isinstance(out[nxt], MoveL):
                    kept.append((max(total - gap, 0.0), tail[-1][1]) if kept and kept[-1][0] < total - 2 * gap
                                else tail[-1])
            cuts = [d for d, _ in kept if d > 0]
            starts, ends = [0.0, *cuts], [*cuts, total]
            vals = [kept[0][1] if kept and kept[0][0] == 0.0 else None] + [c for d, c in kept if d > 0]
            for j, (d0, d1) in enumerate(zip(starts, ends)):
                last = j == len(ends) - 1
                p = ins.xyz_mm if last else tuple((a + (b - a) * (d1 / total)).tolist())
                fl = () if vals[j] is None else ((0.0, vals[j]),)
                new.append(MoveL(p, ins.speed_mm_s, (d1 - d0) / ins.speed_mm_s if ins.speed_mm_s > 0 else 0.0,
                                 ins.blend_mm if last else max(blend_mm, 0.0), ins.kind, fl))
        else:
            new.append(ins)
        if isinstance(ins, MoveL | MoveJ):
            here = ins.xyz_mm
    return new


def _exact_values(out: list, law: FlowLaw, controller: Controller, cell, paint: tuple[np.ndarray, np.ndarray]
                  ) -> tuple[list, int, object]:
    """Every positive command's value from the paint its interval must lay: the command fires when the
    TCP passes its point on the controller's time law of ``out`` (on the output's cycle grid) and acts
    ``lag_s`` later until the next command acts; over the path the TCP sweeps in that time it must lay
    what the program laid there at its programmed speeds (``paint``, :func:`_paint_per_mm`), over the
    time the valve is open in it. Values outside the regulator's range are clipped (counted). Returns the
    program, the count and the controller's timing of it."""
    xyz, speed, blend, dwell, is_dwell, index = _rows(Program("", tuple(out), (), ""), _first_point(out))
    length = np.linalg.norm(np.diff(xyz, axis=0, prepend=xyz[:1]), axis=1)
    s0 = np.cumsum(length) - length
    tm = time_moves(controller, xyz, speed, blend, dwell, is_dwell, _accel(cell, xyz))
    ev_r, ev_d, ev_k, ev_j, ev_c = [], [], [], [], []
    for r in range(1, len(index)):
        ins = out[index[r]]
        if isinstance(ins, MoveL) and ins.flow:
            for j, (d, c) in enumerate(ins.flow):
                ev_r.append(r)
                ev_d.append(d)
                ev_k.append(int(index[r]))
                ev_j.append(j)
                ev_c.append(c)
    if not ev_r or len(tm.rows) == 0:
        return out, 0, tm
    r = np.asarray(ev_r, np.int64)
    d = np.asarray(ev_d, np.float64)
    t = time_at_distance(tm, r, d)
    t = np.where(np.isfinite(t), t, tm.t_start_s[np.minimum(np.searchsorted(tm.rows, r), len(tm.rows) - 1)])
    q_s = controller.io_quantum_s
    if q_s > 0:
        t = np.ceil(t / q_s - 1e-9) * q_s
    e = t + law.lag_s
    order = np.argsort(e, kind="stable")
    e_sorted = e[order]
    total = tm.total_s
    e_next = np.append(e_sorted[1:], max(total, float(e_sorted[-1])) + law.lag_s)
    # the path swept and the valve's open time, at every effect time
    times = np.concatenate([e_sorted, e_next[-1:]])
    pts, tr = position_at(tm, np.clip(times, 0.0, total))
    prow = tm.rows[tr]
    sx = s0[prow] + np.clip(np.linalg.norm(pts - xyz[np.maximum(prow - 1, 0)], axis=1), 0.0, length[prow])
    sx = np.where(times >= total, s0[-1] + length[-1], sx)
    sx = np.maximum.accumulate(sx)
    # the valve's open time while moving (a dwell's paint is not in ``paint``: flow mode plans none, and one
    # must not dilute the commands around it)
    valve = (_spray_rows(out, index) & ~is_dwell)[tm.rows].astype(np.float64)
    open_t = np.concatenate([[0.0], np.cumsum(valve * tm.time_s)])
    knots_t = np.append(tm.t_start_s, total)
    o = np.interp(times, knots_t, open_t)
    laid = np.interp(sx, paint[0], paint[1])
    d_paint = np.diff(laid)
    d_open = np.diff(o)
    c_sorted = np.asarray(ev_c)[order]
    fixed = (c_sorted > 0) & (d_open > 1e-9)
    q = np.divide(d_paint, d_open, out=np.zeros_like(d_paint), where=d_open > 1e-9)
    clipped = int(np.count_nonzero(fixed & (q < law.min_rate - 1e-9)))
    new_c = np.where(fixed, law.command(np.clip(q, law.min_rate, 1.0)), c_sorted)
    values = np.empty(len(new_c))
    values[order] = new_c
    new = list(out)
    at = 0
    while at < len(ev_k):
        k = ev_k[at]
        n = 1
        while at + n < len(ev_k) and ev_k[at + n] == k:
            n += 1
        ins = new[k]
        new[k] = _with_flow(ins, tuple((dd, float(values[at + j])) for j, (dd, _) in enumerate(ins.flow)))
        at += n
    return new, clipped, tm


def _send_early(out: list, index: np.ndarray, xyz: np.ndarray, length: np.ndarray, when, t0: np.ndarray,
                t_row: np.ndarray, early_s: float, tm) -> list:
    """The flow commands of ``out`` moved ``early_s`` earlier on the time law (``when``: row, distance ->
    time; ``t0``/``t_row`` the rows' start and time; ``tm`` the controller's timing or None): each to the
    point the TCP passes that much earlier, never before the start of its run of straight moves (a travel
    move or a dwell ends a run)."""
    straight = np.array([k >= 0 and isinstance(out[k], MoveL) for k in index])
    run_start = np.maximum.accumulate(np.where(~straight, np.arange(len(index)) + 1, 0))
    ev_r, ev_d, ev_c = [], [], []
    for r, k in enumerate(index):
        if straight[r] and out[k].flow:
            for d, c in out[k].flow:
                ev_r.append(r)
                ev_d.append(d)
                ev_c.append(c)
    if not ev_r:
        return out
    r = np.array(ev_r)
    dist = np.array(ev_d, float)
    ts = when(r, dist) - early_s
    if tm is not None:
        pts, tm_row = position_at(tm, np.maximum(ts, 0.0))
        r2 = tm.rows[tm_row]
    else:
        r2 = np.searchsorted(t0, ts, side="right") - 1
        pts = None
    r2 = np.minimum(np.maximum(r2, run_start[r]), r)
    # a row that does not move cannot carry a command: the next one does
    moving = (length > 0) & straight
    nxt = np.minimum.accumulate(np.where(moving, np.arange(len(index)), len(index))[::-1])[::-1]
    r2 = np.minimum(nxt[np.minimum(r2, len(index) - 1)], r)
    if pts is not None:
        d2 = np.linalg.norm(pts - xyz[r2 - 1], axis=1)
    else:
        d2 = np.divide(ts - t0[r2], t_row[r2], out=np.zeros(len(r)), where=t_row[r2] > 0) * length[r2]
    d2 = np.clip(d2, 0.0, length[r2])
    d2 = np.where(r2 == r, np.minimum(d2, dist), d2)
    d2 = np.where(ts <= 0, 0.0, d2)
    events: dict[int, list[tuple[float, float, int]]] = {}
    for n, (rr, dd, cc) in enumerate(zip(r2.tolist(), d2.tolist(), ev_c)):
        events.setdefault(int(index[rr]), []).append((dd, cc, n))
    new = list(out)
    for k, ins in enumerate(out):
        if isinstance(ins, MoveL) and (ins.flow or k in events):
            evs = sorted(events.get(k, []), key=lambda e: (e[0], e[2]))
            new[k] = _with_flow(ins, tuple((dd, cc) for dd, cc, _ in evs))
    return new


def _fewer(flows: list[tuple[float, float]], most: int, length: float, law: FlowLaw | None
           ) -> list[tuple[float, float]]:
    """At most ``most`` commands on a move ``length`` mm long: the ``most`` that change their predecessor's
    value the most stay where they are (:func:`_thin_to`), and each takes the mean rate, by length, of the
    commands whose stretches it now covers (the same paint over each stretch; the detail within one is
    lost)."""
    kept = _thin_to(flows, most)
    if law is None or len(kept) == len(flows):
        return kept
    d = np.array([f[0] for f in flows] + [max(length, flows[-1][0])])
    span = np.diff(d)
    q = law.rate(np.array([f[1] for f in flows]))
    starts = [f[0] for f in kept]
    group = np.searchsorted(np.array(starts), d[:-1], side="right") - 1
    out = []
    for g, (at, c) in enumerate(kept):
        sel = group == g
        total = float(span[sel].sum())
        if c == 0.0 or total <= 0 or np.any(q[sel] == 0):
            out.append((at, c))
            continue
        mean = float(np.sum(q[sel] * span[sel]) / total)
        out.append((at, float(law.command(np.clip(mean, law.min_rate, 1.0)))))
    return out


def _thin_to(flows: list[tuple[float, float]], most: int) -> list[tuple[float, float]]:
    """At most ``most`` commands: while there are more, the one that changes its predecessor's value the
    least goes (the first stays: it sets the move's start)."""
    out = list(flows)
    while len(out) > most and len(out) > 1:
        changes = [abs(out[i][1] - out[i - 1][1]) for i in range(1, len(out))]
        out.pop(int(np.argmin(changes)) + 1)
    return out[:most]
