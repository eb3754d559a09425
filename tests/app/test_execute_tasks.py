"""``graspsplats execute ... --place-at X,Y --home`` on the simulated FR3: the dry run plans
pick → place → home, one token approves the chain, and the simulator's ground truth says
the mug stands where it was asked, upright, let go, with the arm home."""

from __future__ import annotations

import json

import pytest


@pytest.mark.sim
@pytest.mark.slow
def test_pick_place_home_is_planned_approved_once_and_lands_on_target(
    built_tabletop, tmp_path, capsys
):
    from app.cli import main
    from app.commands.execute import cli_token

    plan_file = tmp_path / "plans.json"
    # The mug grasped whole: held in a pinch on its handle it moves in the hand (the task
    # bench's pick-and-place row, 1/6 on seeds 10-15, and this test failed 3 of 6 runs one
    # session), which is the bench's to measure; grasped whole it landed 1.4-1.5 mm off in
    # 3 of 3 runs.
    args = ["execute", str(built_tabletop.scene), "--object", "mug"]
    args += ["--robot", "sim", "--plan-file", str(plan_file)]
    args += ["--place-at", "0.44,0.21", "--home"]
    assert main(args) == 0
    out = capsys.readouterr().out
    for shown in ("grasp plan for mug", "place plan for mug", "home plan (2 steps)", "dry run"):
        assert shown in out, out[-3000:]
    saved = json.loads(plan_file.read_text())
    assert [p["kind"] for p in saved["plans"]] == ["grasp", "place", "home"]
    token = cli_token(saved["plan_hash"], saved["scene_id"])

    rc = main([*args, "--approve", token])
    out = capsys.readouterr().out
    assert "{\n" in out, out[-3000:]  # the run's JSON, or what it said instead
    result = json.loads(out[out.index("{\n") :])
    assert [e["kind"] for e in result["executions"]] == ["grasp", "place", "home"], result
    assert result["ok"] and rc == 0, result
    assert result["hand"]["holding"] is None
    truth = result["truth"]
    assert truth["object"] == "mug"
    # 2 cm is the task bench's success criterion.
    assert truth["xy_error_m"] <= 0.02, truth
    assert truth["tilt_deg"] <= 10.0, truth
    assert truth["gripper_empty"] and truth["arm_home"], truth
