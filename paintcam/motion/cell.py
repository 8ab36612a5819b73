"""Robot cells: a TOML file -> :class:`Cell` (machine limits, kinematics, safety) and the pre-flight checks.

A cell is a robot arm (a URDF, checked with Pinocchio: inverse kinematics warm-started along each path,
reachability, joint limits, manipulability, joint speed needed against available) or a Cartesian gantry
(axis travel and per-axis limits). docs/cells.md has the format; ``samples/cells/`` has a UR10 in front of a
wall and a gantry. Lengths in mm and angles in degrees in the file; Pinocchio works in m and rad inside this
module only.

The canvas frame: origin at the picture's bottom-left corner, +X right, +Y up, +Z away from the wall (the
standoff). The gun sprays along the tool's +Z, so on target the tool's Z axis is the canvas's -Z; the turn
about the spray axis is free (the IK is a 5-DOF task).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..base import InputError, check_number, check_numbers, check_table, check_text
from .trajectory import Limits, Motion, validate_limits

__all__ = ["BLOCKING_FINDINGS", "Cell", "Finding", "check_motion", "check_standoffs", "default_gantry", "load_cell", "reach_figure", "reach_map"]

ROBOTS = ("ur3", "ur5", "ur10")
# the findings paintcam post refuses without --accept-findings (a point the machine cannot paint as planned);
# singularities and joint speeds only warn
BLOCKING_FINDINGS = ("unreachable", "joint_limit", "envelope", "travel")


@dataclass(frozen=True)
class Finding:
    """One pre-flight finding: what, where (layer and path 1-based, point 0-based in the plan), how bad."""

    kind: str
    layer: int
    path: int
    point: int
    xyz_mm: tuple[float, float, float]
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "layer": self.layer, "path": self.path, "point": self.point,
                "xyz_mm": list(self.xyz_mm), "detail": self.detail}


@dataclass(frozen=True)
class Cell:
    """A robot cell. ``kind``: "robot" or "gantry". Robot: ``urdf`` path, ``tool_frame``, base pose in the
    canvas frame (``base_xyz_mm``, ``base_rpy_deg``), ``tcp_mm`` (the nozzle in the flange frame),
    ``joint_speed_deg_s`` (None: the URDF's). Gantry: ``travel_mm`` ((lo, hi) per axis, canvas frame)."""

    name: str
    kind: str
    limits: Limits
    min_standoff_mm: float
    envelope_mm: tuple[tuple[float, float], ...] | None = None
    urdf: str | None = None
    tool_frame: str = "tool0"
    base_xyz_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    joint_speed_deg_s: tuple[float, ...] | None = None
    travel_mm: tuple[tuple[float, float], ...] | None = None
    manipulability_min: float = 0.01
    check_mm: float = 5.0
    source: str = "default"
    painting_speed_mm_s: float | None = None   # plan no faster than this (None: --vmax-mm-s alone)
    loop_iterations: int | None = None         # the loop's re-timings this machine needs (None: the default)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "source": self.source}


def default_gantry() -> Cell:
    """The cell without ``--cell``: a 4 m x 4 m x 0.4 m gantry, 1000/1000/500 mm/s, 5000/5000/3000 mm/s^2,
    250,000/250,000/100,000 mm/s^3 (x/y/z), safety minimum standoff 5 mm."""
    return Cell("default-gantry", "gantry", Limits(), 5.0, travel_mm=((0.0, 4000.0), (0.0, 4000.0), (0.0, 400.0)))


# ----------------------------------------------------------------------------------------------------------
# loading

def _num(where: str, key: str, value: Any, n: int | None = None, positive: bool = False, min_len: int = 1) -> Any:
    """One finite number (``n`` None) or a list of ``n`` (0: any length from ``min_len``) finite numbers."""
    out = check_number(value, key, where) if n is None else check_numbers(value, key, where, n or None, min_len=min_len)
    if positive and min(out if n is not None else (out,)) <= 0:
        raise InputError(f"{where}: '{key}' must be positive, not {value!r}")
    return out


def _ranges(where: str, key: str, value: Any) -> tuple[tuple[float, float], ...]:
    """Three (min, max) ranges in mm, x, y and z: an envelope or the axes' travel."""
    if not (isinstance(value, list) and len(value) == 3):
        raise InputError(f"{where}: '{key}' must be [[xmin, xmax], [ymin, ymax], [zmin, zmax]]")
    ranges = tuple(_num(where, key, r, 2) for r in value)
    if any(lo >= hi for lo, hi in ranges):
        raise InputError(f"{where}: '{key}': every range must be (min, max) with min < max")
    return ranges


_KEYS = {
    "top": {"name", "kind", "description", "robot", "base", "tool", "limits", "safety", "axes", "painting"},
    "painting": {"speed_mm_s", "loop_iterations"},
    "robot": {"urdf", "tool_frame", "joint_speed_deg_s"},
    "base": {"xyz_mm", "rpy_deg"},
    "tool": {"tcp_mm"},
    "limits": {"speed_mm_s", "accel_mm_s2", "jerk_mm_s3", "centripetal_mm_s2"},
    "safety": {"min_standoff_mm", "envelope_mm", "manipulability_min"},
    "axes": {"travel_mm", "speed_mm_s", "accel_mm_s2", "jerk_mm_s3"},
}


def _urdf_path(where: str, spec: str, base_dir: Path) -> str:
    if spec.startswith("example-robot-data:"):
        name = spec.split(":", 1)[1]
        if name not in ROBOTS:
            raise InputError(f"{where}: robot.urdf '{spec}': unknown robot; example-robot-data ships "
                             f"{', '.join('example-robot-data:' + r for r in ROBOTS)} (or give a URDF path)")
        try:
            import example_robot_data as erd
        except ImportError:
            raise InputError(f"{where}: robot.urdf '{spec}' needs the example-robot-data package "
                             "(pip install example-robot-data-loaders)") from None
        path = Path(erd.getModelPath("ur_description/urdf/ur10_robot.urdf")) / "ur_description" / "urdf" / \
            f"{name}_robot.urdf"
        return str(path)
    path = Path(spec)
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise InputError(f"{where}: robot.urdf '{spec}': no such file")
    return str(path)


def _painting(where: str, table: Any) -> dict[str, Any]:
    """``[painting]``: the fastest speed to plan for on this machine, and the loop's re-timings it needs."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: [painting] must be a table (speed_mm_s, loop_iterations)")
    out: dict[str, Any] = {}
    if "speed_mm_s" in table:
        out["painting_speed_mm_s"] = _num(where, "painting.speed_mm_s", table["speed_mm_s"], positive=True)
    if "loop_iterations" in table:
        n = table["loop_iterations"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"{where}: 'painting.loop_iterations' must be a whole number >= 0, not {n!r}")
        out["loop_iterations"] = n
    return out


def load_cell(path: str | Path) -> Cell:
    """Read a cell TOML (docs/cells.md); raises :class:`InputError` naming the file and what is wrong."""
    path = Path(path)
    where = f"cell {path}"
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{where}: cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: not valid TOML ({exc})") from None
    unknown = sorted(set(raw) - _KEYS["top"])
    for table, keys in _KEYS.items():
        if table != "top" and table in raw:
            unknown += [f"{table}.{k}" for k in sorted(set(check_table(raw[table], table, where)) - keys)]
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}")
    kind = check_text(raw.get("kind", "robot"), "kind", where, choices=("robot", "gantry"))
    name = check_text(raw.get("name", path.stem), "name", where, empty=False)
    check_text(raw.get("description", ""), "description", where)
    # a table of the other kind of machine would be ignored: a silent wrong answer
    other = [t for t in (("robot", "base", "tool", "limits") if kind == "gantry" else ("axes",)) if t in raw]
    if other:
        raise InputError(f"{where}: [{other[0]}] is not read for kind = \"{kind}\" (a "
                         f"{'gantry takes [axes]' if kind == 'gantry' else 'robot takes [robot], [base], [tool], [limits]'})")
    safety = raw.get("safety", {})
    min_standoff = _num(where, "safety.min_standoff_mm", safety.get("min_standoff_mm", 0.0))
    if min_standoff < 0:
        raise InputError(f"{where}: 'safety.min_standoff_mm' must be >= 0, not {min_standoff:g}")
    envelope = None
    if "envelope_mm" in safety:
        envelope = _ranges(where, "safety.envelope_mm", safety["envelope_mm"])
    manip = check_number(safety.get("manipulability_min", 0.01), "safety.manipulability_min", where, low=0.0)
    painting = _painting(where, raw.get("painting", {}))
    if kind == "gantry":
        axes = raw.get("axes")
        if not isinstance(axes, dict):
            raise InputError(f"{where}: a gantry needs an [axes] table (travel_mm, speed_mm_s, accel_mm_s2, jerk_mm_s3)")
        for key in ("travel_mm", "speed_mm_s", "accel_mm_s2", "jerk_mm_s3"):
            if key not in axes:
                raise InputError(f"{where}: missing key 'axes.{key}'")
        travel_t = _ranges(where, "axes.travel_mm", axes["travel_mm"])
        limits = Limits(*(_num(where, f"axes.{k}", axes[k], 3, positive=True)
                          for k in ("speed_mm_s", "accel_mm_s2", "jerk_mm_s3")))
        validate_limits(limits, where)
        return Cell(name, "gantry", limits, min_standoff, envelope, travel_mm=travel_t, source=str(path.resolve()),
                    **painting)
    if kind != "robot":
        raise InputError(f"{where}: 'kind' must be robot or gantry, not {kind!r}")
    robot = raw.get("robot")
    if not isinstance(robot, dict) or "urdf" not in robot:
        raise InputError(f"{where}: no robot: give [robot] urdf = \"example-robot-data:ur10\" or a URDF path")
    urdf = _urdf_path(where, check_text(robot["urdf"], "robot.urdf", where, empty=False), path.parent)
    tool_frame = check_text(robot.get("tool_frame", "tool0"), "robot.tool_frame", where, empty=False)
    base = raw.get("base", {})
    if "xyz_mm" not in base:
        raise InputError(f"{where}: missing key 'base.xyz_mm' (the robot base in the canvas frame)")
    base_xyz = _num(where, "base.xyz_mm", base["xyz_mm"], 3)
    if base_xyz[2] <= 0:
        raise InputError(f"{where}: the wall is behind the robot: base.xyz_mm z = {base_xyz[2]:g} mm, but the "
                         "robot base must stand in front of the wall (z > 0, the canvas frame's +Z points away "
                         "from the wall)")
    rpy = _num(where, "base.rpy_deg", base.get("rpy_deg", [0.0, 0.0, 0.0]), 3)
    tcp = _num(where, "tool.tcp_mm", raw.get("tool", {}).get("tcp_mm", [0.0, 0.0, 0.0]), 3)
    lim = raw.get("limits")
    if not isinstance(lim, dict):
        raise InputError(f"{where}: missing [limits] (speed_mm_s, accel_mm_s2, jerk_mm_s3 of the tool centre point)")
    values = {}
    for key in ("speed_mm_s", "accel_mm_s2", "jerk_mm_s3"):
        if key not in lim:
            raise InputError(f"{where}: missing key 'limits.{key}'")
        values[key] = _num(where, f"limits.{key}", lim[key], positive=True)
    centripetal = _num(where, "limits.centripetal_mm_s2", lim["centripetal_mm_s2"], positive=True) \
        if "centripetal_mm_s2" in lim else None
    limits = Limits((values["speed_mm_s"],) * 3, (values["accel_mm_s2"],) * 3, (values["jerk_mm_s3"],) * 3,
                    isotropic=True, centripetal_mm_s2=centripetal)
    qd = robot.get("joint_speed_deg_s")
    qd_t = _num(where, "robot.joint_speed_deg_s", qd, 0, positive=True) if qd is not None else None
    cell = Cell(name, "robot", limits, min_standoff, envelope, urdf=urdf,
                tool_frame=tool_frame, base_xyz_mm=base_xyz, base_rpy_deg=rpy,
                tcp_mm=tcp, joint_speed_deg_s=qd_t, manipulability_min=manip, source=str(path.resolve()), **painting)
    _Kinematics.of(cell)  # fail now on a URDF pinocchio cannot read or a frame it lacks
    return cell


def check_standoffs(cell: Cell, standoffs_mm: list[float]) -> None:
    """Refuse a plan whose layer standoff is below the cell's safety minimum."""
    for k, z in enumerate(standoffs_mm, start=1):
        if z < cell.min_standoff_mm:
            raise InputError(f"cell '{cell.name}': layer {k}'s standoff {z:g} mm is below the safety minimum "
                             f"standoff {cell.min_standoff_mm:g} mm (safety.min_standoff_mm); use larger strokes or "
                             "a cell that allows it")


# ----------------------------------------------------------------------------------------------------------
# kinematics (Pinocchio)

class _Kinematics:
    """Pinocchio model of a robot cell, its TCP frame, and a 5-DOF damped least-squares IK."""

    _cache: ClassVar[dict[tuple, _Kinematics]] = {}

    def __init__(self, cell: Cell):
        import pinocchio as pin

        self.pin = pin
        try:
            model = pin.buildModelFromUrdf(cell.urdf)
        except (ValueError, RuntimeError) as exc:
            raise InputError(f"cell '{cell.name}': robot URDF {cell.urdf} cannot be read by Pinocchio ({exc})") from None
        if not model.existFrame(cell.tool_frame):
            raise InputError(f"cell '{cell.name}': the robot has no frame '{cell.tool_frame}' (robot.tool_frame)")
        flange = model.frames[model.getFrameId(cell.tool_frame)]
        tcp = pin.SE3(np.eye(3), np.asarray(cell.tcp_mm) / 1000.0)
        self.fid = model.addFrame(pin.Frame("paintcam_tcp", flange.parentJoint, model.getFrameId(cell.tool_frame),
                                            flange.placement * tcp, pin.FrameType.OP_FRAME))
        self.model, self.data = model, model.createData()
        self.lo, self.hi = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
        if cell.joint_speed_deg_s is not None:
            if len(cell.joint_speed_deg_s) != model.nv:
                raise InputError(f"cell '{cell.name}': robot.joint_speed_deg_s has {len(cell.joint_speed_deg_s)} "
                                 f"values but the robot has {model.nv} joints")
            self.qd_max = np.radians(cell.joint_speed_deg_s)
        else:
            self.qd_max = model.velocityLimit.copy()
        r = pin.rpy.rpyToMatrix(*np.radians(cell.base_rpy_deg))
        self.base = pin.SE3(r, np.asarray(cell.base_xyz_mm) / 1000.0)   # canvas <- base
        self.base_inv = self.base.inverse()

    @classmethod
    def of(cls, cell: Cell) -> _Kinematics:
        key = (cell.urdf, cell.tool_frame, cell.tcp_mm, cell.base_xyz_mm, cell.base_rpy_deg, cell.joint_speed_deg_s)
        if key not in cls._cache:
            cls._cache[key] = cls(cell)
        return cls._cache[key]

    def target(self, xyz_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and spray direction of a canvas target, in the base frame."""
        p = self.base_inv.rotation @ (np.asarray(xyz_mm) / 1000.0) + self.base_inv.translation
        z = self.base_inv.rotation @ np.array([0.0, 0.0, -1.0])
        return p, z

    def fk(self, q: np.ndarray):
        pin = self.pin
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacement(self.model, self.data, self.fid)
        return self.data.oMf[self.fid]

    def solve(self, xyz_mm: np.ndarray, q0: np.ndarray, iters: int = 60) -> tuple[np.ndarray, float, float, bool]:
        """IK from ``q0``: joint angles, position error (mm), axis error (deg), within joint limits."""
        pin = self.pin
        p_t, z_t = self.target(xyz_mm)
        q = q0.copy()
        for _ in range(iters):
            m = self.fk(q)
            z = m.rotation[:, 2]
            e = np.concatenate([p_t - m.translation, np.cross(z, z_t)])
            if np.linalg.norm(e[:3]) < 1e-6 and np.linalg.norm(e[3:]) < 1e-6:
                break
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
            proj = np.eye(3) - np.outer(z, z)  # the turn about the spray axis is free
            jt = np.vstack([jac[:3], proj @ jac[3:]])
            lam = 1e-4
            dq = jt.T @ np.linalg.solve(jt @ jt.T + lam * np.eye(6), e)
            q = np.clip(q + dq, self.lo, self.hi)
        m = self.fk(q)
        pos_err = float(np.linalg.norm(p_t - m.translation)) * 1000.0
        axis_err = float(np.degrees(np.arccos(np.clip(m.rotation[:, 2] @ z_t, -1.0, 1.0))))
        inside = bool(np.all(q > self.lo + 1e-6) and np.all(q < self.hi - 1e-6))
        return q, pos_err, axis_err, inside

    def manipulability(self, q: np.ndarray) -> float:
        pin = self.pin
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
        return float(math.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))

    def seeds(self) -> list[np.ndarray]:
        """A few configurations to start the first IK of a path from (elbow up/down, wrist flips)."""
        base = []
        for sh in (-1.2, -2.0, -0.6):
            for el in (1.6, -1.6, 2.2):
                for w2 in (1.57, -1.57):
                    q = np.zeros(self.model.nq)
                    q[:6] = [0.0, sh, el, -1.57, w2, 0.0][: self.model.nq]
                    base.append(np.clip(q, self.lo, self.hi))
        return base


POS_TOL_MM = 0.1
AXIS_TOL_DEG = 0.1


def _ik(kin: _Kinematics, xyz: np.ndarray, q_prev: np.ndarray | None, margin: float | None = None
        ) -> tuple[np.ndarray, float, float, bool]:
    """Warm-started IK, falling back to the seeds when the warm start does not converge.

    Without a warm start (a path's first point, or a reach map's cell), with ``margin`` given: of the seeds'
    converged solutions, the best one, within the joint limits and with the largest manipulability, so
    that a finding means the robot has no better configuration there, not that the first seed found a
    poor one."""
    best = None
    if q_prev is not None:
        best = kin.solve(xyz, q_prev, iters=30)
        if best[1] < POS_TOL_MM and best[2] < AXIS_TOL_DEG and (margin is None or (
                best[3] and kin.manipulability(best[0]) >= margin)):
            return best
    good = None
    for seed in kin.seeds():
        got = kin.solve(xyz, seed)
        if best is None or (got[1] + got[2]) < (best[1] + best[2]):
            best = got
        if got[1] < POS_TOL_MM and got[2] < AXIS_TOL_DEG:
            if margin is None:
                return got
            score = (got[3], kin.manipulability(got[0]))
            if good is None or score > good[0]:
                good = (score, got)
            if got[3] and score[1] >= margin:
                return got
    if good is not None:
        return good[1]
    assert best is not None
    return best


def reachable(cell: Cell, xyz_mm: np.ndarray) -> bool:
    """Can ``cell`` put its nozzle at ``xyz_mm`` (canvas frame) spraying at the wall?"""
    if cell.envelope_mm is not None and not _inside(xyz_mm, cell.envelope_mm):
        return False
    if cell.kind == "gantry":
        return _inside(xyz_mm, cell.travel_mm)
    _, pos, ax, _ = _ik(_Kinematics.of(cell), np.asarray(xyz_mm, float), None)
    return pos < POS_TOL_MM and ax < AXIS_TOL_DEG


def _inside(xyz, box) -> bool:
    return all(lo - 1e-9 <= v <= hi + 1e-9 for v, (lo, hi) in zip(xyz, box))


# ----------------------------------------------------------------------------------------------------------
# pre-flight checks along the motion

def check_motion(cell: Cell, motion: Motion, max_findings: int = 200) -> dict[str, Any]:
    """Check every painting vertex of ``motion`` (robots: one every ``check_mm`` along each path, its ends
    always) and every approach, retract and travel vertex against ``cell``. Returns ``{name, kind,
    reachable_fraction, checked_points, counts, findings[]}``; a route-only vertex has path 0, point -1."""
    findings: list[Finding] = []
    counts = {"unreachable": 0, "joint_limit": 0, "singularity": 0, "joint_speed": 0, "envelope": 0,
              "travel": 0}
    checked = reach = 0
    kin = _Kinematics.of(cell) if cell.kind == "robot" else None
    layer_no = 0
    for route, lm in zip(motion.routes, motion.layers):
        layer_no = _layer_number(motion, route)
        paths = route.layer.paths
        path_of = np.repeat(np.arange(paths.n_paths), np.diff(paths.offsets))
        verts = lm.xyz_mm
        pts = np.flatnonzero(lm.point >= 0)
        # robots: every check_mm along the route (and every path's first and last point)
        if kin is not None and len(pts):
            sel = np.floor(lm.s_mm[pts] / cell.check_mm)
            firsts = np.concatenate([[True], np.diff(path_of[lm.point[pts]]) != 0])
            lasts = np.concatenate([firsts[1:], [True]])
            keep = firsts | lasts | np.concatenate([[True], np.diff(sel) != 0])
            pts = pts[keep]
        # and the route's own vertices (approach, retract, travel): a machine must reach those too
        pts = np.union1d(pts, np.flatnonzero(lm.point < 0))
        times = _vertex_times(lm, pts)
        q_prev, t_prev, path_prev = None, None, -1
        for v, t in zip(pts.tolist(), times.tolist()):
            xyz = verts[v]
            point = int(lm.point[v])
            path = int(path_of[point]) if point >= 0 else -1
            checked += 1
            where = (layer_no, path + 1, point, (float(xyz[0]), float(xyz[1]), float(xyz[2])))

            def add(kind: str, detail: str, where: tuple = where) -> None:
                counts[kind] += 1
                if len(findings) < max_findings:
                    findings.append(Finding(kind, where[0], where[1], where[2], where[3], detail))

            ok = True
            if cell.envelope_mm is not None and not _inside(xyz, cell.envelope_mm):
                add("envelope", "outside the cell's work envelope (safety.envelope_mm)")
                ok = False
            if cell.kind == "gantry":
                if not _inside(xyz, cell.travel_mm):
                    add("travel", "outside the gantry's axis travel (axes.travel_mm)")
                    ok = False
                reach += ok
                continue
            assert kin is not None
            # a path's first point: the best configuration of the seeds; along the path: continuity
            same = path == path_prev
            q, pos, ax, inside = _ik(kin, xyz, q_prev if same else None, None if same else cell.manipulability_min)
            if pos >= POS_TOL_MM or ax >= AXIS_TOL_DEG:
                add("unreachable", f"no joint angles within the limits put the nozzle there: IK misses by "
                                   f"{pos:.1f} mm and {ax:.2f} deg")
                q_prev, path_prev = None, -1
                continue
            if not inside:
                add("joint_limit", "reached only at a joint limit")
                ok = False
            w = kin.manipulability(q)
            if w < cell.manipulability_min:
                add("singularity", f"manipulability {w:.4f} below the margin {cell.manipulability_min:g}")
                ok = False
            if q_prev is not None and path == path_prev and t > t_prev:
                qd = np.abs(q - q_prev) / (t - t_prev)
                ratio = qd / kin.qd_max
                if ratio.max() > 1.0:
                    jn = int(np.argmax(ratio))
                    add("joint_speed", f"joint {jn + 1} needs {np.degrees(qd[jn]):.0f} deg/s of "
                                       f"{np.degrees(kin.qd_max[jn]):.0f} deg/s available")
                    ok = False
            reach += ok
            q_prev, t_prev, path_prev = q, t, path
    fraction = reach / checked if checked else 1.0
    return {"name": cell.name, "kind": cell.kind, "source": cell.source,
            "reachable_fraction": fraction, "checked_points": checked,
            "counts": counts, "findings": [f.as_dict() for f in findings],
            "findings_listed": len(findings), "findings_total": int(sum(counts.values())),
            "warning": _reach_warning(cell, fraction, checked, counts)}


def _reach_warning(cell: Cell, fraction: float, checked: int, counts: dict[str, int]) -> str | None:
    """One line when some checked points are not reachable within the limits (None when all are)."""
    if fraction >= 1.0:
        return None
    what = ", ".join(f"{n} {k}" for k, n in counts.items() if n)
    refused = any(counts[k] for k in BLOCKING_FINDINGS)
    fix = ("move or widen the gantry's travel (axes.travel_mm) over the canvas" if cell.kind == "gantry" else
           "move the robot's base (base.xyz_mm) or the canvas")
    return (f"cell '{cell.name}': only {100 * fraction:.1f} % of the {checked} checked points are reachable "
            f"(findings: {what}; report.json cell.findings){'; paintcam post will refuse the programs' if refused else ''}: "
            f"{fix}, or paint a smaller canvas (--width-mm)")


def _layer_number(motion: Motion, route) -> int:
    return int(route.layer_index) + 1


def _vertex_times(lm, verts: np.ndarray) -> np.ndarray:
    from .trajectory import _time_at

    return _time_at(lm, lm.s_mm[verts]) if len(verts) else np.zeros(0)


def reach_map(cell: Cell, width_mm: float, height_mm: float, standoff_mm: float, step_mm: float = 40.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reachability on a grid over the canvas at ``standoff_mm``: x (nx,), y (ny,) centres and a code grid
    (ny, nx): 0 reachable, 1 singular (below the manipulability margin), 2 joint limit, 3 unreachable.
    Serpentine, warm-started."""
    xs = np.arange(step_mm / 2, width_mm, step_mm)
    ys = np.arange(step_mm / 2, height_mm, step_mm)
    grid = np.zeros((len(ys), len(xs)), dtype=np.int8)
    kin = _Kinematics.of(cell) if cell.kind == "robot" else None
    q_prev = None
    for j, y in enumerate(ys):
        order = range(len(xs)) if j % 2 == 0 else range(len(xs) - 1, -1, -1)
        for i in order:
            xyz = np.array([xs[i], y, standoff_mm])
            if cell.envelope_mm is not None and not _inside(xyz, cell.envelope_mm):
                grid[j, i] = 3
                continue
            if kin is None:
                grid[j, i] = 0 if _inside(xyz, cell.travel_mm) else 3
                continue
            q, pos, ax, inside = _ik(kin, xyz, q_prev, cell.manipulability_min)
            if pos >= POS_TOL_MM or ax >= AXIS_TOL_DEG:
                grid[j, i] = 3
                q_prev = None
                continue
            q_prev = q
            grid[j, i] = 2 if not inside else (1 if kin.manipulability(q) < cell.manipulability_min else 0)
    return xs, ys, grid



REACH_CODES = ("reachable", "below the manipulability margin", "at a joint limit", "unreachable")


def reach_figure(xs: np.ndarray, ys: np.ndarray, grid: np.ndarray, standoff_mm: float | list[float], name: str):
    """The canvas coloured by reachability (:func:`reach_map`; with several standoffs, the worst code of
    each cell over them), +Y up, mm on the axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    colours = ["#4caf50", "#ffc107", "#ff7043", "#b71c1c"]
    step_x = xs[1] - xs[0] if len(xs) > 1 else 1.0
    step_y = ys[1] - ys[0] if len(ys) > 1 else 1.0
    extent = (xs[0] - step_x / 2, xs[-1] + step_x / 2, ys[0] - step_y / 2, ys[-1] + step_y / 2)
    w, h = extent[1] - extent[0], extent[3] - extent[2]
    fig, ax = plt.subplots(figsize=(7, 7 * h / w + 0.8), dpi=110)
    ax.imshow(grid, origin="lower", extent=extent, cmap=ListedColormap(colours), vmin=-0.5, vmax=3.5,
              interpolation="nearest")
    share = np.mean(grid == 0) * 100
    zs = standoff_mm if isinstance(standoff_mm, list) else [standoff_mm]
    ax.set_title(f"{name}: reach at standoff{'s' if len(zs) > 1 else ''} {'/'.join(f'{z:g}' for z in zs)} mm, "
                 f"{share:.1f} % reachable at all", fontsize=9)
    ax.set_xlabel("x (mm)", fontsize=8)
    ax.set_ylabel("y (mm)", fontsize=8)
    ax.legend(handles=[Patch(color=c, label=lab) for c, lab in zip(colours, REACH_CODES)], fontsize=7,
              loc="upper right")
    fig.tight_layout()
    return fig
