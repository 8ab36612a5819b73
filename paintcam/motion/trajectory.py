"""Stage 3: Plan + machine limits -> Motion: a jerk-limited, time-parametrised trajectory per layer (Ruckig).

Method (docs/motion.md has it in full):

- **Route.** Each layer is one 3-D polyline in the canvas frame (mm; z = standoff): travel from the previous
  layer, an approach down to the standoff, every path in painting order joined by straight spray-off links,
  a retract. Points of one path are joined by spray-on segments (a ring's closing segment included); a
  one-point path is a stop with a stationary burst of its dwell.
- **Speed limit per segment.** A painting segment between points i and i+1 of a plan timed by segments
  (``Layer.segment_s``) goes at most its length over its planned time. Otherwise it may go at most
  ``min(ds_i / dwell_i, ds_{i+1} / dwell_{i+1})``: never faster than the plan asks at either end (over-speed
  under-paints). Spray-off segments may go at the machine's speed. Every limit is direction-aware (a gantry's
  per-axis limits, a robot's isotropic TCP limits). A corner of turning angle theta between segments of
  length l is taken on a blend of radius ``min(l) / 2 / tan(theta / 2)`` at most ``sqrt(a_c * R)``.
- **Windows and knots.** The route is cut into windows (at most ``window_mm`` of painting, every spray-off
  segment alone, cuts at binding corners and stops); a window's cruise limit is the lowest segment limit in
  it. The speeds at the knots between windows come from a backward and a forward pass with the exact
  jerk-limited distance of a speed change from rest acceleration to rest acceleration.
- **Ruckig.** Each window is one 1-DOF state-to-state Ruckig trajectory along the arc length, from
  (0, b_w, 0) to (L_w, b_w+1, 0) under the window's cruise, acceleration and jerk limits. Chained, they are
  continuous in position, speed and acceleration (zero at the knots) and never exceed the window's limit,
  so never the plan's speed. The free Ruckig computes no waypoints itself; this chain is the substitute.
- **Phases.** The whole layer is then a list of constant-jerk phases (t0, duration, s0, v0, a0, jerk): the
  one trajectory that the canvas simulation, the report and the emitters all sample.
- **Spray.** On along painting segments and during bursts; the commands are sent ``valve_on_delay_s`` /
  ``valve_off_delay_s`` early so that the paint itself starts and stops where the plan says.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..base import InputError, ResourceError, available_memory_bytes
from ..plan import FlowLaw, Layer, Plan, convolve, mm_to_px, splat, stroke_kernel

__all__ = [
    "KIND_NAMES",
    "LayerMotion",
    "Limits",
    "Motion",
    "MotionSettings",
    "executed_canvas",
    "executed_dwell",
    "layer_deposit",
    "moves",
    "plan_motion",
    "sample",
    "validate_limits",
]

# what one trajectory sample costs while it is sampled and deposited (its arrays and their temporaries):
# the guard that turns an absurd cell (a speed of 1e-9 mm/s) into one line rather than the OOM killer
SAMPLE_BYTES = 400

# segment kinds (the kind of a move is the kind of the segment that ends at its point)
PAINT, LINK, APPROACH, RETRACT, TRAVEL = 0, 1, 2, 3, 4
KIND_NAMES = ("paint", "link", "approach", "retract", "travel")


@dataclass(frozen=True)
class Limits:
    """Cartesian limits of the tool centre point: mm/s, mm/s^2, mm/s^3 per axis (x, y, z).

    ``isotropic``: the limit holds for the speed / acceleration / jerk vector whatever its direction (a robot's
    TCP; the x value is used). Otherwise each axis has its own (a gantry): a move along a unit direction u
    may go at ``min_k limit_k / |u_k|``.
    ``centripetal_mm_s2``: the largest acceleration across the path on curves (None: the x acceleration).
    """

    speed_mm_s: tuple[float, float, float] = (1000.0, 1000.0, 500.0)
    accel_mm_s2: tuple[float, float, float] = (5000.0, 5000.0, 3000.0)
    jerk_mm_s3: tuple[float, float, float] = (250_000.0, 250_000.0, 100_000.0)
    isotropic: bool = False
    centripetal_mm_s2: float | None = None

    @property
    def centripetal(self) -> float:
        return self.accel_mm_s2[0] if self.centripetal_mm_s2 is None else self.centripetal_mm_s2

    def along(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Speed, acceleration and jerk limits (each (n,)) along unit directions ``u`` (n, 3)."""
        if self.isotropic:
            n = len(u)
            return (np.full(n, self.speed_mm_s[0]), np.full(n, self.accel_mm_s2[0]), np.full(n, self.jerk_mm_s3[0]))
        au = np.maximum(np.abs(u), 1e-12)
        return tuple(np.min(np.asarray(lim, dtype=np.float64)[None, :] / au, axis=1)  # type: ignore[return-value]
                     for lim in (self.speed_mm_s, self.accel_mm_s2, self.jerk_mm_s3))


def validate_limits(limits: Limits, where: str = "limits") -> None:
    """Raise :class:`InputError` naming the first non-positive or non-finite limit."""
    for name in ("speed_mm_s", "accel_mm_s2", "jerk_mm_s3"):
        values = getattr(limits, name)
        for axis, v in zip("xyz", values):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{where}: {name} must be positive and finite on every axis, not {v!r} on {axis}")
    c = limits.centripetal
    if not (math.isfinite(c) and c > 0):
        raise InputError(f"{where}: centripetal_mm_s2 must be positive and finite, not {c!r}")


@dataclass(frozen=True)
class MotionSettings:
    """How to turn a plan into motion. Lengths in mm, times in s."""

    limits: Limits = field(default_factory=Limits)
    window_mm: float = 8.0           # longest painting window (one cruise limit, one Ruckig call) ...
    window_sigma: float | None = 0.5  # ... or this many of the layer's stroke sigma (None: window_mm)
    sample_dt_s: float = 0.004       # the trajectory is sampled this often (canvas, report)
    valve_on_delay_s: float = 0.0    # the paint starts this long after the spray-on command
    valve_off_delay_s: float = 0.0   # and stops this long after the spray-off command
    clearance_mm: float = 50.0       # approach from / retract to this far above a layer's standoff
    flow: FlowLaw | None = None      # flow mode: the gun's regulator (command law, lag)
    run_margin: float = 1.2          # flow mode: run-ins and run-outs this many times the distance to reach speed
    flow_window_mm: float = 200.0    # flow mode: longest window within a stretch of constant speed
    bounds_mm: tuple[tuple[float, float], ...] | None = None   # flow mode: run-ins stay within this box (the
                                                               # cell's travel or envelope, canvas frame)
    loop_iterations: int = 6         # closing the loop: re-timings of the route ...
    loop_maxiter: int = 20           # ... each with this many L-BFGS-B iterations
    loop_time_weight: float = 0.003  # ... at this price of a second of spray (mm^2 of squared intensity error
                                     # against the plan's canvas; paintcam.motion.execution's note)

    def check(self) -> None:
        validate_limits(self.limits)
        for name in ("window_mm", "sample_dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"motion: {name} must be positive, not {v!r}")
        for name in ("valve_on_delay_s", "valve_off_delay_s", "clearance_mm", "loop_time_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"motion: {name} must be >= 0, not {v!r}")


# ----------------------------------------------------------------------------------------------------------
# jerk-limited speed changes from zero acceleration to zero acceleration (closed forms used by the passes)

def change_time(dv: float, a: float, j: float) -> float:
    """Shortest time (s) to change speed by ``dv`` starting and ending at zero acceleration."""
    dv = abs(dv)
    return dv / a + a / j if dv >= a * a / j else 2.0 * math.sqrt(dv / j)


def change_distance(v1: float, v2: float, a: float, j: float) -> float:
    """Distance (mm) the shortest such change from ``v1`` to ``v2`` covers: the mean speed times its time."""
    return 0.5 * (v1 + v2) * change_time(v2 - v1, a, j)


def reachable_speed(v: float, length: float, a: float, j: float) -> float:
    """The highest speed reachable from (or able to come down to) ``v`` within ``length`` mm."""
    if length <= 0:
        return v
    # small change (no constant-acceleration phase): x = sqrt(dv), x^3 + 2 v x - L sqrt(j) = 0 (Cardano)
    p, q = 2.0 * v, -length * math.sqrt(j)
    disc = math.sqrt(q * q / 4.0 + p ** 3 / 27.0)
    x = np.cbrt(-q / 2.0 + disc) + np.cbrt(-q / 2.0 - disc)
    dv = float(x * x)
    if dv >= a * a / j:  # with a constant-acceleration phase: dv^2/(2a) + dv (a/(2j) + v/a) + v a/j - L = 0
        qa, qb, qc = 1.0 / (2.0 * a), a / (2.0 * j) + v / a, v * a / j - length
        dv = (-qb + math.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
    return v + max(dv, 0.0)


# ----------------------------------------------------------------------------------------------------------
# the result

@dataclass(frozen=True)
class LayerMotion:
    """One layer's trajectory.

    Route (m vertices): ``xyz_mm`` (m, 3), ``s_mm`` (m,) arc length, ``kind`` (m,) of the segment that ends at
    each vertex (vertex 0: its own kind), ``point`` (m,) the plan point a vertex is (-1 for route-only
    vertices), ``burst_s`` (m,) stationary dwell at a vertex (one-point paths).
    Phases (constant jerk): ``t0_s``, ``dur_s``, ``s0_mm``, ``v0_mm_s``, ``a0_mm_s2``, ``j_mm_s3``.
    Spray: physical on intervals ``spray_on_s`` (k, 2) in layer time; the commands are these minus the
    valve delays. Flow mode: ``rate`` and ``plan_speed`` per vertex; the regulator delivers, at every
    instant, the plan's rate times the executed over the planned speed (:func:`flow_weight`: the paint per
    millimetre of the plan, whatever the controller's speed there), within ``[min_rate, 1]``.
    """

    xyz_mm: np.ndarray
    s_mm: np.ndarray
    kind: np.ndarray
    point: np.ndarray
    burst_s: np.ndarray
    t0_s: np.ndarray
    dur_s: np.ndarray
    s0_mm: np.ndarray
    v0_mm_s: np.ndarray
    a0_mm_s2: np.ndarray
    j_mm_s3: np.ndarray
    spray_on_s: np.ndarray
    speed_limit_mm_s: np.ndarray   # (m - 1,) the limit of every segment (the plan's speed on painting ones)
    rate: np.ndarray | None = None        # flow mode: (m,) the plan's rate fraction at each vertex (0: off)
    plan_speed: np.ndarray | None = None  # flow mode: (m,) the plan's speed at each vertex (mm/s; inf: none)
    min_rate: float = 0.0                 # flow mode: the regulator's least rate fraction

    @property
    def time_s(self) -> float:
        return float(self.t0_s[-1] + self.dur_s[-1]) if len(self.t0_s) else 0.0


@dataclass(frozen=True)
class Motion:
    """Every layer's trajectory, in painting order, plus the settings that made them."""

    layers: tuple[LayerMotion, ...]
    settings: MotionSettings
    routes: tuple[Route, ...] = ()

    @property
    def time_s(self) -> float:
        return float(sum(lm.time_s for lm in self.layers))


# ----------------------------------------------------------------------------------------------------------
# route

def _route(layer: Layer, start_xyz: np.ndarray | None, clearance_mm: float, run_mm: np.ndarray | None = None,
           bounds: tuple[tuple[float, float], ...] | None = None):
    """Vertices (m, 3), segment kinds (m-1,), plan point per vertex (m,), bursting plan point per vertex (m,),
    and the plan points at both ends of every segment (m-1, 2; -1 for route-only vertices).

    ``run_mm`` (flow mode, per path): a run-in before each open path and a run-out after it, that long,
    straight along the path's first and last segment, spray off: the gun is at the path's speed when it
    reaches the paint, and leaves it at that speed."""
    tp = layer.paths
    z = layer.stroke.standoff_mm
    n = len(tp)
    xy = tp.xy
    counts = np.diff(tp.offsets)
    closed = tp.closed & (counts > 1)
    # the painted vertices: every point, plus the first point again at the end of each ring
    idx = np.arange(n)
    if closed.any():
        idx = np.insert(idx, tp.offsets[1:][closed], tp.offsets[:-1][closed])
    path_of = np.repeat(np.arange(tp.n_paths), counts + closed)
    pts = np.column_stack([xy[idx], np.full(len(idx), z)])
    if run_mm is not None:
        idx, path_of, pts = _runs_added(idx, path_of, pts, counts, closed, run_mm, bounds)
    seg_kind = np.where((path_of[1:] == path_of[:-1]) & (idx[1:] >= 0) & (idx[:-1] >= 0), PAINT, LINK)
    bpoint = np.where((idx >= 0) & (counts[path_of] == 1), idx, -1)
    first, last = pts[0], pts[-1]
    above = np.array([0.0, 0.0, clearance_mm])
    head = [first + above]
    head_kind = [APPROACH]
    if start_xyz is not None and np.linalg.norm(start_xyz - head[0]) > 1e-9:
        head = [start_xyz, first + above]
        head_kind = [TRAVEL, APPROACH]
    verts = np.vstack([*head, pts, last + above])
    kinds = np.concatenate([head_kind, seg_kind, [RETRACT]]).astype(np.int8)
    nh = len(head)
    point = np.concatenate([np.full(nh, -1), idx, [-1]])
    burst_point = np.concatenate([np.full(nh, -1), bpoint, [-1]])
    # drop zero-length segments (a ring's closing point on its first, touching paths): keep the first vertex
    seg = np.linalg.norm(np.diff(verts, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    seg_points = np.column_stack([point[:-1], point[1:]])[seg > 1e-9]
    if not keep.all():
        # a dropped vertex's burst goes to the kept vertex it coincides with
        burst_point = np.maximum.reduceat(burst_point, np.flatnonzero(keep))  # two bursts on one spot: one kept
        point = point[keep]
        kinds = kinds[keep[1:]]
        verts = verts[keep]
    return verts, kinds, point, burst_point, seg_points


def _room(p: np.ndarray, u: np.ndarray, bounds: tuple[tuple[float, float], ...] | None, margin: float = 1.0) -> float:
    """How far (mm) from ``p`` along unit ``u`` stays ``margin`` inside ``bounds`` (inf without)."""
    if bounds is None:
        return math.inf
    room = math.inf
    for k, (lo, hi) in enumerate(bounds):
        if u[k] > 1e-12:
            room = min(room, (hi - margin - p[k]) / u[k])
        elif u[k] < -1e-12:
            room = min(room, (p[k] - lo - margin) / -u[k])
    return max(room, 0.0)


def _split_gap_ends(layer: Layer, verts: np.ndarray, kinds: np.ndarray, point: np.ndarray, burst_point: np.ndarray,
                    seg_points: np.ndarray):
    """Flow mode: a vertex half-way along every painting segment between a sprayed point and a faster spray-off
    one (the ends of a gap the plan crosses at the machine's speed, :func:`paintcam.plan.lsq.gap_speeds`).

    The plan point sprays over half the segment to each neighbour; beyond that half the valve is closed, and
    the machine may speed up there instead of running the whole segment at the sprayed point's speed. The
    first half belongs to the sprayed point (``seg_points`` (p, p): its speed, all its length to its dwell),
    the second to the spray-off one. The new vertex is no plan point (``point`` -1) but carries its sprayed
    neighbour's rate (``owner``): the spray ends (or starts) there. Returns the six arrays."""
    flow = np.asarray(layer.flow, dtype=np.float64)
    speed = layer.speed_mm_s()
    a, b = seg_points[:, 0], seg_points[:, 1]
    both = (a >= 0) & (b >= 0) & (kinds == PAINT)
    qa = np.where(both, flow[np.maximum(a, 0)], 0.0)
    qb = np.where(both, flow[np.maximum(b, 0)], 0.0)
    va = np.where(both, speed[np.maximum(a, 0)], 0.0)
    vb = np.where(both, speed[np.maximum(b, 0)], 0.0)
    split = both & (((qa > 0) & (qb <= 0) & (vb > va * (1 + 1e-9))) | ((qa <= 0) & (qb > 0) & (va > vb * (1 + 1e-9))))
    owner = point.copy()
    if not split.any():
        return verts, kinds, point, burst_point, seg_points, owner
    j = np.flatnonzero(split)
    mid = 0.5 * (verts[j] + verts[j + 1])
    sprayed = np.where(qa[j] > 0, a[j], b[j])
    verts = np.insert(verts, j + 1, mid, axis=0)
    kinds = np.insert(kinds, j + 1, kinds[j])
    point = np.insert(point, j + 1, -1)
    burst_point = np.insert(burst_point, j + 1, -1)
    owner = np.insert(owner, j + 1, sprayed)
    first = a[j][:, None].repeat(2, axis=1)     # (p, p): the first half is all the first point's
    second = b[j][:, None].repeat(2, axis=1)    # (q, q): the second half the second's
    seg_points = seg_points.copy()
    seg_points[j] = first
    seg_points = np.insert(seg_points, j + 1, second, axis=0)
    return verts, kinds, point, burst_point, seg_points, owner


def _runs_added(idx: np.ndarray, path_of: np.ndarray, pts: np.ndarray, counts: np.ndarray, closed: np.ndarray,
                run_mm: np.ndarray, bounds: tuple[tuple[float, float], ...] | None = None):
    """The painted vertices with a run-in vertex (plan point -1) before and a run-out after every open path
    of two points or more, ``run_mm[p]`` along its first and last segment, shortened to stay within
    ``bounds`` (the gun then reaches the paint below the path's speed, and the flow follows)."""
    starts = np.concatenate([[0], np.flatnonzero(np.diff(path_of)) + 1, [len(idx)]])
    out_idx, out_path, out_pts = [], [], []
    for a, b in zip(starts[:-1], starts[1:]):
        p = int(path_of[a])
        seg_idx, seg_pts = idx[a:b], pts[a:b]
        if b - a >= 2 and not closed[p] and run_mm[p] > 0:
            u_in = seg_pts[1] - seg_pts[0]
            u_out = seg_pts[-1] - seg_pts[-2]
            n_in, n_out = np.linalg.norm(u_in), np.linalg.norm(u_out)
            if n_in > 0 and n_out > 0:
                u_in, u_out = u_in / n_in, u_out / n_out
                r_in = min(run_mm[p], _room(seg_pts[0], -u_in, bounds))
                r_out = min(run_mm[p], _room(seg_pts[-1], u_out, bounds))
                head = [seg_pts[0] - u_in * r_in] if r_in > 1e-6 else []
                tail = [seg_pts[-1] + u_out * r_out] if r_out > 1e-6 else []
                seg_pts = np.vstack([*head, seg_pts, *tail])
                seg_idx = np.concatenate([np.full(len(head), -1), seg_idx, np.full(len(tail), -1)]).astype(idx.dtype)
        out_idx.append(seg_idx)
        out_path.append(np.full(len(seg_idx), p))
        out_pts.append(seg_pts)
    return np.concatenate(out_idx), np.concatenate(out_path), np.vstack(out_pts)


def _corner_limit(verts: np.ndarray, centripetal: float) -> np.ndarray:
    """Speed limit (m,) at every vertex from its turning angle; inf at the ends (they are stops anyway)."""
    m = len(verts)
    lim = np.full(m, np.inf)
    if m < 3:
        return lim
    d = np.diff(verts, axis=0)
    length = np.linalg.norm(d, axis=1)
    u = d / length[:, None]
    cosang = np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0)
    theta = np.arccos(cosang)  # turning angle
    half = 0.5 * np.minimum(length[:-1], length[1:])
    with np.errstate(divide="ignore"):
        radius = np.where(theta > 1e-9, half / np.tan(np.minimum(theta, math.pi - 1e-12) / 2.0), np.inf)
    lim[1:-1] = np.sqrt(centripetal * radius)
    return lim


# ----------------------------------------------------------------------------------------------------------
# profile

def _windows(s: np.ndarray, kinds: np.ndarray, cut_vertex: np.ndarray, window_mm: float) -> np.ndarray:
    """Indices of the knot vertices: the route ends, every cut vertex, both ends of every spray-off segment,
    and painting windows at most ``window_mm`` long."""
    cut = cut_vertex.copy()
    cut[0] = cut[-1] = True
    off = kinds != PAINT
    cut[:-1] |= off
    cut[1:] |= off
    knots = [0]
    # walk the cuts; between cuts, add knots every window_mm (vectorised per run)
    cuts = np.flatnonzero(cut)
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a > 1 and s[b] - s[a] > window_mm:
            k = int(math.ceil((s[b] - s[a]) / window_mm))
            inner = np.searchsorted(s[a:b + 1], s[a] + (s[b] - s[a]) * np.arange(1, k) / k) + a
            inner = np.unique(inner[(inner > a) & (inner < b)])
            knots.extend(inner.tolist())
        knots.append(int(b))
    return np.asarray(knots, dtype=np.int64)


def _knot_speeds(lengths, cruise, amax, jmax, knot_limit) -> np.ndarray:
    """Backward then forward pass: the highest knot speeds from which every window can be run."""
    w = len(lengths)
    b = knot_limit.astype(np.float64).copy()
    b[0] = b[-1] = 0.0
    b[:-1] = np.minimum(b[:-1], cruise)
    b[1:] = np.minimum(b[1:], cruise)
    margin = 0.995  # Ruckig must find each window's profile: stay a little inside the exact bound
    bl = b.tolist()
    ll = (lengths * margin).tolist()
    al, jl = amax.tolist(), jmax.tolist()
    for k in range(w - 1, -1, -1):
        r = reachable_speed(bl[k + 1], ll[k], al[k], jl[k])
        bl[k] = min(bl[k], r)
    for k in range(w):
        r = reachable_speed(bl[k], ll[k], al[k], jl[k])
        bl[k + 1] = min(bl[k + 1], r)
    return np.asarray(bl)


def _ruckig_windows(lengths, b, cruise, amax, jmax) -> np.ndarray:
    """Phases (w, 7, 5): duration, s0 (from the window's start), v0, a0, jerk, one Ruckig call per window."""
    from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

    otg = Ruckig(1)
    inp = InputParameter(1)
    traj = Trajectory(1)
    inp.current_acceleration = [0.0]
    inp.target_acceleration = [0.0]
    inp.min_velocity = [0.0]
    out = np.zeros((len(lengths), 7, 5))
    bl = b.tolist()
    for k, (length, vmax, a, j) in enumerate(zip(lengths.tolist(), cruise.tolist(), amax.tolist(), jmax.tolist())):
        v0, v1 = bl[k], bl[k + 1]
        if vmax - v0 < 1e-9 and vmax - v1 < 1e-9:
            out[k, 0] = (length / vmax, 0.0, vmax, 0.0, 0.0)  # cruise
            continue
        inp.current_position = [0.0]
        inp.current_velocity = [v0]
        inp.target_position = [length]
        inp.target_velocity = [v1]
        inp.max_velocity = [vmax]
        result = None
        # Ruckig 0.19 fails on some inputs that sit exactly between two profile types (a rest-to-rest
        # move whose length reaches the acceleration limit at exactly a / j); limits a hair lower
        # avoid the seam and stay within the machine's
        for shrink in (1.0, 1.0 - 1e-9, 1.0 - 1e-6):
            inp.max_acceleration = [a * shrink]
            inp.max_jerk = [j * shrink]
            try:
                result = otg.calculate(inp, traj)
            except RuckigError:
                continue
            if result == Result.Working:
                break
        if result != Result.Working:
            raise RuntimeError(f"ruckig found no profile for window {k}: {length} mm, {v0} -> {v1} mm/s, "
                               f"cruise {vmax}, a {a}, j {j}: {result}")
        p = traj.profiles[0][0]
        out[k, :, 0] = p.t
        out[k, :, 1] = p.p[:7]
        out[k, :, 2] = p.v[:7]
        out[k, :, 3] = p.a[:7]
        out[k, :, 4] = p.j
    return out


@dataclass(frozen=True)
class Route:
    """A layer's route and its windows, independent of the dwell (so the loop can re-time it)."""

    layer: Layer
    verts: np.ndarray        # (m, 3) mm
    kinds: np.ndarray        # (m - 1,) segment kinds
    point: np.ndarray        # (m,) plan point of each vertex, -1 if none
    burst_point: np.ndarray  # (m,) the one-point path (plan point) bursting at each vertex, -1 if none
    seg_points: np.ndarray   # (m - 1, 2) plan points at the two ends of every segment (-1: none)
    seg_len: np.ndarray      # (m - 1,)
    s_mm: np.ndarray         # (m,)
    v_dir: np.ndarray        # (m - 1,) the machine's speed limit along each segment
    vertex_limit: np.ndarray # (m,) corner limits, 0 at stops
    knots: np.ndarray        # (w + 1,) vertex index of every knot
    window: np.ndarray       # (m - 1,) window of every segment
    amax: np.ndarray         # (w,)
    jmax: np.ndarray         # (w,)
    vmax: np.ndarray         # (w,) the machine's limit in each window
    layer_index: int = 0     # the layer's index in the plan
    min_rate: float = 0.0    # flow mode: the regulator's least rate fraction
    owner: np.ndarray | None = None  # (m,) flow mode: the plan point whose rate a vertex carries (a gap's end
                                     # vertex: its sprayed neighbour's; :func:`_split_gap_ends`); None: point


def _run_lengths(layer: Layer, lim: Limits, margin: float) -> np.ndarray:
    """Flow mode: per path, ``margin`` times the distance to reach its speed at its ends from rest (the
    longer of the two ends), along its first and last segment, with the limits along them."""
    tp = layer.paths
    speed = layer.speed_mm_s()
    out = np.zeros(tp.n_paths)
    for p in range(tp.n_paths):
        a, b = tp.offsets[p], tp.offsets[p + 1]
        if b - a < 2:
            continue
        d = np.array([tp.xy[a + 1] - tp.xy[a], tp.xy[b - 1] - tp.xy[b - 2]])
        n = np.linalg.norm(d, axis=1)
        if not (n > 0).all():
            continue
        u = np.column_stack([d / n[:, None], np.zeros(2)])
        _, acc, jerk = lim.along(u)
        v = np.array([speed[a], speed[b - 1]])
        out[p] = margin * max(change_distance(0.0, float(vi), float(ai), float(ji)) for vi, ai, ji in zip(v, acc, jerk))
    return out


def layer_route(layer: Layer, settings: MotionSettings, start_xyz: np.ndarray | None = None,
                layer_index: int = 0) -> Route:
    """The route of ``layer`` (starting from ``start_xyz``, the previous layer's end) and its windows."""
    lim = settings.limits
    run = _run_lengths(layer, lim, settings.run_margin) if layer.flow is not None else None
    verts, kinds, point, burst_point, seg_points = _route(layer, start_xyz, settings.clearance_mm, run,
                                                          settings.bounds_mm)
    owner = point
    if layer.flow is not None:
        verts, kinds, point, burst_point, seg_points, owner = _split_gap_ends(layer, verts, kinds, point,
                                                                              burst_point, seg_points)
    d = np.diff(verts, axis=0)
    seg_len = np.linalg.norm(d, axis=1)
    u = d / seg_len[:, None]
    v_dir, a_dir, j_dir = lim.along(u)
    s_mm = np.concatenate([[0.0], np.cumsum(seg_len)])
    corner = _corner_limit(verts, lim.centripetal)
    stop = burst_point >= 0  # one-point paths: a stop and a stationary burst
    vertex_limit = np.where(stop, 0.0, corner)
    # a corner that could bind at the machine's speed is a knot (independent of the plan's speeds)
    adjacent = np.minimum(np.concatenate([[np.inf], v_dir]), np.concatenate([v_dir, [np.inf]]))
    window_mm = settings.window_mm if settings.window_sigma is None else settings.window_sigma * layer.stroke.sigma_mm
    cut = (vertex_limit < adjacent) | stop
    if layer.flow is not None:
        # flow mode: one window per stretch of constant speed (the flow, not the re-timing loop, follows the
        # machine), a knot wherever the plan's speed changes
        speed = layer.speed_mm_s()
        sp = np.where(seg_points >= 0, speed[np.maximum(seg_points, 0)], np.inf).min(axis=1)
        change = np.zeros(len(verts), bool)
        change[1:-1] = ~np.isclose(sp[1:], sp[:-1], rtol=1e-9, atol=0.0)
        cut |= change
        window_mm = settings.flow_window_mm
    knots = _windows(s_mm, kinds, cut, window_mm)
    starts = knots[:-1]
    window = np.repeat(np.arange(len(starts)), np.diff(knots))
    return Route(layer, verts, kinds, point, burst_point, seg_points, seg_len, s_mm, v_dir, vertex_limit,
                 knots, window, np.minimum.reduceat(a_dir, starts), np.minimum.reduceat(j_dir, starts),
                 np.minimum.reduceat(v_dir, starts), layer_index,
                 settings.flow.min_rate if settings.flow is not None else 0.0, owner)


def time_route(route: Route, dwell_s: np.ndarray | None = None, window_speed: np.ndarray | None = None,
               bursts: np.ndarray | None = None) -> LayerMotion:
    """The trajectory along ``route`` for the commanded ``dwell_s`` (per plan point: speed ``ds / dwell``),
    or for a cruise speed per window (``window_speed``, mm/s) and a dwell per burst vertex (``bursts``)."""
    r = route
    paint = r.kinds == PAINT
    if window_speed is None:
        layer = r.layer
        dwell = layer.dwell_s if dwell_s is None else np.asarray(dwell_s, dtype=np.float64)
        ds = layer.paths.step_lengths()
        speed = np.divide(ds, dwell, out=np.full_like(ds, np.inf), where=dwell > 0)
        if layer.speed is not None and dwell_s is None:
            speed = layer.speed_mm_s()   # flow mode: the points' own speeds (a segment at its slower end's)
        sp = np.where(r.seg_points >= 0, speed[np.maximum(r.seg_points, 0)], np.inf).min(axis=1)
        if layer.segment_s is not None and dwell_s is None:
            # speed mode timed by segments: a segment between consecutive points runs at its own pace
            a, b = r.seg_points[:, 0], r.seg_points[:, 1]
            t_seg = np.asarray(layer.segment_s, np.float64)[np.maximum(a, 0)]
            own = paint & (a >= 0) & (b == a + 1) & (t_seg > 0)
            sp = np.where(own, r.seg_len / np.where(own, t_seg, 1.0), sp)
        # flow mode: a run-in or run-out (a link that touches a path's end) goes at the path's speed
        capped = paint | ((layer.flow is not None) & (r.seg_points >= 0).any(axis=1))
        seg_limit = np.where(capped, np.minimum(sp, r.v_dir), r.v_dir)
        burst = np.where(r.burst_point >= 0, dwell[np.maximum(r.burst_point, 0)], 0.0)
    else:
        seg_limit = np.where(paint, np.minimum(window_speed[r.window], r.v_dir), r.v_dir)
        burst = np.zeros(len(r.verts)) if bursts is None else bursts
    seg_limit = np.maximum(seg_limit, 1e-3)  # a plan never asks for less than a micrometre per second
    starts = r.knots[:-1]
    lengths = r.s_mm[r.knots[1:]] - r.s_mm[starts]
    cruise = np.minimum.reduceat(seg_limit, starts)
    b = _knot_speeds(lengths, cruise, r.amax, r.jmax, r.vertex_limit[r.knots])
    ph = _ruckig_windows(lengths, b, cruise, r.amax, r.jmax)
    ph[:, :, 1] += r.s_mm[starts][:, None]
    # a burst at a knot: a stationary phase before the window that starts there
    dwell_ph = np.zeros((len(r.knots), 1, 5))
    dwell_ph[:, 0, 0] = burst[r.knots]
    dwell_ph[:, 0, 1] = r.s_mm[r.knots]
    allp = np.concatenate([dwell_ph[:-1], ph], axis=1).reshape(-1, 5)
    allp = np.vstack([allp, dwell_ph[-1]])
    allp = allp[allp[:, 0] > 0]
    dur = allp[:, 0]
    t0 = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
    kind_v = np.concatenate([[r.kinds[0]], r.kinds]).astype(np.int8)
    lm = LayerMotion(r.verts, r.s_mm, kind_v, r.point, burst, t0, dur, allp[:, 1], allp[:, 2], allp[:, 3],
                     allp[:, 4], np.zeros((0, 2)), seg_limit)
    # spray: along each painted run of segments, and during bursts
    flow_rate = plan_speed = None
    if r.layer.flow is not None:
        run_s, flow_rate, plan_speed = _flow_runs(r)
        edges = np.zeros(0, np.int64)
    else:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], paint.astype(np.int8), [0]])))
        run_s = np.column_stack([r.s_mm[edges[::2]], r.s_mm[edges[1::2]]]) if len(edges) else np.zeros((0, 2))
    on = _time_at(lm, run_s.ravel()).reshape(-1, 2)
    # a painted run that starts at a burst vertex starts after the burst
    kb = np.flatnonzero(burst > 0)
    t_arrive = _time_at(lm, r.s_mm[kb])
    if len(on) and len(edges):
        at_burst = np.isin(r.s_mm[edges[::2]], r.s_mm[kb])
        if at_burst.any():
            on[at_burst, 0] += burst[np.searchsorted(r.s_mm, r.s_mm[edges[::2]][at_burst])]
    on = np.vstack([on, np.column_stack([t_arrive, t_arrive + burst[kb]])])
    on = on[np.argsort(on[:, 0], kind="stable")]
    return LayerMotion(r.verts, r.s_mm, kind_v, r.point, burst, t0, dur, allp[:, 1], allp[:, 2], allp[:, 3],
                       allp[:, 4], on, seg_limit, flow_rate, plan_speed, r.min_rate)


def _flow_runs(r: Route) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flow mode: the sprayed stretches of arc length (k, 2), and the plan's rate fraction and speed at
    every vertex. A point sprays over half the segment to each neighbour on its path (its ``ds``, as the
    plan deposits it); consecutive sprayed points make one stretch."""
    layer = r.layer
    flow = np.asarray(layer.flow, dtype=np.float64)
    owner = r.point if r.owner is None else r.owner
    rate = np.where(owner >= 0, flow[np.maximum(owner, 0)], 0.0)
    paint = r.kinds == PAINT
    speed = layer.speed_mm_s()
    plan_speed = np.where(r.point >= 0, speed[np.maximum(r.point, 0)], np.inf)
    on = rate > 0
    # a segment whose two ends are one plan point's (a gap's end, :func:`_split_gap_ends`) is all that
    # point's: the spray stretch ends (or starts) at its far vertex
    own = paint & (r.seg_points[:, 0] == r.seg_points[:, 1]) & (r.seg_points[:, 0] >= 0)
    half = np.where(paint, np.where(own, 1.0, 0.5) * r.seg_len, 0.0)
    gap_end = (r.point < 0) & (owner >= 0)
    half_in = np.where(gap_end, 0.0, np.concatenate([[0.0], half]))
    half_out = np.where(gap_end, 0.0, np.concatenate([half, [0.0]]))
    # a stretch breaks where a vertex is off or where the segment between two on vertices is not painted
    joined = on[:-1] & on[1:] & paint
    start = on & ~np.concatenate([[False], joined])
    end = on & ~np.concatenate([joined, [False]])
    runs = np.column_stack([r.s_mm[start] - half_in[start], r.s_mm[end] + half_out[end]])
    return runs, rate, plan_speed


def plan_motion(plan: Plan, settings: MotionSettings = MotionSettings(),
                dwells: list[np.ndarray] | None = None) -> Motion:
    """Each layer's trajectory for ``plan`` (or for the commanded ``dwells``, one array per layer)."""
    settings.check()
    out, routes = [], []
    start = None
    for k, layer in enumerate(plan.layers):
        if len(layer.paths) == 0:
            continue
        route = layer_route(layer, settings, start, k)
        out.append(time_route(route, None if dwells is None else dwells[k]))
        routes.append(route)
        start = route.verts[-1]
    return Motion(tuple(out), settings, tuple(routes))


# ----------------------------------------------------------------------------------------------------------
# evaluation

def _phase_state(lm: LayerMotion, t: np.ndarray):
    """Arc length, speed, acceleration and jerk at layer times ``t`` (from the constant-jerk phases)."""
    k = np.clip(np.searchsorted(lm.t0_s, t, side="right") - 1, 0, len(lm.t0_s) - 1)
    tau = np.clip(t - lm.t0_s[k], 0.0, lm.dur_s[k])
    j, a, v = lm.j_mm_s3[k], lm.a0_mm_s2[k], lm.v0_mm_s[k]
    s = lm.s0_mm[k] + tau * (v + tau * (a / 2.0 + tau * j / 6.0))
    return s, v + tau * (a + tau * j / 2.0), a + tau * j, j


def _time_at(lm: LayerMotion, s: np.ndarray) -> np.ndarray:
    """The first time the trajectory reaches arc length ``s`` (at a burst: its arrival)."""
    s = np.asarray(s, dtype=np.float64)
    if len(s) == 0:
        return np.zeros(0)
    send = lm.s0_mm + lm.dur_s * (lm.v0_mm_s + lm.dur_s * (lm.a0_mm_s2 / 2 + lm.dur_s * lm.j_mm_s3 / 6))
    # phases in order: their end positions do not decrease; the first phase that ends at or past s
    k = np.clip(np.searchsorted(send, s - 1e-12, side="left"), 0, len(send) - 1)
    s0, v, a, j, dur = lm.s0_mm[k], lm.v0_mm_s[k], lm.a0_mm_s2[k], lm.j_mm_s3[k], lm.dur_s[k]
    # Newton (monotone: speed >= 0), from the linear guess
    tau = np.clip(np.where(send[k] > s0, (s - s0) / np.maximum(send[k] - s0, 1e-300) * dur, 0.0), 0.0, dur)
    for _ in range(30):
        f = s0 + tau * (v + tau * (a / 2 + tau * j / 6)) - s
        fp = v + tau * (a + tau * j / 2)
        step = np.where(fp > 1e-12, f / np.maximum(fp, 1e-12), 0.0)
        tau = np.clip(tau - step, 0.0, dur)
        if np.max(np.abs(step)) < 1e-12:
            break
    # where a moving phase is too slow for Newton (speed ~ 0 at its start), bisect
    bad = np.abs(s0 + tau * (v + tau * (a / 2 + tau * j / 6)) - s) > 1e-7
    if bad.any():
        lo, hi = np.zeros(bad.sum()), dur[bad]
        sb, s0b, vb, ab, jb = s[bad], s0[bad], v[bad], a[bad], j[bad]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            below = s0b + mid * (vb + mid * (ab / 2 + mid * jb / 6)) < sb
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        tau[bad] = 0.5 * (lo + hi)
    return lm.t0_s[k] + tau


@dataclass(frozen=True)
class Samples:
    """A layer's trajectory sampled every ``dt`` (and at every spray switch): times (s), arc length (mm),
    position (n, 3) in mm, speed, tangential acceleration and jerk along the path, physical spray state."""

    t_s: np.ndarray
    s_mm: np.ndarray
    xyz_mm: np.ndarray
    speed_mm_s: np.ndarray
    accel_mm_s2: np.ndarray
    jerk_mm_s3: np.ndarray
    spray: np.ndarray


def sample(lm: LayerMotion, dt_s: float) -> Samples:
    """Sample ``lm`` every ``dt_s`` seconds, plus the spray's switching instants (so intervals never straddle
    one). ``spray[i]``: the paint is on over the interval from sample i to i + 1."""
    n = lm.time_s / dt_s + len(lm.spray_on_s.ravel())
    need = n * SAMPLE_BYTES
    if not math.isfinite(need) or need > 0.5 * available_memory_bytes():
        raise ResourceError(f"motion: a layer's trajectory lasts {lm.time_s:,.4g} s, {n:,.4g} samples at "
                            f"{1000 * dt_s:g} ms, more than the memory holds; check the cell's limits (speed, "
                            "acceleration, jerk) and --vmax-mm-s, or paint a smaller wall")
    t = np.arange(0.0, lm.time_s, dt_s)
    t = np.unique(np.concatenate([t, [lm.time_s], lm.spray_on_s.ravel()]))
    s, v, a, j = _phase_state(lm, t)
    xyz = np.column_stack([np.interp(s, lm.s_mm, lm.xyz_mm[:, c]) for c in range(3)])
    mid = 0.5 * (t[:-1] + t[1:])
    k = np.searchsorted(lm.spray_on_s[:, 0], mid, side="right") - 1
    on = (k >= 0) & (mid < lm.spray_on_s[np.maximum(k, 0), 1]) if len(lm.spray_on_s) else np.zeros(len(mid), bool)
    return Samples(t, s, xyz, v, a, j, np.concatenate([on, [False]]))


def vertex_at(lm: LayerMotion, s_mm: np.ndarray) -> np.ndarray:
    """The route vertex nearest along the path to each arc length (its half segments on either side)."""
    mids = 0.5 * (lm.s_mm[:-1] + lm.s_mm[1:])
    return np.searchsorted(mids, s_mm, side="right")


def _segment_speed(lm: LayerMotion, s_mm: np.ndarray) -> np.ndarray:
    """The plan's speed (mm/s) on the route segment at each arc length: its limit on a painting segment
    (the slower of its two points', as the plan times it), the vertex's own elsewhere."""
    seg = np.clip(np.searchsorted(lm.s_mm, s_mm, side="right") - 1, 0, max(len(lm.s_mm) - 2, 0))
    lim = lm.speed_limit_mm_s[seg] if len(lm.speed_limit_mm_s) else np.full(len(s_mm), np.inf)
    return np.where((lim > 0) & np.isfinite(lim), lim, lm.plan_speed[vertex_at(lm, s_mm)])


def flow_weight(lm: LayerMotion, smp: Samples) -> np.ndarray:
    """Flow mode: the rate fraction the regulator delivers over each sample interval (the last: 0): the
    plan's rate at that point of the path times the executed over the planned speed there (the same paint
    per millimetre as the plan), within the regulator's range. Assumes the program's commands follow the
    trajectory's speed and are sent early by the regulator's lag (what the post makes of :func:`moves`' commands
    for the controller's own speed: :func:`paintcam.post.fit_flow`)."""
    if lm.rate is None or len(smp.t_s) < 2:
        return np.ones(len(smp.t_s))
    mid_s = 0.5 * (smp.s_mm[:-1] + smp.s_mm[1:])
    dt = np.diff(smp.t_s)
    v = np.divide(np.diff(smp.s_mm), dt, out=np.zeros(len(dt)), where=dt > 1e-12)
    k = vertex_at(lm, mid_s)
    q, vp = lm.rate[k], _segment_speed(lm, mid_s)
    w = np.where(np.isfinite(vp) & (vp > 0), q * np.minimum(v / np.where(vp > 0, vp, 1.0), 1.0), q)
    w = np.where(q > 0, np.clip(w, lm.min_rate, 1.0), 0.0)
    # a burst (the gun stands still): the plan's rate
    w = np.where((v <= 1e-9) & (q > 0), q, w)
    return np.concatenate([w, [0.0]])


def layer_deposit(lm: LayerMotion, layer: Layer, px_per_mm: float, shape: tuple[int, int], dt_s: float,
                  samples: Samples | None = None) -> np.ndarray:
    """Intensity the executed trajectory lays: every spray-on sample interval, its time spread along its
    chord in pieces of at most half a pixel, convolved with the layer's stroke."""
    smp = samples or sample(lm, dt_s)
    on = np.flatnonzero(smp.spray[:-1])
    p0, p1 = smp.xyz_mm[on, :2], smp.xyz_mm[on + 1, :2]
    dt = smp.t_s[on + 1] - smp.t_s[on]
    if lm.rate is not None:
        dt = dt * flow_weight(lm, smp)[on]
    pieces = np.maximum(1, np.ceil(np.linalg.norm(p1 - p0, axis=1) * px_per_mm * 2.0)).astype(np.int64)
    rep = np.repeat(np.arange(len(on)), pieces)
    first = np.concatenate([[0], np.cumsum(pieces)[:-1]])
    frac = (np.arange(len(rep)) - first[rep] + 0.5) / pieces[rep]
    pts = p0[rep] + (p1 - p0)[rep] * frac[:, None]
    weight = dt[rep] / pieces[rep]
    kernel = stroke_kernel(layer.stroke, px_per_mm)
    return convolve(splat(mm_to_px(pts, px_per_mm), weight, shape), kernel)


def executed_canvas(plan: Plan, motion: Motion) -> np.ndarray:
    """The canvas the executed motion paints (float32, canvas frame, clamped at 1)."""
    canvas = np.zeros(plan.shape, dtype=np.float32)
    layers = [layer for layer in plan.layers if len(layer.paths)]
    for layer, lm in zip(layers, motion.layers):
        canvas = np.minimum(canvas + layer_deposit(lm, layer, plan.px_per_mm, plan.shape, motion.settings.sample_dt_s),
                            1.0)
    return canvas


def executed_dwell(lm: LayerMotion, route: Route) -> np.ndarray:
    """Dwell (s) every plan point gets from the executed trajectory: half the time of each painting segment
    beside it, plus its burst. Exact (from the phases), the same bookkeeping as the plan's ``ds / speed``."""
    t = _time_at(lm, lm.s_mm)
    seg_t = np.diff(t)
    # a vertex that holds a burst is reached at t and left after the burst: the burst is not segment time
    seg_t = seg_t - lm.burst_s[:-1]
    seg_points, burst_point = route.seg_points, route.burst_point
    paint = lm.kind[1:] == PAINT
    out = np.zeros(len(route.layer.paths))
    half = np.where(paint, 0.5 * seg_t, 0.0)
    for end in (0, 1):
        p = seg_points[:, end]
        ok = p >= 0
        np.add.at(out, p[ok], half[ok])
    okb = burst_point >= 0
    np.add.at(out, burst_point[okb], lm.burst_s[okb])
    return out


def moves(lm: LayerMotion, on_delay_s: float, off_delay_s: float, flow: FlowLaw | None = None) -> dict[str, np.ndarray]:
    """The layer's moves: the route's vertices plus one point at every spray command (compensated).

    Flow mode (``lm.rate`` and the regulator ``flow``): a ``cruise_mm_s`` column (the speed the move aims at:
    its segment's limit, the plan's speed there) and a ``flow``
    column, the command (0-1) for each row's move at that speed: the plan's rate over it through the
    regulator's law (not yet sent early for the lag: the post does that on the controller's time law); a
    row with the spray off holds the command of the next sprayed row (the regulator is set before the
    valve opens). The plan's rate changes half-way between two points: a row ends there too."""
    s_vert = lm.s_mm
    t_v = _time_at(lm, lm.s_mm)
    if lm.rate is not None and flow is not None and len(lm.s_mm) > 1:
        # where a point's half-segment begins: its rate holds from there
        changes = np.flatnonzero((lm.rate[1:] != lm.rate[:-1]) & ((lm.rate[1:] > 0) | (lm.rate[:-1] > 0)))
        s_half = 0.5 * (lm.s_mm[changes] + lm.s_mm[changes + 1])
        s_vert = np.concatenate([lm.s_mm, s_half])
        t_v = np.concatenate([t_v, _time_at(lm, s_half)])
    on = lm.spray_on_s
    cmd_t = np.concatenate([on[:, 0] - on_delay_s, on[:, 1] - off_delay_s]) if len(on) else np.zeros(0)
    cmd_state = np.concatenate([np.ones(len(on), bool), np.zeros(len(on), bool)])
    cmd_t = np.clip(cmd_t, 0.0, lm.time_s)
    s_cmd, _, _, _ = _phase_state(lm, cmd_t)
    # merge: vertices and command points by time (a command at a vertex comes after it)
    t_all = np.concatenate([t_v, cmd_t])
    is_cmd = np.concatenate([np.zeros(len(t_v), bool), np.ones(len(cmd_t), bool)])
    order = np.lexsort((is_cmd, t_all))
    s_all = np.concatenate([s_vert, s_cmd])[order]
    t_all = t_all[order]
    xyz = np.column_stack([np.interp(s_all, lm.s_mm, lm.xyz_mm[:, c]) for c in range(3)])
    # kind of the segment each point ends: the vertex's own; a command point's is its segment's
    seg = np.clip(np.searchsorted(lm.s_mm, s_all, side="left"), 0, len(lm.s_mm) - 1)
    kind = lm.kind[seg]
    state = np.zeros(len(t_all), bool)
    cmd_sorted = is_cmd[order]
    st = np.concatenate([np.zeros(len(t_v), bool), cmd_state])[order]
    # the command in force after each point: the last command at or before it
    last = np.maximum.accumulate(np.where(cmd_sorted, np.arange(len(t_all)), -1))
    state = np.where(last >= 0, st[np.maximum(last, 0)], False)
    dt = np.diff(t_all)
    dsv = np.diff(s_all)
    speed = np.concatenate([[0.0], np.divide(dsv, dt, out=np.zeros_like(dsv), where=dt > 1e-12)])
    out = {"xyz_mm": xyz, "speed_mm_s": speed, "kind": kind.astype(np.int8), "spray": state, "t_s": t_all}
    if lm.rate is not None and flow is not None:
        out["flow"] = _row_commands(lm, t_all, flow)
        # the speed each row's move aims at (the program writes it): its segment's limit, the plan's speed
        # there; the controller's own acceleration between levels is what the post makes the flow follow
        seg_of = np.clip(seg - 1, 0, len(lm.speed_limit_mm_s) - 1)
        out["cruise_mm_s"] = np.where(kind == TRAVEL, 0.0, lm.speed_limit_mm_s[seg_of])
    return out


def _row_commands(lm: LayerMotion, t_rows: np.ndarray, flow: FlowLaw, probes: int = 8) -> np.ndarray:
    """The flow command of every row's move (row 0: the first move's): the mean of the plan's rate over the
    row (``probes`` samples), through the regulator's law. For the move at its ``cruise_mm_s``; the post
    (:func:`paintcam.post.fit_flow`) makes it follow the controller's own speed and sends it the
    regulator's lag early on the controller's time law."""
    n = len(t_rows)
    if n == 0:
        return np.zeros(0)
    t0 = np.concatenate([t_rows[:1], t_rows[:-1]])
    frac = (np.arange(probes) + 0.5) / probes
    probe = np.clip((t0[:, None] + (t_rows - t0)[:, None] * frac[None, :]).ravel(), 0.0, lm.time_s)
    s_p, _, _, _ = _phase_state(lm, probe)
    q = lm.rate[vertex_at(lm, s_p)]
    # in the spray's on stretches only
    if len(lm.spray_on_s):
        mid = np.searchsorted(lm.spray_on_s[:, 0], probe, side="right") - 1
        sprayed = (mid >= 0) & (probe <= lm.spray_on_s[np.maximum(mid, 0), 1] + 1e-12)
    else:
        sprayed = np.zeros(len(probe), bool)
    w = np.where(sprayed & (q > 0), np.clip(q, lm.min_rate, 1.0), 0.0).reshape(n, probes)
    counted = (w > 0).sum(axis=1)
    mean = np.divide(w.sum(axis=1), counted, out=np.zeros(n), where=counted > 0)
    cmd = np.where(mean > 0, flow.command(np.maximum(mean, flow.min_rate)), 0.0)
    # off rows hold the next sprayed row's command (and after the last one, the last)
    idx = np.where(cmd > 0, np.arange(n), n)
    nxt = np.minimum.accumulate(idx[::-1])[::-1]
    prv = np.maximum.accumulate(np.where(cmd > 0, np.arange(n), -1))
    fill = np.where(nxt < n, cmd[np.minimum(nxt, n - 1)], np.where(prv >= 0, cmd[np.maximum(prv, 0)], 0.0))
    return np.where(cmd > 0, cmd, fill)
