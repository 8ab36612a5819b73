"""Run a G-code program through LinuxCNC's real trajectory planner, headless, on a simulated 3-axis machine.

`run_program(ngc)` writes a throw-away LinuxCNC configuration (an INI file, a HAL file and a display
script) into a work folder, starts `linuxcnc -r CONFIG.ini`, and returns the machine's state sampled once per
servo cycle while the program ran: the joint feedback positions (trivkins, so the TCP in machine coordinates),
`motion.program-line`, `motion.digital-out-00..03` and `motion.analog-out-00..01`.

How it works:
  - HAL: `basic_sim.tcl` (motmod, a pass-through pid and a sample-hold mux per joint, simulated home switches),
    plus `sampler` (one FIFO, one row per servo cycle, added to servo-thread after the motion controller) and
    `halsampler -t` streaming that FIFO into a text file.
  - The display (`[DISPLAY] DISPLAY`) is a Python script using the `linuxcnc` module: e-stop reset, machine on,
    home all (immediate homing: HOME_SEARCH_VEL = 0), MODE_AUTO, open the program, AUTO_RUN, wait until the
    interpreter is idle and the motion queue empty, wait until halsampler has emptied the FIFO, exit (LinuxCNC
    then shuts down). It records the outcome (or the first error) in a JSON file.
  - uspace's `rtapi_app` refuses to run as root: as root the run goes through `runuser` as an ordinary user
    (`paintcamsim`, created with `useradd` when missing); the work folder is made theirs.
  - The servo thread runs POSIX non-realtime, but every cycle gives one sample and motion plans with the nominal
    period, so sample index x servo period is machine time even when the host lags.
  - Only one LinuxCNC can run on a machine at a time (/tmp/linuxcnc.lock, NML and HAL shared memory): runs are
    serialised with a lock file.

No paintcam import: this module only needs numpy and an installed LinuxCNC (Debian's `linuxcnc-uspace`).
"""

from __future__ import annotations

import fcntl
import json
import os
import pwd
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SIM_USER = "paintcamsim"
SYSTEM_PYTHON = "/usr/bin/python3"  # the Python whose dist-packages hold the `linuxcnc` and `hal` modules
LOCK_FILE = Path(tempfile.gettempdir()) / "paintcam-linuxcnc-sim.lock"
FIFO_DEPTH = 200_000  # samples (200 s at 1 kHz) that halsampler may lag behind before samples are lost
CLEAN_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"

# The sampler's columns, in order: (type letter, HAL signal or pin it reads).
# f float, b bit, s s32, u u32 (sampler(9)).
COLUMNS = (
    ("f", "J0:pos-fb"),
    ("f", "J1:pos-fb"),
    ("f", "J2:pos-fb"),
    ("s", "motion.program-line"),
    ("b", "motion.digital-out-00"),
    ("b", "motion.digital-out-01"),
    ("b", "motion.digital-out-02"),
    ("b", "motion.digital-out-03"),
    ("f", "motion.analog-out-00"),
    ("f", "motion.analog-out-01"),
    ("b", "spindle.0.on"),
)


@dataclass(frozen=True)
class Samples:
    """One row per servo cycle of the run, from the first cycle that differs from the machine at rest after homing
    (the first with motion.program-line > 0, or an earlier immediate output) to the first cycle after the last
    change of any sampled value, program-line included (a trailing dwell, when nothing sampled changes, is cut).
    The first row is already the first cycle of motion (the start is ~1 cycle earlier),
    and the last one is at rest: a move's duration_s is its planned time plus about 2 cycles.

    t_s: (n,) machine time from the first row, servo cycles x period; xyz_mm: (n, 3) joint feedback positions
    (machine = G54 coordinates); line: (n,) motion.program-line, the source line of the motion-queue item being
    executed (0 while the queue is empty: during a G4 dwell, which task times by the wall clock, not by servo
    cycles, or a stop for M3/M5;
    collinear G1s merged under G64 P report the last one's line); dout: (n, 4) bool motion.digital-out-00..03;
    aout: (n, 2) motion.analog-out-00..01; spindle: (n,) spindle.0.on; wall_s: wall time of the whole LinuxCNC run (start-up, ~2 s, and
    shut-down included); servo_period_s: the period the rows are spaced by."""

    t_s: np.ndarray
    xyz_mm: np.ndarray
    line: np.ndarray
    dout: np.ndarray
    aout: np.ndarray
    wall_s: float
    servo_period_s: float
    spindle: np.ndarray | None = None   # (n,) bool spindle.0.on (M3 ... M5)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def duration_s(self) -> float:
        """Machine time from the first row to the last."""
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def speed_mm_s(self) -> np.ndarray:
        """(n,) TCP speed by backward differences (the first row's is 0)."""
        v = np.zeros(len(self.t_s))
        if len(self.t_s) > 1:
            v[1:] = np.linalg.norm(np.diff(self.xyz_mm, axis=0), axis=1) / self.servo_period_s
        return v


def available() -> str | None:
    """None when LinuxCNC can be run here, else a one-line reason (for pytest.skip)."""
    for tool in ("linuxcnc", "halsampler", "halcmd"):
        if shutil.which(tool, path=CLEAN_PATH) is None:
            return f"LinuxCNC is not installed ({tool} not on PATH; Debian's linuxcnc-uspace, see .ci/get-linuxcnc)"
    if not Path(SYSTEM_PYTHON).is_file():
        return f"{SYSTEM_PYTHON} is missing (LinuxCNC's Python modules are installed for it)"
    probe = subprocess.run([SYSTEM_PYTHON, "-c", "import linuxcnc, hal"], check=False, capture_output=True, text=True,
                           env={"PATH": CLEAN_PATH})
    if probe.returncode != 0:
        tail = (probe.stderr.strip().splitlines() or ["?"])[-1]
        return f"LinuxCNC's Python modules do not import under {SYSTEM_PYTHON}: {tail}"
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            return "running as root and runuser is missing (rtapi_app refuses to run as root)"
        if not _user_exists(SIM_USER) and shutil.which("useradd") is None:
            return f"running as root, no user {SIM_USER} and no useradd to make one (rtapi_app refuses root)"
    return None


def required() -> bool:
    """With PAINTCAM_REQUIRE_LINUXCNC=1 (.ci/run sets it) a missing LinuxCNC fails the tests, else skips them."""
    return os.environ.get("PAINTCAM_REQUIRE_LINUXCNC", "") not in ("", "0")


def run_program(ngc: Path, *, speed_mm_s=(1000.0, 1000.0, 1000.0), accel_mm_s2=(5000.0, 5000.0, 5000.0),
                travel_mm=((-10.0, 2000.0), (-10.0, 2000.0), (-10.0, 500.0)), servo_period_s: float = 0.001,
                timeout_s: float = 300.0, workdir: Path | None = None) -> Samples:
    """Runs the G-code program `ngc` (the .ngc files beside it are copied along, for o<name> call subroutines)
    on a simulated XYZ gantry with per-axis speed, acceleration and travel limits, and returns its samples.

    The machine is homed at X0 Y0 Z0 (so each travel range must hold 0); G54 is zero. The program starts from
    there. `workdir`: where the configuration, logs and raw samples go (kept); default a temporary folder,
    removed afterwards. Raises RuntimeError (with the tail of LinuxCNC's output) when LinuxCNC fails, the
    program errors, samples were lost, or it does not finish within `timeout_s` of wall time."""
    reason = available()
    if reason is not None:
        raise RuntimeError(reason)
    ngc = Path(ngc).resolve()
    if not ngc.is_file():
        raise FileNotFoundError(ngc)
    for lo, hi in travel_mm:
        if not lo <= 0.0 <= hi:
            raise ValueError(f"travel {lo}..{hi} must hold the home position 0")

    keep = workdir is not None
    work = Path(workdir).resolve() if workdir is not None else Path(tempfile.mkdtemp(prefix="paintcam-lcnc-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        return _run(ngc, work, speed_mm_s, accel_mm_s2, travel_mm, servo_period_s, timeout_s)
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


# ---------------------------------------------------------------------------------------------------------------


def _user_exists(name: str) -> bool:
    try:
        pwd.getpwnam(name)
        return True
    except KeyError:
        return False


def _sim_user() -> pwd.struct_passwd | None:
    """The user to run LinuxCNC as: None when not root (run as ourselves), else SIM_USER (made when missing)."""
    if os.geteuid() != 0:
        return None
    if not _user_exists(SIM_USER):
        r = subprocess.run(["useradd", "-m", "-s", "/bin/sh", SIM_USER], check=False, capture_output=True, text=True)
        if r.returncode != 0 and not _user_exists(SIM_USER):
            raise RuntimeError(f"useradd {SIM_USER} failed: {r.stderr.strip()}")
    return pwd.getpwnam(SIM_USER)


def _run(ngc: Path, work: Path, speed, accel, travel, period: float, timeout_s: float) -> Samples:
    user = _sim_user()
    # The work folder and everything in it must be the run's user's; the folders above it must be traversable.
    progdir = work / "programs"
    if ngc.parent != progdir:  # (a rerun of a program from a kept workdir's copy reuses it)
        if progdir.exists():
            shutil.rmtree(progdir)
        progdir.mkdir()
        for f in ngc.parent.iterdir():
            if f.is_file() and (f.suffix.lower() == ".ngc" or f == ngc):
                shutil.copy2(f, progdir / f.name)
    main = progdir / ngc.name
    samples_txt = work / "samples.txt"
    result_json = work / "result.json"
    log = work / "linuxcnc.log"
    for stale in (samples_txt, result_json, log, work / "sim.var.bak"):
        stale.unlink(missing_ok=True)
    _write_config(work, main, progdir, speed, accel, travel, period, samples_txt, result_json)
    if user is not None:
        for p in [work, *work.rglob("*")]:
            os.chown(p, user.pw_uid, user.pw_gid)

    env = {"PATH": CLEAN_PATH, "LANG": "C.UTF-8", "HOME": user.pw_dir if user else os.environ.get("HOME", "/tmp")}
    if user is not None:
        _check_reachable(work, user, env)
    cmd = ["linuxcnc", "-r", str(work / "sim.ini")]
    if user is not None:
        cmd = ["runuser", "-u", user.pw_name, "--", "env", "-i", *(f"{k}={v}" for k, v in env.items()), *cmd]

    LOCK_FILE.touch(exist_ok=True)
    with open(LOCK_FILE, "r+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        t0 = time.monotonic()
        with open(log, "wb") as out:
            proc = subprocess.Popen(cmd, cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
            try:
                rc = proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                _stop(proc, user, env)
                raise RuntimeError(f"LinuxCNC did not finish within {timeout_s:.0f} s\n{_tail(log)}") from None
        wall = time.monotonic() - t0

    result = json.loads(result_json.read_text()) if result_json.is_file() else None
    if result is None or not result.get("ok"):
        why = result.get("error") if result else f"the display script left no result (linuxcnc exit {rc})"
        raise RuntimeError(f"LinuxCNC run of {ngc.name} failed: {why}\n{_tail(log)}")
    raw = _read_samples(samples_txt, log)
    return _trim(raw, period, wall)


def _check_reachable(work: Path, user: pwd.struct_passwd, env: dict[str, str]) -> None:
    """The run's user must reach and write the work folder (not so under a root-only folder such as /root)."""
    r = subprocess.run(["runuser", "-u", user.pw_name, "--", "test", "-w", str(work / "sim.ini")], check=False,
                       env=env, capture_output=True)
    if r.returncode != 0:
        raise RuntimeError(f"user {user.pw_name} cannot write {work}: pass a workdir they can reach (e.g. under /tmp)")


def _stop(proc: subprocess.Popen, user, env) -> None:
    """Ends the LinuxCNC run we started (its process group), then unloads what it left in HAL."""
    for sig, grace_s in ((15, 30.0), (9, 10.0)):  # linuxcnc cleans up on SIGTERM (its trap), which takes a while
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        t_end = time.monotonic() + grace_s
        gone = False
        while time.monotonic() < t_end and not gone:
            proc.poll()  # reap runuser itself
            try:
                os.killpg(proc.pid, 0)
                time.sleep(0.1)
            except ProcessLookupError:
                gone = True
        if gone:
            break
    proc.wait()
    cmd = ["halrun", "-U"]
    if user is not None:
        cmd = ["runuser", "-u", user.pw_name, "--", "env", "-i", *(f"{k}={v}" for k, v in env.items()), *cmd]
    subprocess.run(cmd, check=False, env=env, stdin=subprocess.DEVNULL, capture_output=True, timeout=60)
    Path("/tmp/linuxcnc.lock").unlink(missing_ok=True)


def _tail(log: Path, n: int = 40) -> str:
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return "(no LinuxCNC output)"
    return "--- LinuxCNC output (tail) ---\n" + "\n".join(lines[-n:])


def _read_samples(path: Path, log: Path) -> np.ndarray:
    """halsampler -t output -> (n, 1 + len(COLUMNS)) array: sample number, then the columns."""
    if not path.is_file():
        raise RuntimeError(f"no samples were written ({path.name} missing)\n{_tail(log)}")
    rows = []
    for text in path.read_text().splitlines():
        if text.strip() == "overrun":
            raise RuntimeError("the sampler's FIFO overran: samples were lost (raise FIFO_DEPTH)")
        fields = text.split()
        if len(fields) != 1 + len(COLUMNS):
            continue  # a line cut short when halsampler was stopped
        rows.append([float(x) for x in fields])
    data = np.array(rows, dtype=float).reshape(-1, 1 + len(COLUMNS))
    if len(data) == 0:
        raise RuntimeError(f"no samples were written\n{_tail(log)}")
    if np.any(np.diff(data[:, 0]) != 1):
        raise RuntimeError("gaps in the sample numbers: samples were lost")
    return data


def _trim(raw: np.ndarray, period: float, wall: float) -> Samples:
    cols = raw[:, 1:]
    line = cols[:, 3].astype(np.int64)
    # The machine is homed in place, at rest, outputs off: the run starts with the first row that differs from the
    # first one sampled (the first motion-queue item or an immediate output, whichever comes first).
    started = np.flatnonzero((line > 0) | np.any(cols != cols[0], axis=1))
    if len(started) == 0:
        raise RuntimeError("the program neither moved nor switched an output")
    start = int(started[0])
    changed = np.flatnonzero(np.any(cols[1:] != cols[:-1], axis=1)) + 1  # rows differing from the previous one
    end = int(changed[-1]) if len(changed) and changed[-1] >= start else start  # last row that changed
    end = min(end + 1, len(cols) - 1)  # plus the first row at rest
    sl = slice(start, end + 1)
    n = end + 1 - start
    return Samples(
        t_s=np.arange(n) * period,
        xyz_mm=cols[sl, 0:3].copy(),
        line=line[sl].copy(),
        dout=cols[sl, 4:8] != 0,
        aout=cols[sl, 8:10].copy(),
        wall_s=wall,
        servo_period_s=period,
        spindle=cols[sl, 10] != 0,
    )


def _write_config(work: Path, main: Path, progdir: Path, speed, accel, travel, period: float, samples_txt: Path,
                  result_json: Path) -> None:
    period_ns = round(period * 1e9)
    letters = "XYZ"
    vmax, amax = max(speed), max(accel)
    joints = []
    for j, (v, a, (lo, hi)) in enumerate(zip(speed, accel, travel)):
        joints.append(f"""
[AXIS_{letters[j]}]
MAX_VELOCITY = {v}
MAX_ACCELERATION = {a}
MIN_LIMIT = {lo}
MAX_LIMIT = {hi}

[JOINT_{j}]
TYPE = LINEAR
HOME = 0.0
HOME_OFFSET = 0.0
HOME_SEARCH_VEL = 0.0
HOME_LATCH_VEL = 0.0
HOME_USE_INDEX = NO
HOME_SEQUENCE = 0
MAX_VELOCITY = {v}
MAX_ACCELERATION = {a}
MIN_LIMIT = {lo}
MAX_LIMIT = {hi}
FERROR = 1000.0
MIN_FERROR = 1000.0
""")
    (work / "sim.ini").write_text(f"""# Written by tests/linuxcnc_sim.py: a simulated XYZ gantry that runs one program and exits.
[EMC]
VERSION = 1.1
MACHINE = paintcam-sim
DEBUG = 0

[DISPLAY]
DISPLAY = {work / "display.py"}
CYCLE_TIME = 0.100
POSITION_OFFSET = RELATIVE
POSITION_FEEDBACK = ACTUAL
MAX_FEED_OVERRIDE = 1.0

[TASK]
TASK = milltask
CYCLE_TIME = 0.001

[RS274NGC]
PARAMETER_FILE = {work / "sim.var"}
SUBROUTINE_PATH = {progdir}

[EMCMOT]
EMCMOT = motmod
COMM_TIMEOUT = 1.0
BASE_PERIOD = 0
SERVO_PERIOD = {period_ns}

[EMCIO]
EMCIO = io
CYCLE_TIME = 0.100
TOOL_TABLE = {work / "tool.tbl"}

[HAL]
HALFILE = LIB:basic_sim.tcl -no_use_hal_manualtoolchange -no_sim_spindle
HALFILE = {work / "sampler.hal"}

[TRAJ]
COORDINATES = XYZ
LINEAR_UNITS = mm
ANGULAR_UNITS = degree
DEFAULT_LINEAR_VELOCITY = {vmax}
MAX_LINEAR_VELOCITY = {vmax}
DEFAULT_LINEAR_ACCELERATION = {amax}
MAX_LINEAR_ACCELERATION = {amax}
POSITION_FILE = {work / "position.txt"}

[KINS]
KINEMATICS = trivkins coordinates=XYZ
JOINTS = 3
{"".join(joints)}""")
    (work / "tool.tbl").write_text("")
    (work / "sim.var").write_text("")
    cfg = "".join(t for t, _ in COLUMNS)
    hal = [
        "# Written by tests/linuxcnc_sim.py: one sample per servo cycle into a FIFO, streamed to a file.",
        f"loadrt sampler depth={FIFO_DEPTH} cfg={cfg}",
        "addf sampler.0 servo-thread",
    ]
    for i, (_, src) in enumerate(COLUMNS):
        if ":" in src:  # a signal basic_sim.tcl made
            hal.append(f"net {src} => sampler.0.pin.{i}")
        else:  # a pin: a new signal of its own
            hal.append(f"net s-{src.replace('.', '-')} {src} => sampler.0.pin.{i}")
    hal.append(f"loadusr halsampler -c 0 -t {samples_txt}")
    (work / "sampler.hal").write_text("\n".join(hal) + "\n")
    display = work / "display.py"
    display.write_text(_DISPLAY.replace("@PROGRAM@", repr(str(main))).replace("@RESULT@", repr(str(result_json)))
                       .replace("@PYTHON@", SYSTEM_PYTHON))
    display.chmod(0o755)


_DISPLAY = r'''#!@PYTHON@
# Written by tests/linuxcnc_sim.py: the "display" of the simulated machine. Runs one program, then exits,
# which shuts LinuxCNC down. Records the outcome in a JSON file.
import json, sys, time
import hal
import linuxcnc

PROGRAM = @PROGRAM@
RESULT = @RESULT@
s = linuxcnc.stat()
c = linuxcnc.command()
e = linuxcnc.error_channel()
h = hal.component("paintcamsim-display")  # hal.get_value needs a component of our own
h.ready()
errors = []


def finish(ok, error=None):
    with open(RESULT, "w") as f:
        json.dump({"ok": ok, "error": error, "messages": errors}, f)
    sys.exit(0)


def poll_errors():
    while True:
        m = e.poll()
        if not m:
            return
        kind, text = m
        errors.append(text)
        if kind in (linuxcnc.NML_ERROR, linuxcnc.OPERATOR_ERROR):
            finish(False, text)


def wait(cond, timeout, what, required=True):
    t_end = time.monotonic() + timeout
    while True:
        s.poll()
        poll_errors()
        if cond():
            return True
        if time.monotonic() > t_end:
            if required:
                finish(False, "timed out waiting for " + what)
            return False
        time.sleep(0.005)


try:
    wait(lambda: True, 30, "the task")
    c.state(linuxcnc.STATE_ESTOP_RESET)
    wait(lambda: s.task_state == linuxcnc.STATE_ESTOP_RESET, 30, "e-stop reset")
    c.state(linuxcnc.STATE_ON)
    wait(lambda: s.task_state == linuxcnc.STATE_ON, 30, "machine on")
    c.mode(linuxcnc.MODE_MANUAL)
    wait(lambda: s.task_mode == linuxcnc.MODE_MANUAL, 30, "manual mode")
    c.home(-1)
    wait(lambda: all(s.homed[j] for j in range(s.joints)), 60, "homing")
    c.mode(linuxcnc.MODE_AUTO)
    wait(lambda: s.task_mode == linuxcnc.MODE_AUTO, 30, "auto mode")
    c.program_open(PROGRAM)
    c.wait_complete(30)
    c.auto(linuxcnc.AUTO_RUN, 0)
    wait(lambda: s.interp_state != linuxcnc.INTERP_IDLE or s.exec_state != linuxcnc.EXEC_DONE, 2,
         "the program to start", required=False)
    wait(lambda: s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0 and s.inpos
         and s.exec_state in (linuxcnc.EXEC_DONE, linuxcnc.EXEC_ERROR), 1e9, "the program to end")
    if s.exec_state == linuxcnc.EXEC_ERROR:
        finish(False, "the program ended in EXEC_ERROR: " + "; ".join(errors))
    time.sleep(0.05)  # a few more cycles at rest
    # Let halsampler catch up with the FIFO (it is stopped when LinuxCNC shuts down). curr-depth is counted
    # after each cycle's write, so it is at least 1 even when halsampler keeps up.
    wait(lambda: hal.get_value("sampler.0.curr-depth") <= 20, 120, "halsampler to read the FIFO")
    time.sleep(0.3)
    finish(True)
except SystemExit:
    raise
except Exception as exc:
    finish(False, "display script: %s: %s" % (type(exc).__name__, exc))
'''
