"""timelapse.mp4: the video opens with its frames, rate and size; it starts on the bare wall, never fades, and
ends on the executed canvas; a failed write leaves nothing under the final name."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest

from paintcam.base import InputError
from paintcam.job.plots import to_gray8
from paintcam.job.timelapse import _states, write_timelapse
from paintcam.motion import MotionSettings, executed_canvas, plan_motion
from paintcam.plan import PlanSettings, load_profile, make_target, plan

PROFILE = load_profile("paper-2015")
SECONDS, FPS, WIDTH = 3.3, 10, 241     # 33 frames; an odd width is made even
FRAME_W, PICTURE_H = 240, 180          # the 80 x 60 mm canvas at 240 px wide


def _target(gray: int | None = None):
    g = np.full((60, 80), 230 if gray is None else gray, np.uint8)
    if gray is None:
        cv2.circle(g, (28, 30), 16, 50, -1)
        cv2.rectangle(g, (52, 8), (72, 50), 140, -1)
        cv2.GaussianBlur(g, (0, 0), 2.0, dst=g)
    return make_target(g.astype(np.float64) / 255.0, 80.0, 1.0)


@pytest.fixture(scope="module", params=["speed", "flow"])
def job(request, tmp_path_factory):
    """A small plan in speed or flow mode, its motion, and its timelapse (figures, decoded BGR frames)."""
    mode = request.param
    p = plan(_target(), PROFILE, PlanSettings(strokes_mm=(27.0, 9.0), modulate=mode))
    mo = plan_motion(p, MotionSettings(flow=PROFILE.flow if mode == "flow" else None))
    path = tmp_path_factory.mktemp(mode) / "timelapse.mp4"
    figures = write_timelapse(p, mo, path, seconds=SECONDS, fps=FPS, width_px=WIDTH)
    return p, mo, path, figures, _read(path)


def _read(path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    frames = []
    while True:
        ok, image = cap.read()
        if not ok:
            break
        frames.append(image)
    cap.release()
    return frames


def _grey(image: np.ndarray, picture_h: int = PICTURE_H) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)[:picture_h].astype(np.float64)


def _off_marker(image: np.ndarray) -> np.ndarray:
    """The picture's pixels away from the gun marker (the marker is coloured, the picture grey) and from the
    band (the codec's 8 x 8 blocks ring around both)."""
    spread = image[:PICTURE_H].max(axis=2).astype(int) - image[:PICTURE_H].min(axis=2)
    keep = cv2.dilate((spread > 24).astype(np.uint8), np.ones((17, 17), np.uint8)) == 0
    keep[PICTURE_H - 8:] = False
    return keep


def test_the_video_opens_with_its_frames_rate_and_size(job):
    _, mo, path, figures, frames = job
    n = round(SECONDS * FPS)
    assert abs(len(frames) - n) <= 1 and figures["frames"] == n
    cap = cv2.VideoCapture(str(path))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(FPS)
    assert abs(cap.get(cv2.CAP_PROP_FRAME_COUNT) - n) <= 1
    cap.release()
    assert frames[0].shape == (figures["height_px"], FRAME_W, 3) and figures["width_px"] == FRAME_W
    assert figures["height_px"] % 2 == 0 and figures["height_px"] > PICTURE_H   # the band below the picture
    assert abs(figures["duration_s"] - SECONDS) <= 1.0 / FPS
    assert figures["duration_s"] == pytest.approx(figures["frames"] / FPS)
    assert figures["execution_time_s"] == pytest.approx(mo.time_s)
    assert figures["bytes"] == path.stat().st_size
    assert figures["files"] == ["timelapse.mp4", "timelapse_last.png"]
    assert sorted(q.name for q in path.parent.iterdir()) == figures["files"]   # no temporaries left


def test_it_starts_on_the_bare_wall_and_ends_on_the_executed_canvas(job):
    p, mo, path, _, frames = job
    first = _grey(frames[0])
    wall = first[_off_marker(frames[0])]
    # the bare wall: mp4v decodes white as 250-253, and an 8 x 8 block may ring down to 240 (the flow plan's first
    # frame, two pixels at the frame's corner); paint at t = 0 would be a stroke's disk, hundreds of pixels
    assert wall.min() >= 235 and np.mean(wall < 245) < 1e-3
    executed = cv2.resize(to_gray8(executed_canvas(p, mo)), (FRAME_W, PICTURE_H), interpolation=cv2.INTER_LINEAR)
    still = cv2.imread(str(path.with_name("timelapse_last.png")), cv2.IMREAD_GRAYSCALE)[:PICTURE_H]
    diff = np.abs(still.astype(int) - executed)
    assert diff.max() <= 1 and diff.mean() < 0.01             # the still: executed.png scaled, without the gun
    last = _grey(frames[-1])
    keep = _off_marker(frames[-1])
    assert np.abs(last - executed)[keep].mean() < 4.0         # the video's last frame: within mp4v's loss


def test_the_painting_never_fades(job):
    _, _, _, _, frames = job
    darkness = []
    for a, b in itertools.pairwise(frames):
        keep = _off_marker(a) & _off_marker(b)
        darkness.append((255 - _grey(a)[keep].mean(), 255 - _grey(b)[keep].mean()))
    assert all(after >= before - 0.5 for before, after in darkness)   # 0.5 grey level: the codec's noise
    assert darkness[-1][1] > darkness[0][0] + 20


def test_the_canvas_grows_at_every_pixel_and_ends_exactly_on_the_executed_one(job):
    p, mo, _, _, _ = job
    times = mo.time_s * np.arange(25) / 24
    states = list(_states(p, mo, times))
    assert len(states) == 25 and states[0].canvas.max() == 0.0
    for a, b in itertools.pairwise(states):
        assert np.all(b.canvas >= a.canvas - 1e-6)   # the FFT convolution's rounding: 1e-17 below 0
    np.testing.assert_allclose(states[-1].canvas, executed_canvas(p, mo), atol=1e-5)
    assert [s.layer for s in states[:2]] == [0, 0] and states[-1].layer == len(p.layers) - 1
    assert any(s.spraying for s in states)


def test_the_gun_is_drawn_red_while_it_sprays(job):
    _, _, _, _, frames = job
    red = [int(np.sum((f[:PICTURE_H, :, 2] > 150) & (f[:PICTURE_H, :, 1] < 110) & (f[:PICTURE_H, :, 0] < 110)))
           for f in frames[1:-1]]
    assert sum(r > 20 for r in red) >= len(red) // 2


def test_a_failed_write_leaves_nothing_under_the_final_name(job, tmp_path, monkeypatch):
    p, mo, _, _, _ = job
    path = tmp_path / "timelapse.mp4"
    path.write_bytes(b"the old video")
    write = cv2.VideoWriter.write
    calls = []

    def failing(self, image):
        calls.append(1)
        if len(calls) == 5:
            raise RuntimeError("disk full")
        return write(self, image)

    monkeypatch.setattr(cv2.VideoWriter, "write", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_timelapse(p, mo, path, seconds=SECONDS, fps=FPS, width_px=WIDTH)
    assert path.read_bytes() == b"the old video"
    assert [q.name for q in tmp_path.iterdir()] == ["timelapse.mp4"]    # no still, no temporary


def test_an_empty_plan_gives_a_video_of_the_bare_wall(tmp_path):
    p = plan(_target(gray=255), PROFILE, PlanSettings(strokes_mm=(27.0, 9.0)))
    mo = plan_motion(p, MotionSettings())
    assert p.is_empty and not mo.layers
    calls: list[tuple[str, float]] = []
    figures = write_timelapse(p, mo, tmp_path / "timelapse.mp4", seconds=1.0, fps=8, width_px=160,
                              progress=lambda what, fraction: calls.append((what, fraction)))
    assert len(calls) == 8 and calls[-1] == ("timelapse", 1.0)
    frames = _read(tmp_path / "timelapse.mp4")
    assert figures["frames"] == 8 and abs(len(frames) - 8) <= 1 and figures["execution_time_s"] == 0.0
    assert all(_grey(f, 120).min() >= 245 for f in frames)   # 160 px wide: a picture 120 high


def test_bad_options_and_a_motion_of_another_plan_are_one_line_errors(tmp_path):
    p = plan(_target(), PROFILE, PlanSettings(strokes_mm=(27.0, 9.0)))
    mo = plan_motion(p, MotionSettings())
    other = plan_motion(plan(_target(), PROFILE, PlanSettings(strokes_mm=(9.0,))), MotionSettings())
    for kwargs, words in [({"seconds": 0.0}, "seconds"), ({"seconds": math.inf}, "seconds"), ({"fps": 0}, "fps"),
                          ({"fps": 2.5}, "fps"), ({"width_px": 10}, "width_px")]:
        with pytest.raises(InputError, match=words) as err:
            write_timelapse(p, mo, tmp_path / "t.mp4", **kwargs)
        assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="not of one job"):
        write_timelapse(p, other, tmp_path / "t.mp4")
    assert not list(tmp_path.iterdir())


def test_a_planned_job_folder_holds_the_timelapse_and_its_figures(tmp_path):
    import json

    from paintcam.cli import main

    g = np.full((60, 80), 230, np.uint8)
    cv2.circle(g, (28, 30), 16, 60, -1)
    pic = tmp_path / "pic.png"
    cv2.imwrite(str(pic), g)
    out = tmp_path / "job"
    assert main(["plan", str(pic), "-o", str(out), "--width-mm", "80", "--strokes-mm", "27,9", "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    lapse = report["timelapse"]
    assert {"timelapse.mp4", "timelapse_last.png"} <= set(report["files"])
    assert lapse["fourcc"] == "mp4v" and lapse["frames"] == 500 and lapse["width_px"] == 240
    assert lapse["execution_time_s"] == pytest.approx(report["execution"]["time_s"], rel=1e-9)
    cap = cv2.VideoCapture(str(out / "timelapse.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 500
    cap.release()
    # report.html shows the still and the video's figures in its time-lapse section
    page = (out / "report.html").read_text()
    section = page.split('<section id="timelapse">', 1)[1].split("</section>", 1)[0]
    assert "<code>timelapse_last.png</code>" in section and "500 frames" in section and "not in this job" not in section
