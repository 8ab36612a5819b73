"""A wall in stations from the command line: paintcam plan/run --station-width-mm on a 120 x 40 mm picture in
three 50 mm stations overlapping by 15 mm, against the same picture in one piece; programs and dry runs
per station; one clear line for each bad option; nothing written when a station fails."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.cli import main
from paintcam.job.planfile import read_plan
from paintcam.job.wall import seam_figures
from paintcam.plan.planner import simulate
from paintcam.plan.stations import split_stations

WALL = ["--strokes-mm", "16,6", "--station-width-mm", "50", "--station-overlap-mm", "15"]


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def picture(tmp_path_factory) -> Path:
    # soft waves over the whole wall (they cross every seam) and a hard disc inside the middle station
    yy, xx = np.mgrid[0:40, 0:120]
    g = (255 * (1 - (0.35 + 0.25 * np.sin(xx / 9.0) * np.cos(yy / 7.0)))).astype(np.uint8)
    cv2.circle(g, (60, 20), 9, 70, -1)
    f = tmp_path_factory.mktemp("pic") / "pic.png"
    cv2.imwrite(str(f), g)
    return f


@pytest.fixture(scope="module")
def one(picture) -> Path:
    out = picture.parent / "one"
    assert main(["plan", str(picture), "-o", str(out), "--strokes-mm", "16,6", "-q", "--no-motion"]) == 0
    return out


@pytest.fixture(scope="module")
def wall(picture) -> Path:
    out = picture.parent / "wall"
    assert main(["run", str(picture), "-o", str(out), *WALL, "--targets", "gcode", "-q"]) == 0
    return out


def _report(job: Path) -> dict:
    return json.loads((job / "report.json").read_text())


def _intensity(png: Path) -> np.ndarray:
    return np.flipud(cv2.imread(str(png), cv2.IMREAD_UNCHANGED)).astype(np.float32) / 65535.0


def test_the_wall_folder_lists_the_stations_and_each_is_a_job(wall):
    report = _report(wall)
    strips = split_stations(120.0, 50.0, 15.0)
    assert len(strips) == 3 == len(report["stations"])
    assert report["canvas"]["width_mm"] == 120.0 and report["canvas"]["height_mm"] == 40.0
    assert report["station_width_mm"] == 50.0 and report["station_overlap_mm"] == 15.0
    for k, ((a, b), st) in enumerate(zip(strips, report["stations"]), start=1):
        assert st["index"] == k and st["folder"] == f"stations/{k:02d}"
        assert (st["x0_mm"], st["x1_mm"]) == pytest.approx((a, b))   # 0-50, 35-85, 70-120
        sub = wall / st["folder"]
        assert {"plan.npz", "motion.npz", "report.json", "target.png", "preview.png", "executed.png",
                "layers.png", "speed_profile.png"} <= {f.name for f in sub.iterdir()}
        rep = _report(sub)
        # the station's own frame: its canvas is its strip, x from the strip's left edge
        assert rep["canvas"]["width_mm"] == pytest.approx(b - a) and rep["station"]["x0_mm"] == pytest.approx(a)
        plan = read_plan(sub / "plan.npz")
        xy = np.concatenate([la.paths.xy for la in plan.layers if len(la.paths)])
        assert xy[:, 0].min() >= 0 and xy[:, 0].max() <= b - a
        assert st["paint_time_s"] == pytest.approx(rep["paint_time_s"])
        assert rep["execution"]["time_s"] == pytest.approx(st["execution_time_s"])
    assert report["paint_time_s"] == pytest.approx(sum(s["paint_time_s"] for s in report["stations"]))
    assert report["seams"]["bands_mm"] == [[35.0, 50.0], [70.0, 85.0]]
    assert {"report.json", "target.png", "preview.png", "stations.png", "stations/"} <= set(report["files"])
    for name in ("target.png", "preview.png", "stations.png"):
        assert (wall / name).is_file()
    assert cv2.imread(str(wall / "preview.png"), cv2.IMREAD_UNCHANGED).shape == (40, 120)
    assert not list(wall.rglob("*.tmp")) and not list(wall.glob(".stations*"))


def test_the_stitched_wall_is_as_good_as_one_piece_and_the_seams_do_not_show(wall, one):
    report, whole = _report(wall), _report(one)
    # measured: RMSE 0.0433 stitched, 0.0439 in one piece
    assert report["quality"]["rmse"] <= 1.1 * whole["quality"]["rmse"]
    seams = report["seams"]
    target = _intensity(one / "target.png")
    assert np.allclose(_intensity(wall / "target.png"), target)
    one_piece = seam_figures(target, simulate(read_plan(one / "plan.npz"))[-1], 1.0,
                             [tuple(b) for b in seams["bands_mm"]])
    # measured: 0.0206 in the overlaps (0.0228 when speed mode was timed by points without ramps); the one
    # piece 0.0176 in the same bands (0.0240 then): the one piece gained more there than the stitched wall
    assert seams["rmse_in_seams"] <= 1.1 * seams["rmse_elsewhere"]
    assert seams["rmse_in_seams"] <= 1.25 * one_piece["rmse_in_seams"]


def test_run_writes_and_dry_runs_every_station(wall):
    from checkers import run_rs274

    report = _report(wall)
    for st in report["stations"]:
        sub = wall / st["folder"]
        label = st["folder"][-2:]
        main_file = sub / "programs" / "gcode" / f"wall_{label}.ngc"
        assert main_file.is_file()
        assert st["programs"]["gcode"] == f"{st['folder']}/programs/gcode/wall_{label}.ngc"
        v = _report(sub)["verify"]["gcode"]
        assert v["passed"], (label, v["problems"])
        assert st["verify"]["gcode"]["passed"]
        assert "PROGRAM_END()" in run_rs274(main_file, subroutine_dir=main_file.parent).stdout


def test_post_and_verify_on_the_wall_folder(wall, tmp_path, capsys):
    j = tmp_path / "w"
    shutil.copytree(wall, j)
    code, _, err = run(capsys, "post", j, "--target", "ur_script", "-q")
    # advisories only (short moves for the UR's 8 ms servo cycle), one line per station, no error
    assert code == 0 and all(line.startswith("paintcam: warning: station 0") for line in err.splitlines())
    for k in (1, 2, 3):
        assert (j / "stations" / f"{k:02d}" / "programs" / "ur_script" / f"w_{k:02d}.script").is_file()
    assert set(_report(j)["stations"][0]["programs"]) == {"gcode", "ur_script"}
    code, _, err = run(capsys, "verify", j / "stations/01/programs/gcode/wall_01.ngc", "--job", j, "-q")
    assert code == 2 and err.count("\n") == 1
    assert f"a wall in 3 station(s); verify a station's programs against that station's job, e.g. --job {j}/stations/01" in err


def test_replanning_replaces_the_stations_whole(wall, picture, tmp_path):
    j = tmp_path / "w"
    shutil.copytree(wall, j)
    args = ["--strokes-mm", "16,6", "--station-width-mm", "70", "--station-overlap-mm", "15", "--no-motion", "-q"]
    assert main(["plan", str(picture), "-o", str(j), *args]) == 0
    assert len(_report(j)["stations"]) == len(split_stations(120.0, 70.0, 15.0)) == 2
    assert sorted(p.name for p in (j / "stations").iterdir()) == ["01", "02"]   # no stale 03, no old programs
    assert not list(j.glob(".*"))


def test_nothing_is_written_when_a_station_fails(picture, tmp_path, monkeypatch, capsys):
    import paintcam.job.wall
    from paintcam.base.errors import InputError

    real, calls = paintcam.job.wall.finish_job, []

    def fails_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise InputError("station 3 failed on purpose")
        return real(*args, **kwargs)

    monkeypatch.setattr(paintcam.job.wall, "finish_job", fails_third)
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", picture, "-o", out, *WALL, "--no-motion", "-q")
    assert code == 2 and "station 3 failed on purpose" in err
    assert len(calls) == 3 and not out.exists()


BAD = [
    (["--station-width-mm", "nan"], "--station-width-mm must be a positive finite number, not nan"),
    (["--station-width-mm", "-50"], "--station-width-mm must be a positive finite number, not -50"),
    (["--station-width-mm", "0"], "--station-width-mm must be a positive finite number"),
    (["--station-width-mm", "50", "--station-overlap-mm", "nan"], "--station-overlap-mm must be a finite number >= 0"),
    (["--station-width-mm", "50", "--station-overlap-mm", "-1"], "--station-overlap-mm must be a finite number >= 0"),
    (["--station-width-mm", "50", "--station-overlap-mm", "50"],
     "--station-overlap-mm (50 mm) must be less than --station-width-mm (50 mm)"),
    (["--station-width-mm", "200"], "--station-overlap-mm (300 mm) must be less than --station-width-mm (200 mm)"),
    (["--station-width-mm", "12", "--station-overlap-mm", "4"],
     "--station-width-mm (12 mm) must be at least the largest stroke diameter (16 mm)"),
    (["--station-overlap-mm", "15"], "'--station-overlap-mm': needs --station-width-mm"),
    (["--station-width-mm", "500", "--strokes-mm", "auto"], "--strokes-mm auto does not plan stations"),
]


@pytest.mark.parametrize("command", ["plan", "run"])
@pytest.mark.parametrize("extra, words", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_station_options_give_one_line_and_exit_2(picture, tmp_path, capsys, command, extra, words):
    out = tmp_path / "job"
    strokes = [] if "--strokes-mm" in extra else ["--strokes-mm", "16,6"]
    code, _, err = run(capsys, command, picture, "-o", out, *strokes, *extra)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paintcam: error: ") and words in lines[0], err
    assert not out.exists()


def test_the_closed_loop_refuses_a_wall_in_stations_naming_a_stations_job(wall, tmp_path, capsys):
    photo = tmp_path / "wall.png"
    cv2.imwrite(str(photo), np.full((300, 400), 200, np.uint8))
    for args in (["markers", wall, "-o", tmp_path / "m"], ["measure", photo, "--job", wall, "-o", tmp_path / "x.npz"],
                 ["touchup", wall, "--photo", photo, "-o", tmp_path / "t", "-q"]):
        code, _, err = run(capsys, *args)
        assert code == 2 and "a wall in 3 station(s)" in err and "stations/01" in err, err
        assert err.strip().count("\n") == 0
    assert not (tmp_path / "m").exists() and not (tmp_path / "x.npz").exists()
