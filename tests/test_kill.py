"""kill -9 of ``paintcam run`` and ``paintcam post`` at random moments (issue 17).

The contract (docs: DESIGN.md's job folder; paintcam/base/files.py):

- every file of a job folder is written atomically: after a kill each one is, byte for byte, the old
  version or the new one, never partial, never missing;
- a program folder (``programs/<target>/``) is replaced whole: it is the old folder or the new one, with
  every file its report entry lists, never a mix and never absent;
- report.json is written last, after the files it lists: it is valid JSON, and once it is the new one, the
  files (``files``), program folders (``programs``) and dry-run pictures (``verify``) it lists are new too.
  The folder as a whole may mix old and new files (a run killed after writing plan.npz leaves the old
  report.json beside the new plan): that is the kill's mark, and the next command repairs it;
- what a killed writer leaves (dot-files: temp files, temp folders, folders moved aside) is gone after
  the next uninterrupted run, which leaves the folder exactly as a run that was never interrupted.

Kill times: half spread over the command's measured duration, half over its writing (from the first
temporary seen to its end), each stratified and jittered by a seeded RNG. PAINTCAM_KILL_TRIALS (default
20) sets the post trials; a fifth as many (at least 4) kill ``paintcam run``, on two targets (its dry run
draws a picture per target: one, KUKA's two files). PAINTCAM_KILL_SEED
changes the moments.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.job import missing_sections

TRIALS = int(os.environ.get("PAINTCAM_KILL_TRIALS", "20"))
RUN_TRIALS = max(4, TRIALS // 5)
SEED = int(os.environ.get("PAINTCAM_KILL_SEED", "17"))
TARGETS = ("gcode", "abb_rapid", "kuka_krl", "ur_script")
RUN_TARGETS = ("kuka_krl",)   # a .src and its .dat
# figures that differ between two runs of the same job (timings, memory)
TIMING_KEYS = {"compute_s", "plan_compute_s", "peak_rss_mb"}
RUN_A = ["--width-mm", "40", "--strokes-mm", "16,6", "--targets", ",".join(RUN_TARGETS)]
RUN_B = RUN_A + ["--vmax-mm-s", "700"]


def _norm(obj):
    if isinstance(obj, dict):
        return {k: _norm(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_norm(v) for v in obj]
    return obj


def _without(report: dict, *keys: str) -> dict:
    return {k: v for k, v in report.items() if k not in keys}


class Job:
    """A job folder's content: files by relative path (report.json parsed, timings dropped), temporaries."""

    def __init__(self, folder: Path):
        self.files: dict[str, bytes] = {}
        self.temps: list[str] = []
        self.report: dict | None = None
        self.report_error: str | None = None
        for root, dirs, names in os.walk(folder):
            rel = Path(root).relative_to(folder)
            for d in [d for d in dirs if d.startswith(".")]:
                self.temps.append(str(rel / d) + "/")
                dirs.remove(d)
            for n in names:
                if n.startswith("."):
                    self.temps.append(str(rel / n))
                else:
                    self.files[str(rel / n)] = (Path(root) / n).read_bytes()
        # report.html is a view of report.json, written just before it: whole, and with its one run-to-run
        # figure (the compute time) left out, it is compared like the report
        page = self.files.pop("report.html", None)
        self.page: bytes | None = None
        self.page_error: str | None = None
        if page is None:
            self.page_error = "no report.html"
        elif not page.rstrip().endswith(b"</html>") or missing_sections(page.decode("utf-8", "replace")):
            self.page_error = "report.html is not whole"
        else:
            self.page = re.sub(rb'<span class="timing">.*?</span>', b"", page, flags=re.S)
        raw = self.files.pop("report.json", None)
        if raw is None:
            self.report_error = "no report.json"
        else:
            try:
                self.report = _norm(json.loads(raw))
            except ValueError as exc:
                self.report_error = f"report.json is not valid JSON: {exc}"

    def folder(self, target: str) -> dict[str, bytes]:
        pre = str(Path("programs") / target) + "/"
        return {k[len(pre):]: v for k, v in self.files.items() if k.startswith(pre)}

    def others(self) -> dict[str, bytes]:
        return {k: v for k, v in self.files.items() if not k.startswith("programs/")}


def _command(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "paintcam", *args, "-q"]


def _timed(cwd: Path, args: list[str], watch: bool = False) -> tuple[float, tuple[float, float] | None]:
    """Run uninterrupted; returns its duration (s) and, with ``watch``, when it wrote: the first and last
    moment a temporary was seen in the job folder or its programs/ (s from the start; None if none was)."""
    seen: list[float] = []
    done = threading.Event()
    folders = [cwd / "job", cwd / "job" / "programs"]
    t0 = time.perf_counter()

    def poll():
        while not done.is_set():
            for folder in folders:
                try:
                    if any(e.name.startswith(".") for e in os.scandir(folder)):
                        seen.append(time.perf_counter() - t0)
                        break
                except FileNotFoundError:
                    pass
            time.sleep(0.0005)

    watcher = threading.Thread(target=poll)
    if watch:
        watcher.start()
    try:
        proc = subprocess.run(_command(args), check=False, cwd=cwd, capture_output=True, text=True)
    finally:
        done.set()
        if watch:
            watcher.join()
    duration = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    return duration, (seen[0], seen[-1]) if seen else None


class Moments:
    """When to kill: ``n`` moments, half spread over the command's duration, half over its writing, each
    stratified and jittered (seeded). The duration is the median of the uninterrupted runs measured so far
    (it drifts with the machine's load); the writing is where the watched runs saw temporaries, as a
    fraction of their duration."""

    def __init__(self, rng: np.random.Generator, n: int, duration_s: float, writing: tuple[float, float] | None):
        half = n // 2
        picks = [((k + rng.random()) / half, False) for k in range(half)]
        picks += [((k + rng.random()) / (n - half), True) for k in range(n - half)]
        rng.shuffle(picks)
        self.picks = picks
        self.durations = [duration_s]
        first, last = writing if writing is not None else (0.5 * duration_s, duration_s)
        self.window = (max(0.0, first / duration_s - 0.02), min(1.0, last / duration_s + 0.05))

    def add(self, duration_s: float) -> None:
        self.durations.append(duration_s)

    def __iter__(self):
        for u, late in self.picks:
            d = float(np.median(self.durations[-5:]))
            lo, hi = self.window if late else (0.0, 1.0)
            yield d * (lo + u * (hi - lo)), d


def _killed(cwd: Path, args: list[str], at_s: float) -> tuple[bool, int]:
    """Start the command, SIGKILL it (the process, as ``kill -9 PID`` does) ``at_s`` after the start.
    Returns (killed before it ended, processes of its group still alive after the kill)."""
    proc = subprocess.Popen(_command(args), cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        proc.wait(timeout=at_s)
        return False, 0
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # its worker processes (the plan's picture drawer) must not outlive it and write on
    orphans = 0
    deadline = time.monotonic() + 2.0
    while _group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    for pid in _group(proc.pid):
        orphans += 1
        os.kill(pid, signal.SIGKILL)
    return True, orphans


def _group(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group ``pgid`` (Linux /proc; elsewhere none known)."""
    live = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()   # after "pid (comm) ": state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            live.append(int(d.name))
    return live


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    cwd = tmp_path_factory.mktemp("kill")
    g = np.full((50, 70), 235, np.uint8)
    cv2.circle(g, (25, 25), 15, 70, -1)
    cv2.rectangle(g, (45, 8), (62, 42), 150, -1)
    cv2.imwrite(str(cwd / "pic.png"), g)
    return cwd


def _restore(cwd: Path, ref: Path) -> None:
    shutil.rmtree(cwd / "job")
    shutil.copytree(ref, cwd / "job", symlinks=True)


def _check_programs(state: Job, versions: dict[str, Job], where: str, targets=TARGETS) -> dict[str, str]:
    """Every program folder is one version's, whole, and lists what that version's report lists."""
    found = {}
    folders = {k.split("/")[1] for k in state.files if k.startswith("programs/")}
    assert folders == set(targets), f"{where}: program folders {sorted(folders)}"
    for target in targets:
        have = state.folder(target)
        match = [v for v, ref in versions.items() if ref.folder(target) == have]
        assert match, f"{where}: programs/{target} is neither version (files {sorted(have)})"
        ref = versions[match[0]]
        assert sorted(have) == ref.report["programs"][target]["files"], f"{where}: programs/{target} incomplete"
        found[target] = match[0]
    return found


def _no_temporaries(state: Job, where: str) -> None:
    assert not state.temps, f"{where}: temporaries left after an uninterrupted run: {state.temps}"


def test_kill_run(work):
    """``paintcam run`` (plan, post, dry run) killed over a job that run A wrote, while it writes B."""
    rng = np.random.default_rng(SEED)
    cwd = work
    _timed(cwd, ["run", "pic.png", "-o", "job", *RUN_A])
    ref_a = cwd / "ref_a"
    shutil.copytree(cwd / "job", ref_a)
    duration, writing = _timed(cwd, ["run", "pic.png", "-o", "job", *RUN_B], watch=True)
    ref_b = cwd / "ref_b"
    shutil.copytree(cwd / "job", ref_b)
    a, b = Job(ref_a), Job(ref_b)
    assert a.report != b.report and a.files.keys() == b.files.keys()
    assert all(a.folder(t) != b.folder(t) for t in RUN_TARGETS) and a.files["plan.npz"] != b.files["plan.npz"]
    # report.json as each stage of run B leaves it: plan, post, dry run
    b_final = b.report
    b_post = _without(b_final, "verify")
    b_plan = _without(b_final, "verify", "programs")
    reports = {"A": a.report, "B plan": b_plan, "B post": b_post, "B": b_final}
    tally = {"killed": 0, "mixed": 0, "report B": 0, "leftovers": 0, "orphans": 0}
    moments = Moments(rng, RUN_TRIALS, duration, writing)
    for k, (at, expected) in enumerate(moments):
        where = f"run trial {k} (kill at {at:.2f} s of {expected:.2f} s)"
        _restore(cwd, ref_a)
        killed, orphans = _killed(cwd, ["run", "pic.png", "-o", "job", *RUN_B], at)
        tally["killed"] += killed
        tally["orphans"] += orphans
        s = Job(cwd / "job")
        assert s.report_error is None, f"{where}: {s.report_error}"
        assert s.page_error is None, f"{where}: {s.page_error}"
        stage = [name for name, r in reports.items() if r == s.report]
        assert stage, f"{where}: report.json is no stage's of A or B"
        for rel, data in s.others().items():
            assert data in (a.files.get(rel), b.files.get(rel)), f"{where}: {rel} is neither version"
        assert s.others().keys() == a.others().keys(), f"{where}: files missing"
        programs = _check_programs(s, {"A": a, "B": b}, where, RUN_TARGETS)
        # report.json last: what the new report lists is new
        if stage[0] != "A":
            tally["report B"] += 1
            for rel in s.report["files"]:
                assert rel in ("report.json", "report.html") or s.files[rel] == b.files[rel], \
                    f"{where}: {rel} older than report"
            for target in s.report.get("programs", {}):
                assert programs[target] == "B", f"{where}: programs/{target} older than report.json"
            for entry in s.report.get("verify", {}).values():
                assert s.files[entry["picture"]] == b.files[entry["picture"]], f"{where}: {entry['picture']}"
        changed = [rel for rel in s.files if a.files[rel] != b.files[rel]]
        tally["mixed"] += len({s.files[rel] == b.files[rel] for rel in changed}) > 1
        tally["leftovers"] += bool(s.temps)
        # the next run, uninterrupted: as if nothing had happened
        moments.add(_timed(cwd, ["run", "pic.png", "-o", "job", *RUN_B])[0])
        s = Job(cwd / "job")
        _no_temporaries(s, where)
        assert s.files == b.files and s.report == b.report and s.page == b.page, \
            f"{where}: the next run differs from run B"
    print(f"\nrun kills: {RUN_TRIALS} trials over {duration:.2f} s (writing {writing}): {tally}")
    assert tally["orphans"] == 0, "worker processes outlived the killed run"


def test_kill_post(work):
    """``paintcam post`` killed while it rewrites every target's programs under another name."""
    rng = np.random.default_rng(SEED + 1)
    cwd = work
    job = cwd / "job"
    if not (job / "report.json").is_file():
        _timed(cwd, ["run", "pic.png", "-o", "job", *RUN_A])
    base = Job(job)
    post = {"P": ["post", "job"], "Q": ["post", "job", "--name", "other"]}
    refs = {}
    for v in ("Q", "P"):
        duration, writing = _timed(cwd, post[v], watch=True)
        refs[v] = Job(job)
        assert refs[v].others() == base.others()
    assert all(refs["P"].folder(t).keys() != refs["Q"].folder(t).keys() for t in TARGETS)
    tally = {"killed": 0, "mixed": 0, "report new": 0, "leftovers": 0, "orphans": 0}
    state = "P"
    moments = Moments(rng, TRIALS, duration, writing)
    for k, (at, expected) in enumerate(moments):
        new = "Q" if state == "P" else "P"
        where = f"post trial {k} ({state} -> {new}, kill at {at:.2f} s of {expected:.2f} s)"
        killed, orphans = _killed(cwd, post[new], at)
        tally["killed"] += killed
        tally["orphans"] += orphans
        s = Job(job)
        assert s.report_error is None, f"{where}: {s.report_error}"
        assert s.page_error is None, f"{where}: {s.page_error}"
        assert s.others() == base.others(), f"{where}: a file outside programs/ changed"
        rep = [v for v in (state, new) if refs[v].report == s.report]
        assert rep, f"{where}: report.json is neither version"
        assert s.page in (refs[state].page, refs[new].page), f"{where}: report.html is neither version"
        if rep[0] == new:
            assert s.page == refs[new].page, f"{where}: report.json new, report.html old"
        programs = _check_programs(s, refs, where)
        if rep[0] == new:
            tally["report new"] += 1
            assert set(programs.values()) == {new}, f"{where}: report.json new, programs {programs}"
        tally["mixed"] += len(set(programs.values())) > 1
        tally["leftovers"] += bool(s.temps)
        # the next post, uninterrupted
        moments.add(_timed(cwd, post[new])[0])
        s = Job(job)
        _no_temporaries(s, where)
        assert s.files == refs[new].files and s.report == refs[new].report and s.page == refs[new].page, \
            f"{where}: the next post differs"
        state = new
    print(f"\npost kills: {TRIALS} trials over {duration:.2f} s (writing {writing}): {tally}")
    assert tally["orphans"] == 0


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], check=True, capture_output=True,
                          text=True)
    return int(proc.stdout)


def test_the_next_write_sweeps_what_a_killed_writer_left(tmp_path):
    from paintcam.base import files

    dead, programs = _dead_pid(), tmp_path / "programs"
    files.write_folder(programs / "gcode", {"job.ngc": b"old\n"})
    left = [programs / f".gcode.{dead}.0123abcd.tmp", programs / f".kuka_krl.{dead}.89abcdef.tmp"]
    left[0].mkdir()
    (left[0] / "job.ngc").write_bytes(b"half")
    left[1].write_bytes(b"half")
    live = programs / f".gcode.{os.getpid()}.00000000.tmp"   # a writer at work: kept
    live.mkdir()
    # killed between its two renames (where the folders cannot be swapped in one): the old one is put back
    (programs / "gcode").rename(programs / f".gcode.{dead}.deadbeef.old")
    assert sorted(p.name for p in files.sweep_temporaries(programs)) == sorted(
        [left[0].name, left[1].name, f".gcode.{dead}.deadbeef.old"])
    assert sorted(p.name for p in programs.iterdir()) == [live.name, "gcode"]
    assert (programs / "gcode" / "job.ngc").read_bytes() == b"old\n"
    live.rmdir()
    (tmp_path / f".report.json.{dead}.0badf00d.tmp").write_bytes(b"{")
    files.write_json(tmp_path / "report.json", {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["programs", "report.json"]


def test_a_folder_is_swapped_in_one_rename_and_without_it_too(tmp_path, monkeypatch):
    from paintcam.base import files

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_bytes(b"a")
    if sys.platform.startswith("linux"):
        assert files._exchange(a, b) and (b / "x").read_bytes() == b"a" and not (a / "x").exists()
    for exchange in (True, False):
        if not exchange:
            monkeypatch.setattr(files, "_exchange", lambda new, folder: False)
        files.write_folder(tmp_path / "p", {"1.ngc": b"old"})
        files.write_folder(tmp_path / "p", {"2.ngc": b"new"})
        assert [f.name for f in (tmp_path / "p").iterdir()] == ["2.ngc"]
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "p"]
