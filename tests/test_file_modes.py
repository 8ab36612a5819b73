"""File modes follow the umask (issue 17): a job folder is shared with the people who transfer programs to
the controller, so every file is 0666 and every folder 0777 less the umask, as open() and mkdir() make
them (not mkstemp's 0600 nor mkdtemp's 0700)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.base import files

UMASKS = (0o022, 0o077)


def _modes(folder: Path) -> tuple[dict[str, int], dict[str, int]]:
    """Permission bits of every file and every folder under ``folder`` (and of ``folder``), by relative path."""
    fs, ds = {}, {".": stat.S_IMODE(folder.stat().st_mode)}
    for root, dirs, names in os.walk(folder):
        for d in dirs:
            ds[str(Path(root, d).relative_to(folder))] = stat.S_IMODE(Path(root, d).stat().st_mode)
        for n in names:
            fs[str(Path(root, n).relative_to(folder))] = stat.S_IMODE(Path(root, n).stat().st_mode)
    return fs, ds


@pytest.fixture
def umask():
    """Set the process's umask for one test; restored after."""
    saved = os.umask(0o022)
    os.umask(saved)
    yield lambda m: os.umask(m)
    os.umask(saved)


@pytest.mark.parametrize("mask", UMASKS)
def test_writers_follow_the_umask(tmp_path, umask, mask):
    umask(mask)
    files.atomic_write_bytes(tmp_path / "job" / "report.json", b"{}\n")
    files.write_png(tmp_path / "job" / "target.png", np.zeros((4, 4), np.uint16))
    files.write_npz(tmp_path / "job" / "plan.npz", {"a": np.arange(3)})
    files.write_folder(tmp_path / "job" / "programs" / "gcode", {"job.ngc": b"%\nM2\n%\n"})
    # replaced: the new folder's mode, not the old one's
    files.write_folder(tmp_path / "job" / "programs" / "gcode", {"job.ngc": b"%\nM30\n%\n"})
    tmp = files.temp_folder_for(tmp_path / "job" / "stations")
    files.write_json(tmp / "01" / "report.json", {"a": 1})
    files.replace_folder(tmp, tmp_path / "job" / "stations")
    fs, ds = _modes(tmp_path / "job")
    assert set(fs) == {"report.json", "target.png", "plan.npz", "programs/gcode/job.ngc", "stations/01/report.json"}
    assert fs == dict.fromkeys(fs, 0o666 & ~mask)
    assert ds == dict.fromkeys(ds, 0o777 & ~mask)


def test_umask_is_not_changed(tmp_path, umask):
    umask(0o027)
    files.write_folder(tmp_path / "p", {"a.mod": b"MODULE a\nENDMODULE\n"})
    files.write_json(tmp_path / "r.json", {})
    assert os.umask(0o027) == 0o027


@pytest.fixture(scope="module")
def picture(tmp_path_factory) -> Path:
    f = tmp_path_factory.mktemp("modes") / "pic.png"
    g = np.full((40, 60), 235, np.uint8)
    cv2.circle(g, (20, 20), 12, 70, -1)
    cv2.imwrite(str(f), g)
    return f


@pytest.mark.parametrize("mask", UMASKS)
def test_a_run_job_and_its_programs_follow_the_umask(tmp_path, picture, mask):
    """``paintcam run`` (plan, post, dry run) and ``paintcam post`` again under ``umask``, in a subprocess."""
    job = tmp_path / "job"
    code = ("import os, sys\nos.umask(int(sys.argv[1], 8))\nfrom paintcam.cli import main\n"
            "raise SystemExit(main(sys.argv[2:]))")

    def paintcam(*args: str) -> None:
        subprocess.run([sys.executable, "-c", code, f"{mask:o}", *args], check=True, capture_output=True)

    paintcam("run", str(picture), "-o", str(job), "--width-mm", "30", "--strokes-mm", "12,6", "-q",
             "--targets", "gcode,kuka_krl")
    paintcam("post", str(job), "--target", "gcode,kuka_krl", "--name", "again", "-q")
    fs, ds = _modes(job)
    assert {"report.json", "plan.npz", "motion.npz", "target.png", "preview.png", "programs/gcode/again.ngc",
            "programs/kuka_krl/again.src", "programs/kuka_krl/again.dat"} <= set(fs)
    assert fs == dict.fromkeys(fs, 0o666 & ~mask)
    assert set(ds) == {".", "programs", "programs/gcode", "programs/kuka_krl"}
    assert ds == dict.fromkeys(ds, 0o777 & ~mask)


@pytest.mark.parametrize("mask", UMASKS)
def test_a_calibration_folder_follows_the_umask(tmp_path, umask, mask):
    """``paintcam calibrate`` on the shipped demo campaign: its folder (a profile for the painters to share)
    is 0777 and its files 0666, less the umask, when written and when written again over the old one."""
    import shutil

    from paintcam.cli import main

    campaign = Path(__file__).resolve().parents[1] / "calibration" / "demo"
    for f in campaign.iterdir():
        if f.suffix in (".png", ".avi", ".toml"):
            shutil.copy(f, tmp_path / f.name)
    umask(mask)
    for _ in range(2):
        assert main(["calibrate", str(tmp_path / "manifest.toml"), "-o", str(tmp_path / "fit"), "-q"]) == 0
    fs, ds = _modes(tmp_path / "fit")
    assert {"profile.toml", "report.json", "profiles.png", "cone.png"} <= set(fs)
    assert fs == dict.fromkeys(fs, 0o666 & ~mask)
    assert ds == {".": 0o777 & ~mask}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no temporaries left beside it
