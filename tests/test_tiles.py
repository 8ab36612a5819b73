"""Planning by tiles on a Dask cluster (paintcam.plan.tiles, --tile-px): the tile grid and its colours, a tile's
problem as an exact block of the whole canvas's objective, tiled against monolithic, a worker killed in the
middle of a run, a tile that fails, and the command line's errors. One local cluster of two process workers
is shared by the run (conftest's dask_client)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.base import InputError, ResourceError
from paintcam.cli import main
from paintcam.motion import MotionSettings, execute
from paintcam.plan import (PlanSettings, TileGrid, load_profile, make_target, plan, plan_tiled, quality, simulate,
                           stitch)
from paintcam.plan.canvas import deposit
from paintcam.plan.spray import stroke_kernel
from paintcam.plan.tiles import halo_px

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "cameraman.png"


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def small_target():
    gray = cv2.imread(str(SAMPLE), cv2.IMREAD_GRAYSCALE)
    return make_target(gray.astype(np.float64) / 255.0, 240.0, 1.0)


@pytest.fixture(scope="module")
def monolithic(small_target):
    # the problem the tiles solve: timed by segments (the default), within the default gantry's acceleration
    p = plan(small_target, load_profile("paper-2015"), PlanSettings(speed_accel_mm_s2=5000.0))
    return p, quality(simulate(p)[-1], small_target.intensity)


def test_every_pixel_and_point_has_one_tile_and_one_colour_shares_no_pixel():
    g = TileGrid(500, 700, 200, 40)
    assert (g.rows, g.cols) == (3, 4)
    cover = np.zeros((500, 700), int)
    for i, j in g.indices():
        y0, y1, x0, x1 = g.core(i, j)
        cover[y0:y1, x0:x1] += 1
    assert (cover == 1).all()
    uv = np.array([[0.0, 0.0], [199.9, 0.0], [200.0, 0.0], [699.0, 499.0], [650.2, 250.0]])
    assert g.owner(uv).tolist() == [0, 0, 1, 11, 7]
    # tiles of one colour: what their points reach (core + halo) never overlaps
    for colour in range(4):
        reach = np.zeros((500, 700), int)
        for i, j in g.indices():
            if g.colour(i, j) == colour:
                y0, y1, x0, x1 = g.ext(i, j)
                reach[y0:y1, x0:x1] += 1
        assert reach.max() == 1
    # the seams: within a halo of a border shared with another tile; the canvas's own edge is no seam
    assert g.seam_mask(0, 0).sum() == 200 * 200 - 160 * 160
    assert g.seam_mask(1, 1).sum() == 200 * 200 - 120 * 120


def test_the_halo_holds_the_largest_strokes_reach_and_a_line_spacing():
    profile = load_profile("paper-2015")
    strokes = [profile.stroke_for_diameter(d) for d in (81.0, 27.0, 9.0)]
    h = halo_px(strokes, [0.75, 0.75, 1.5], 1.0)
    big = strokes[0]
    assert h == int(np.ceil(big.radius_mm + 0.75 * big.sigma_mm)) + 2 == 58
    assert h >= stroke_kernel(big, 1.0).shape[0] // 2 + 2


def test_a_tiles_problem_is_an_exact_block_of_the_whole_objective(rng):
    """Changing one tile's dwells changes the whole canvas's misfit exactly as much as the tile's own problem
    (over its core and halo, the other tiles' paint held fixed) says."""
    profile = load_profile("paper-2015")
    stroke = profile.stroke_for_diameter(27.0)
    kernel = stroke_kernel(stroke, 1.0)
    shape = (180, 240)
    g = TileGrid(*shape, 80, halo_px([stroke], [0.75], 1.0))
    target = rng.uniform(0.0, 0.6, shape)
    uv = np.column_stack([rng.uniform(0, 239, 900), rng.uniform(0, 179, 900)])
    t0 = rng.uniform(0.0, 0.05, 900)
    own = g.owner(uv) == 1 * g.cols + 1          # tile (1, 1)
    t1 = t0.copy()
    t1[own] = rng.uniform(0.0, 0.2, own.sum())

    def misfit(canvas, tgt):
        r = canvas - tgt
        return 0.5 * float((np.where(r > 0, 80.0, 1.0) * r * r).sum())

    whole = [misfit(deposit(uv, t, kernel, shape), target) for t in (t0, t1)]
    y0, y1, x0, x1 = g.ext(1, 1)
    fixed = deposit(uv[~own], t0[~own], kernel, shape)[y0:y1, x0:x1]
    local = uv[own] - [x0, y0]
    part = [misfit(deposit(local, t[own], kernel, (y1 - y0, x1 - x0)) + fixed, target[y0:y1, x0:x1])
            for t in (t0, t1)]
    assert abs((whole[1] - whole[0]) - (part[1] - part[0])) <= 1e-6 * abs(whole[1] - whole[0])
    assert abs(whole[1] - whole[0]) > 1.0


def test_tiled_plan_matches_the_monolithic_one(small_target, monolithic, dask_client, tmp_path):
    """The worst case for seams: a 240 mm canvas in four 120 px tiles, whose halos (58 px) cover most of it."""
    mono, q_mono = monolithic
    tiled, record = plan_tiled(small_target, load_profile("paper-2015"), PlanSettings(speed_accel_mm_s2=5000.0),
                               120, dask_client, tmp_path / "tiles", sweeps=3, tol=0.0)
    q = quality(simulate(tiled)[-1], small_target.intensity)
    assert (record.grid.rows, record.grid.cols) == (2, 2)
    assert q.rmse <= 1.05 * q_mono.rmse
    assert abs(tiled.paint_time_s / mono.paint_time_s - 1) <= 0.10
    objectives = [s["objective"] for s in record.sweeps]
    assert len(objectives) == 3 and objectives[0] > objectives[1] > objectives[2]
    # the tiles' own evaluation of the canvas is the plan's
    assert record.sweeps[-1]["rmse"] == pytest.approx(q.rmse, rel=1e-4)
    # sweeps 1 and 3 on the grid, sweep 2 on the grid shifted by half a tile (3 x 3 tiles)
    assert [s["grid_shift_px"] for s in record.sweeps] == [0, 60, 0]
    assert len(record.tasks) == 4 + 9 + 4
    assert all(t["seconds"] > 0 and t["peak_rss_bytes"] > 0 for t in record.tasks)
    # timed by segments within the ramps, as in one piece: the motion runs the tiled plan within the job's
    # jerk-replan trigger (0.005) and about as closely as the monolithic one (measured 0.0043 against 0.0039
    # since the free solve runs twice its iterations, 0.0049 against 0.0054 before; the same tiles timed by
    # points: 0.0121, 1.27 x its paint)
    assert record.as_dict()["speed_timing"].startswith("segments")
    assert all(la.segment_s is not None for la in tiled.layers if len(la.paths))
    runs = {name: execute(p, MotionSettings(loop_iterations=2)).figures for name, p in (("mono", mono), ("tiled", tiled))}
    assert runs["tiled"]["rmse_vs_plan"] <= min(0.005, 1.2 * runs["mono"]["rmse_vs_plan"])
    assert runs["tiled"]["time_s"] / tiled.paint_time_s <= 1.05 * runs["mono"]["time_s"] / mono.paint_time_s


def _worker_pids(client) -> dict[str, int]:
    return client.run(os.getpid)


def test_a_worker_killed_in_the_middle_of_a_run_leaves_the_plan_whole(small_target, dask_client, tmp_path):
    settings = PlanSettings()
    profile = load_profile("paper-2015")
    reference, _ = plan_tiled(small_target, profile, settings, 120, dask_client, tmp_path / "a", sweeps=1)
    pids = _worker_pids(dask_client)
    result: dict = {}

    def go():
        try:
            result["plan"] = plan_tiled(small_target, profile, settings, 120, dask_client, tmp_path / "b",
                                        sweeps=1)[0]
        except Exception as e:  # noqa: BLE001 - reported below
            result["error"] = e

    th = threading.Thread(target=go)
    th.start()
    killed = None
    deadline = time.time() + 60
    while killed is None and time.time() < deadline:
        busy = {w: keys for w, keys in dask_client.processing().items() if any("tile-" in str(k) for k in keys)}
        if busy:
            worker = next(iter(busy))
            os.kill(pids[worker], signal.SIGKILL)
            killed = worker
        time.sleep(0.05)
    th.join(300)
    assert killed is not None, "no tile ran"
    assert "error" not in result, result.get("error")
    a, b = reference.layers, result["plan"].layers
    for la, lb in zip(a, b):
        np.testing.assert_allclose(lb.dwell_s, la.dwell_s, rtol=1e-5, atol=1e-9)
    dask_client.wait_for_workers(2, timeout=60)


class _FailTile:
    """A worker plugin that makes one tile's solve raise, on every worker (new ones too)."""

    name = "paintcam-test-fail-tile"

    def __init__(self, index):
        self.index = index

    def setup(self, worker):
        import paintcam.plan.tiles as tiles

        original = tiles.solve_tile
        index = self.index

        def failing(job, common):
            if tuple(job.index) == index:
                raise RuntimeError("planted failure")
            return original(job, common)

        tiles._original_solve_tile = original
        tiles.solve_tile = failing

    def teardown(self, worker):
        import paintcam.plan.tiles as tiles

        tiles.solve_tile = getattr(tiles, "_original_solve_tile", tiles.solve_tile)


def test_a_tile_that_fails_is_one_line_naming_it(small_target, dask_client, tmp_path):
    from distributed.diagnostics.plugin import WorkerPlugin

    plugin = type("FailTile", (_FailTile, WorkerPlugin), {})((0, 1))
    dask_client.register_plugin(plugin)
    try:
        with pytest.raises(ResourceError) as e:
            plan_tiled(small_target, load_profile("paper-2015"), PlanSettings(), 120, dask_client, tmp_path / "t",
                       sweeps=1, retries=1)
    finally:
        dask_client.unregister_worker_plugin(_FailTile.name)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("tile (0, 1) (rows 0-120, columns 120-240 px) failed after 1 retries: RuntimeError")
    assert "planted failure" in msg


def test_bad_tile_options_are_one_line_each(small_target, dask_client, tmp_path):
    profile = load_profile("paper-2015")
    for tile, settings, words in ((32, PlanSettings(), "--tile-px must be a whole number of pixels >= 64"),
                                  (100, PlanSettings(), "narrower than two halos (116 px"),
                                  (120, PlanSettings(modulate="flow"), "flow mode (--modulate flow) is not tiled"),
                                  (120, PlanSettings(solver="paper"), "--solver lsq --strategy layered")):
        with pytest.raises(InputError) as e:
            plan_tiled(small_target, profile, settings, tile, dask_client, tmp_path / "x")
        assert words in str(e.value)


def test_plan_by_tiles_from_the_command_line(capsys, tmp_path, monkeypatch):
    import paintcam.job.report as report_module

    monkeypatch.setattr(report_module, "MAX_PICTURE_PX", 200)
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", SAMPLE, "--width-mm", 240, "--tile-px", 120, "--workers", 2, "--sweeps", 2,
                       "--no-motion", "--picture-tiles", "-o", out, "-q")
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    tiles = report["tiles"]
    assert tiles["tile_px"] == 120 and tiles["grid"] == [2, 2] and len(tiles["sweeps"]) == 2
    assert tiles["cluster"]["workers"] == 2
    assert tiles["sweeps"][-1]["rmse"] == pytest.approx(report["quality"]["rmse"], rel=1e-4)
    assert not (tmp_path / ".job.tiles").exists()
    # one job's full-size pictures in pieces of at most 200 px: 2 x 2, the first row at the top
    sizes = {(p["x0_mm"], p["y1_mm"]): cv2.imread(str(out / p["preview"]), cv2.IMREAD_UNCHANGED).shape
             for p in report["picture_tiles"]}
    assert sizes == {(0, 240): (40, 200), (200, 240): (40, 40), (0, 200): (200, 200), (200, 200): (200, 40)}
    assert cv2.imread(str(out / "preview.png"), cv2.IMREAD_UNCHANGED).shape == (200, 200)
    assert all(p["target"] in report["files"] for p in report["picture_tiles"])


def test_tile_options_on_the_command_line_are_one_line_each(capsys, tmp_path):
    out = tmp_path / "job"
    cases = [(["--scheduler", "tcp://127.0.0.1:9"], "needs --tile-px"),
             (["--picture-tiles"], "needs --tile-px"),
             (["--tile-px", "120", "--strokes-mm", "auto"], "--tile-px plans fixed strokes in one job"),
             (["--tile-px", "120", "--station-width-mm", "100", "--station-overlap-mm", "20"], "do not overlap"),
             (["--tile-px", "120", "--scheduler", "tcp://127.0.0.1:9"], "--scheduler tcp://127.0.0.1:9: no Dask "
                                                                        "scheduler answered there")]
    for extra, words in cases:
        code, _, err = run(capsys, "plan", SAMPLE, "--width-mm", 240, "--no-motion", "-o", out, "-q", *extra)
        assert code != 0
        lines = [line for line in err.strip().splitlines() if line.strip()]
        assert len(lines) == 1 and words in lines[0], err
        assert "Traceback" not in err
        assert not out.exists()


def test_a_plan_cut_into_a_grid_of_stations_adds_up_to_it(monolithic):
    from paintcam.plan import Station, split_plan, station_grid, stitch

    whole, _ = monolithic
    w_mm, h_mm = whole.width_px / whole.px_per_mm, whole.height_px / whole.px_per_mm
    rects = station_grid(w_mm, h_mm, 100.0, 90.0)
    assert len(rects) == 9          # 3 columns of 80 mm, 3 rows of 80 mm
    assert all(x1 - x0 <= 100 and y1 - y0 <= 90 for x0, x1, y0, y1 in rects)
    parts = split_plan(whole, rects)
    for k in range(len(whole.layers)):
        assert sum(len(p.layers[k].dwell_s) for p in parts) == len(whole.layers[k].dwell_s)
        assert sum(p.layers[k].dwell_s.sum() for p in parts) == pytest.approx(whole.layers[k].dwell_s.sum(), rel=1e-12)
    for (x0, x1, y0, y1), p in zip(rects, parts):
        for la in p.layers:      # every point inside its own station's frame
            assert (la.paths.xy >= 0).all()
            assert (la.paths.xy[:, 0] < x1 - x0 + 1e-9).all() and (la.paths.xy[:, 1] < y1 - y0 + 1e-9).all()
    stations = [Station(round(x0), round(x0) + p.width_px, p, y0_mm=round(y0), y1_mm=round(y0) + p.height_px)
                for (x0, x1, y0, y1), p in zip(rects, parts)]
    wall = stitch(stations, whole.shape, whole.px_per_mm)
    np.testing.assert_allclose(wall, simulate(whole)[-1], atol=2e-6)


def test_a_grid_of_stations_from_the_command_line(capsys, tmp_path, monkeypatch):
    import paintcam.job.report as report_module

    monkeypatch.setattr(report_module, "MAX_PICTURE_PX", 100)    # the wall's pictures reduced, and in pieces
    out = tmp_path / "wall"
    code, _, err = run(capsys, "plan", SAMPLE, "--width-mm", 240, "--station-width-mm", 130, "--station-height-mm",
                       130, "--tile-px", 120, "--workers", 2, "--sweeps", 1, "--picture-tiles", "-o", out, "-q")
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    st = report["stations"]
    assert len(st) == 4 and {(s["x0_mm"], s["y0_mm"]) for s in st} == {(0, 0), (120, 0), (0, 120), (120, 120)}
    assert all(s["execution_time_s"] > 0 and s["rmse_executed_vs_plan"] < 0.02 for s in st)
    # the stations' paint is the wall plan's: their stitched canvas is the tiled plan's
    assert report["quality"]["rmse"] == pytest.approx(report["tiles"]["sweeps"][-1]["rmse"], rel=1e-4)
    assert sum(s["paint_time_s"] for s in st) == pytest.approx(report["paint_time_s"])
    assert "y_bands_mm" in report["seams"]
    for s in st:
        sub = json.loads((out / s["folder"] / "report.json").read_text())
        assert sub["station"]["y0_mm"] == s["y0_mm"] and (out / s["folder"] / "motion.npz").exists()
    # the wall's figures are the tiles' sums; they are the figures of its canvas, made here whole
    from paintcam.job.planfile import read_plan
    from paintcam.job.wall import seam_figures
    from paintcam.plan import Station, load_gray

    target = make_target(load_gray(SAMPLE), 240).intensity
    stations = [Station(s["x0_mm"], s["x1_mm"], read_plan(out / s["folder"] / "plan.npz"), y0_mm=s["y0_mm"],
                        y1_mm=s["y1_mm"]) for s in st]
    wall = stitch(stations, target.shape, 1.0)
    whole = quality(wall, target).as_dict()
    for key, value in report["quality"].items():
        assert value == pytest.approx(whole[key], rel=1e-5, abs=1e-9), key
    seams = seam_figures(target, wall, 1.0, report["seams"]["bands_mm"], report["seams"]["y_bands_mm"])
    for key in ("rmse_in_seams", "rmse_elsewhere"):
        assert report["seams"][key] == pytest.approx(seams[key], rel=1e-5), key
    assert report["ink"] == pytest.approx(float(target.sum()), rel=1e-5)
    assert cv2.imread(str(out / "preview.png"), cv2.IMREAD_UNCHANGED).shape == (80, 80)   # every 3rd pixel
    # --picture-tiles: the full-size pictures in pieces of at most 100 px, rows from the top
    pieces = report["picture_tiles"]
    assert len(pieces) == 9 and all(p["preview"] in report["files"] for p in pieces)
    preview = np.zeros((240, 240), np.uint8)
    target16 = np.zeros((240, 240), np.uint16)
    for p in pieces:
        r0, c0 = round(240 - p["y1_mm"]), round(p["x0_mm"])
        img = cv2.imread(str(out / p["preview"]), cv2.IMREAD_UNCHANGED)
        preview[r0:r0 + img.shape[0], c0:c0 + img.shape[1]] = img
        img = cv2.imread(str(out / p["target"]), cv2.IMREAD_UNCHANGED)
        target16[r0:r0 + img.shape[0], c0:c0 + img.shape[1]] = img
    assert np.abs(preview.astype(int) - np.flipud(np.round((1 - np.clip(wall, 0, 1)) * 255))).max() <= 1
    assert np.abs(target16 / 65535.0 - np.flipud(target)).max() < 1e-4


@pytest.mark.parametrize("width_mm", [120, 512, 700])     # reduced, the picture's own size, enlarged
def test_a_tile_of_the_target_is_the_whole_targets_part(width_mm):
    from paintcam.plan import load_gray
    from paintcam.plan.target import canvas_region

    gray = load_gray(SAMPLE)
    whole = make_target(gray, width_mm).intensity
    h, w = whole.shape
    for region in ((0, h, 0, w), (7, h // 2, 13, w - 3), (h - 40, h, w - 50, w)):
        part = canvas_region(gray, (h, w), region)
        y0, y1, x0, x1 = region
        np.testing.assert_allclose(part, whole[y0:y1, x0:x1], atol=3e-5)


def test_grid_station_options_are_one_line_each(capsys, tmp_path):
    out = tmp_path / "wall"
    for extra, words in ((["--station-height-mm", "100"], "needs --station-width-mm"),
                         (["--station-width-mm", "120", "--station-height-mm", "100", "--station-overlap-mm", "20"],
                          "do not overlap"),
                         (["--station-width-mm", "120", "--station-height-mm", "50"],
                          "--station-height-mm (50 mm) must be at least the largest stroke diameter (81 mm)")):
        code, _, err = run(capsys, "plan", SAMPLE, "--width-mm", 240, "--no-motion", "-o", out, "-q", *extra)
        lines = [line for line in err.strip().splitlines() if line.strip()]
        assert code != 0 and len(lines) == 1 and words in lines[0], err
        assert not out.exists()


def test_a_wall_too_large_for_one_picture_is_drawn_reduced(capsys, tmp_path, monkeypatch):
    import paintcam.job.report as report_module

    monkeypatch.setattr(report_module, "MAX_PICTURE_PX", 100)
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", SAMPLE, "--width-mm", 240, "--strokes-mm", "27,9", "--no-motion", "-o", out,
                       "-q")
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["canvas"]["width_px"] == 240 and report["canvas"]["pictures_scale"] == pytest.approx(100 / 240)
    for name in ("target.png", "preview.png", "canvas_layer1.png"):
        img = cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED)
        assert img.shape == (100, 100), name


def test_run_posts_and_dry_runs_a_grid_of_stations_on_the_cluster(capsys, tmp_path):
    out = tmp_path / "wall"
    code, _, err = run(capsys, "run", SAMPLE, "--width-mm", 240, "--strokes-mm", "27,9", "--tile-px", 120, "--sweeps",
                       1, "--station-width-mm", 130, "--station-height-mm", 240, "--targets", "gcode", "-o", out, "-q")
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert len(report["stations"]) == 2
    for s in report["stations"]:
        assert (out / s["programs"]["gcode"]).is_file()
        assert s["verify"]["gcode"]["passed"]


def _threads_here() -> tuple[int, str]:
    import cv2 as cv

    return cv.getNumThreads(), os.environ.get("OMP_NUM_THREADS", "")


def test_each_local_worker_gets_its_share_of_the_cores(dask_client):
    # two workers each running OpenCV and BLAS on every core oversubscribe them: on this 2-core machine a
    # 1600 px picture in 16 tiles took 259 s on 2 workers, 170 s on 1, and 99 s with one thread a worker
    share = max(1, (os.cpu_count() or 1) // 2)
    seen = dask_client.run(_threads_here)
    assert len(seen) == 2 and all(v == (share, str(share)) for v in seen.values()), seen
