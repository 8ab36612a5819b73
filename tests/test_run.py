"""paintcam run, post and verify end to end on a small picture: programs for every target, read back and
simulated within RMSE 0.002 of the executed motion, and one clear line for each mistake."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.cli import main
from paintcam.post.postprocessor import known_targets

TARGETS = [t for t in ("gcode", "abb_rapid", "kuka_krl", "ur_script") if t in known_targets()]


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("run")
    g = np.full((50, 70), 235, np.uint8)
    cv2.circle(g, (25, 25), 15, 70, -1)
    cv2.rectangle(g, (45, 8), (62, 42), 150, -1)
    pic = tmp / "pic.png"
    cv2.imwrite(str(pic), g)
    out = tmp / "job"
    code = main(["run", str(pic), "-o", str(out), "--strokes-mm", "16,6", "-q", "--targets", ",".join(TARGETS)])
    assert code == 0
    return out


def test_run_writes_and_verifies_every_target(job):
    report = json.loads((job / "report.json").read_text())
    assert set(report["programs"]) == set(TARGETS) == set(report["verify"])
    for target in TARGETS:
        p, v = report["programs"][target], report["verify"][target]
        files = sorted((job / "programs" / target).iterdir())
        assert [f.name for f in files] == p["files"] == sorted(p["files"]) and p["main"] in p["files"]
        assert v["passed"], (target, v["problems"])
        assert v["rmse_vs_executed"] <= v["bounds"]["rmse_vs_executed"] == 0.005, target
        # the ideal controller's figures stand beside (the program is made for the modelled one)
        assert v["ideal"]["rmse_vs_executed"] > 0 and v["controller"]["model"] != "ideal", target
        assert abs(v["time_s"] - report["execution"]["time_s"]) <= 0.01 * report["execution"]["time_s"], target
        # the program paints the picture as well as the plan does
        assert abs(v["rmse_vs_target"] - report["quality"]["rmse"]) < 0.01, target
        assert (job / v["picture"]).is_file()


def test_rs274_accepts_the_job_gcode(job):
    from checkers import run_rs274

    main_file = job / "programs" / "gcode" / "job.ngc"
    out = run_rs274(main_file, subroutine_dir=main_file.parent)
    assert "PROGRAM_END()" in out.stdout


def test_verify_catches_a_tampered_program(job, tmp_path, capsys):
    text = (job / "programs" / "gcode" / "job.ngc").read_text()
    # double every feed rate: the program now paints half the ink
    bad = re.sub(r"F([0-9.]+)", lambda m: f"F{2 * float(m.group(1)):.1f}", text)
    f = tmp_path / "tampered.ngc"
    f.write_text(bad)
    code, _, err = run(capsys, "verify", f, "--job", job, "-q")
    assert code == 1
    assert "verify failed: ngc: paints the executed motion's canvas only within RMSE" in err
    code, _, err = run(capsys, "verify", job / "programs" / "gcode" / "job.ngc", "--job", job, "-q")
    assert code == 0 and err == ""


@pytest.mark.parametrize("args, message", [
    (["post", "{tmp}/nothere"], "job '{tmp}/nothere': no such folder"),
    (["post", "{tmp}"], "no report.json; not a job folder"),
    (["post", "{job}", "--target", "fanuc"], "--target 'fanuc': unknown; known targets: "),
    (["verify", "{tmp}/x.ngc", "--job", "{job}"], "program '{tmp}/x.ngc': no such file"),
    (["verify", "{tmp}/garbage.ngc", "--job", "{job}"], "garbage.ngc:1: not G-code paintcam emits"),
    (["verify", "{tmp}/prog.txt", "--job", "{job}"], "cannot tell its language from the extension '.txt'"),
])
def test_mistakes_give_one_line(job, tmp_path, capsys, args, message):
    (tmp_path / "garbage.ngc").write_text("hello robot\n")
    (tmp_path / "prog.txt").write_text("G1 X1\n")
    fill = {"tmp": str(tmp_path), "job": str(job)}
    code, _, err = run(capsys, *[a.format(**fill) for a in args], "-q")
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("paintcam: error: ")
    assert message.format(**fill) in err


def test_post_refuses_a_job_planned_without_motion(tmp_path, capsys):
    g = np.full((30, 30), 240, np.uint8)
    cv2.circle(g, (15, 15), 8, 80, -1)
    pic = tmp_path / "p.png"
    cv2.imwrite(str(pic), g)
    assert main(["plan", str(pic), "-o", str(tmp_path / "j"), "--strokes-mm", "6", "--no-motion", "-q"]) == 0
    code, _, err = run(capsys, "post", tmp_path / "j", "-q")
    assert code == 2 and "planned without the motion stage (--no-motion)" in err


def test_post_writes_nothing_when_a_preflight_check_fails(job, tmp_path, capsys):
    user = tmp_path / "user" / "gcode"
    user.mkdir(parents=True)
    (user / "profile.toml").write_text('extends = "gcode"\n[limits]\nmax_speed_mm_s = 5.0\n')
    before = (job / "programs" / "gcode" / "job.ngc").read_text()
    code, _, err = run(capsys, "post", job, "--target", "gcode", "--post-dir", tmp_path / "user", "-q")
    assert code == 2
    assert "pre-flight check failed: controller speed at move" in err and "nothing was written" in err
    assert (job / "programs" / "gcode" / "job.ngc").read_text() == before


def test_post_stops_at_unreachable_points_unless_accepted(job, tmp_path, capsys):
    import shutil

    j = tmp_path / "job"
    shutil.copytree(job, j)
    report = json.loads((j / "report.json").read_text())
    report["cell"]["counts"]["unreachable"] = 2
    report["cell"]["counts"]["singularity"] = 5
    report["cell"]["findings"] = [{"kind": "unreachable", "layer": 2, "path": 7, "point": 31,
                                   "xyz_mm": [12.5, 30.0, 20.0], "detail": "IK error 4 mm"}]
    (j / "report.json").write_text(json.dumps(report))
    code, _, err = run(capsys, "post", j, "--target", "gcode", "-q")
    assert code == 2
    assert "the cell check found 2 unreachable point(s); the first: layer 2 path 7 point 31 at (12.5, 30.0, 20.0) mm" in err
    assert "--accept-findings" in err
    code, _, err = run(capsys, "post", j, "--target", "gcode", "--accept-findings", "-q")
    assert code == 0
    assert "warning: 5 point(s) with finding 'singularity'" in err
    assert "warning: written despite 2 point(s) with finding 'unreachable'" in err


def test_old_per_move_speeds_fail_the_modelled_dry_run(job, tmp_path, monkeypatch, capsys):
    """Programs with the plan's mean speed per move, not fitted to the controller: the ideal dry run
    passes them as it used to, the controller model does not (where the fitted ones pass, above)."""
    import shutil

    import paintcam.post

    old = tmp_path / "job"
    shutil.copytree(job, old)
    monkeypatch.setattr(paintcam.post, "fit_to_controller", lambda program, *a, **k: (program, {}))
    code, _, err = run(capsys, "post", old, "--target", "kuka_krl", "-q")
    assert code == 0, err
    main_file = old / "programs" / "kuka_krl" / "job.src"
    code, _, err = run(capsys, "verify", main_file, "--job", old, "-q")
    assert code != 0 and "kuka_krl" in err and "on its controller model" in err
    v = json.loads((old / "report.json").read_text())["verify"]["kuka_krl"]
    assert v["ideal"]["rmse_vs_executed"] <= 0.002 and abs(v["ideal"]["time_vs_executed"]) <= 0.01
    assert v["rmse_vs_executed"] > 0.005 or abs(v["time_vs_executed"]) > 0.02
    assert v["controller"]["stops"]["short_move"] > 0
    fitted = json.loads((job / "report.json").read_text())["verify"]["kuka_krl"]
    assert fitted["passed"] and fitted["controller"]["stops"]["short_move"] == 0
