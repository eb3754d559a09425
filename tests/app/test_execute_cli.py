"""``graspsplats execute`` on a built scene: text query → plan → token → approved execution."""

from __future__ import annotations

import json
import os

import pytest


@pytest.fixture(scope="module")
def built_scene(tmp_path_factory):
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.cli import main
    from tests.app.test_operator_browser import SPEC  # a mug in easy reach

    root = tmp_path_factory.mktemp("execute-cli")
    spec, scan, scene = root / "spec.json", root / "scan", root / "scene"
    spec.write_text(json.dumps(SPEC))
    assert main(["capture", "--scene", str(spec), "--frames", "12", "--out", str(scan)]) == 0
    assert main(["build", str(scan), "--out", str(scene), "--iterations", "400", "--quiet"]) == 0
    return scene


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.e2e
def test_dry_run_then_only_the_shown_plan_runs(built_scene, tmp_path, capsys):
    from app.cli import main
    from app.commands.execute import cli_token

    plan_file = tmp_path / "plan.json"
    args = ["execute", str(built_scene), "--object", "mug", "--part", "handle"]
    args += ["--robot", "sim", "--plan-file", str(plan_file), "--hold", "0.5"]
    assert main(args) == 0  # the scene carries its simulated tabletop's spec
    out = capsys.readouterr().out
    assert "dry run: nothing moved" in out and "grasp plan for mug" in out
    saved = json.loads(plan_file.read_text())
    token = cli_token(saved["plan_hash"], saved["scene_id"])
    assert f"approval token: {token}" in out

    assert main([*args, "--approve", "ffffffffffff"]) == 1
    assert "does not approve the plan" in capsys.readouterr().err

    rc = main([*args, "--approve", token])
    out = capsys.readouterr().out
    assert "{\n" in out, out[-3000:]
    result = json.loads(out[out.index("{\n") :])
    # The approved plan ran (whether the lift held is the benchmark's business).
    assert result["execution"]["approval"] and result["execution"]["steps_done"] > 0
    assert rc == (0 if result["ok"] else 1)
