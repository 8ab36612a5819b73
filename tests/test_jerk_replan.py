"""The job plans again within the cell's jerk when its motion runs the plan more than RMSE 0.005 from it,
and keeps whichever executed wall is closer to the picture; never when the user chose the jerk, or when the
motion already runs the plan closely."""

from __future__ import annotations

import json

from paintcam.cli import main

SMALL = ["samples/cameraman.png", "--width-mm", "150", "--strokes-mm", "27,9", "-q"]


def _report(capsys, tmp_path, name: str, *args: str) -> dict:
    out = tmp_path / name
    assert main(["plan", *SMALL, *args, "-o", str(out)]) == 0
    capsys.readouterr()
    return json.loads((out / "report.json").read_text())


def test_a_plan_the_arm_misses_is_planned_again_within_its_jerk(capsys, tmp_path):
    # the UR10 with 1 loop iteration: measured 0.0071 from the plan within the acceleration alone, 0.0045
    # with the jerk too, and the executed wall RMSE 0.0972 -> 0.0973 against the picture (with 2 iterations
    # the motion keeps within 0.0038 of the plan since the free solve runs twice its iterations)
    r = _report(capsys, tmp_path, "ur", "--cell", "samples/cells/ur10.toml", "--loop-iterations", "1")
    j = r["jerk_replan"]
    first, second = j["acceleration_only"], j["with_jerk"]
    assert first["rmse_vs_plan"] > 0.005 and second["rmse_vs_plan"] < 0.8 * first["rmse_vs_plan"]
    assert j["kept"] == ("with_jerk" if second["rmse_vs_target"] <= first["rmse_vs_target"] else "acceleration_only")
    kept = second if j["kept"] == "with_jerk" else first
    # the report is the kept plan's, and says so
    assert r["execution"]["rmse_vs_plan"] == kept["rmse_vs_plan"]
    assert r["execution"]["quality_vs_target"]["rmse"] == kept["rmse_vs_target"]
    assert r["ramp_jerk_mm_s3"] == (25_000.0 if j["kept"] == "with_jerk" else None)
    assert any("planned again with the cell's jerk" in m for m in r["messages"])


def test_no_second_plan_when_the_user_chose_the_jerk_or_the_motion_keeps_to_the_plan(capsys, tmp_path):
    chosen = _report(capsys, tmp_path, "chosen", "--cell", "samples/cells/ur10.toml", "--loop-iterations", "1",
                     "--ramp-jerk-mm-s3", "0")
    assert "jerk_replan" not in chosen and chosen["ramp_jerk_mm_s3"] is None
    assert chosen["execution"]["rmse_vs_plan"] > 0.005          # the same plan as the first one above
    gantry = _report(capsys, tmp_path, "gantry")                  # the default gantry: 0.0028 from the plan
    assert gantry["execution"]["rmse_vs_plan"] < 0.005 and "jerk_replan" not in gantry
