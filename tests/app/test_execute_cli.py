"""``graspsplats execute`` on a built scene: text query → plan → token → approved execution."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest


@pytest.mark.sim
@pytest.mark.slow
def test_dry_run_then_only_the_shown_plan_runs(built_tabletop, tmp_path, capsys, monkeypatch):
    import tempfile

    from app.cli import main
    from app.commands.execute import cli_token

    spool = tmp_path / "spool"  # where the runs' temporary folders go, to see them removed
    spool.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spool))

    plan_file = tmp_path / "plan.json"
    args = ["execute", str(built_tabletop.scene), "--object", "mug", "--part", "handle"]
    args += ["--robot", "sim", "--plan-file", str(plan_file)]
    assert main(args) == 0  # the scene carries its simulated tabletop's spec
    out = capsys.readouterr().out
    assert "dry run: nothing moved" in out and "grasp plan for mug" in out
    saved = json.loads(plan_file.read_text())
    token = cli_token(saved["plan_hash"], saved["scene_id"])
    assert f"approval token: {token}" in out
    # The same query on the same scene plans the same plan: its hash holds no timings.
    again = tmp_path / "again.json"
    assert main([*args[:-1], str(again)]) == 0
    capsys.readouterr()
    assert json.loads(again.read_text())["plan_hash"] == saved["plan_hash"]

    assert main([*args, "--approve", "ffffffffffff"]) == 1
    assert "does not approve the plan" in capsys.readouterr().err

    rc = main([*args, "--approve", token])
    out = capsys.readouterr().out
    assert "{\n" in out, out[-3000:]
    result = json.loads(out[out.index("{\n") :])
    # The approved plan ran, and the top grasp on the handle lifted the mug.
    assert result["execution"]["approval"] and result["execution"]["steps_done"] > 0
    assert result["ok"], result
    assert result["execution"]["lift_m"] >= 0.05 and rc == 0
    assert not list(spool.glob("graspsplats-spec-*")), "a run left its spec folder behind"


@pytest.mark.sim
@pytest.mark.slow
def test_a_dry_run_on_a_fresh_scan_keeps_its_scene_for_the_approval(
    built_tabletop, tmp_path, capsys, monkeypatch
):
    """``execute SPEC.json`` scans and builds in the run: the dry run keeps that scene beside
    the plan file, so the approving run executes on the scene the plan was made on (before,
    it scanned and built again, got a new scene and refused every token as stale)."""
    from app import engine
    from app.cli import main
    from app.commands.execute import cli_token, kept_scene_dir
    from app.engine import Engine
    from robot_io.execute import ExecutionResult
    from splat.ply import is_saved_scene

    # What is kept and approved needs only a mug query that plans: with 50 latent-fit and 50
    # decoder steps (of 200 and 300) it selected 428 Gaussians of the mug (441 with all, none
    # with no fit), and the dry run took 58 s instead of 87-111 s on a busy machine.
    full = engine.feature_config
    monkeypatch.setattr(
        engine,
        "feature_config",
        lambda config: replace(full(config), lift_steps=50, lift_decoder_steps=50),
    )
    plan_file = tmp_path / "plan.json"
    args = ["execute", str(built_tabletop.spec), "--object", "mug", "--robot", "sim"]
    args += ["--frames", "4", "--iterations", "40", "--plan-file", str(plan_file)]
    assert main(args) == 0, capsys.readouterr()
    out = capsys.readouterr().out
    kept = kept_scene_dir(plan_file)
    assert f"kept the scene the plan is made on in {kept}" in out and is_saved_scene(kept)
    saved = json.loads(plan_file.read_text())
    token = cli_token(saved["plan_hash"], saved["scene_id"])
    ran: list[str] = []

    def execute(
        self, plan_hash
    ):  # the motion itself is test_dry_run_then_only_the_shown_plan_runs'
        ran.append(plan_hash)
        return ExecutionResult(True, "grasp", "mug", token, steps_done=1)

    monkeypatch.setattr(Engine, "execute", execute)
    assert main([*args, "--approve", token]) == 0, capsys.readouterr()
    assert ran == [saved["plan_hash"]]
