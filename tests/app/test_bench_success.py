"""Pieces of the static / dynamic grasp-success benchmarks that need no simulator."""

from __future__ import annotations

import numpy as np
import pytest

from app.benches import dynamic, static
from app.benches.static import Trial


def test_parse_pairs() -> None:
    assert static.parse_pairs(["mug", " mug / handle "]) == [("mug", ""), ("mug", "handle")]
    for bad in ("", "mug/", "/handle", "a/b/c"):
        with pytest.raises(ValueError, match="OBJECT or OBJECT/PART"):
            static.parse_pairs([bad])
    with pytest.raises(ValueError, match="pulled"):
        static.parse_pairs(["drawer/handle"])


def test_judge_needs_the_asked_part_for_part_level() -> None:
    assert static.judge(True, {"mug/body"}, "mug", "") == (True, None)
    assert static.judge(False, {"mug/body"}, "mug", "") == (False, None)
    assert static.judge(True, {"mug/body"}, "mug", "handle") == (False, False)
    assert static.judge(True, {"mug/body", "mug/handle"}, "mug", "handle") == (True, True)
    # Touching the handle is not enough when the lift failed.
    assert static.judge(False, {"mug/handle"}, "mug", "handle") == (False, True)
    # Another object's handle is not the asked one.
    assert static.judge(True, {"pan/handle"}, "mug", "handle") == (False, False)


def test_success_summary_counts_levels_pairs_and_failure_stages() -> None:
    trials = [
        Trial(0, "mug", "", "object", success=True, stage="done"),
        Trial(1, "mug", "", "object", success=False, stage="plan"),
        Trial(0, "mug", "handle", "part", success=True, stage="done"),
        Trial(0, "pan", "handle", "part", success=False, stage="done"),
        Trial(1, "pan", "handle", "part", success=False, stage="query"),
    ]
    s = static.success_summary(trials)
    assert (s["object"]["successes"], s["object"]["trials"]) == (1, 2)
    assert (s["part"]["successes"], s["part"]["trials"]) == (1, 3)
    assert (s["overall"]["successes"], s["overall"]["trials"]) == (2, 5)
    assert s["pairs"]["pan/handle"]["rate"] == 0.0 and s["pairs"]["mug"]["rate"] == 0.5
    assert s["failed_at"] == {"plan": 1, "done": 1, "query": 1}
    assert s["infrastructure_failures"] == 0
    trials.append(
        Trial(
            2,
            "mug",
            "",
            "object",
            stage="execute",
            reason="execute raised CommandException: libfranka gripper",
        )
    )
    s = static.success_summary(trials)
    assert s["infrastructure_failures"] == 1 and s["overall"]["trials"] == 6
    assert s["overall_without_infrastructure"]["trials"] == 5


def test_latency_summary_counts_each_built_scene_once() -> None:
    trials = [Trial(0, "mug", "", "object", seconds={"query": 0.1, "grasp": 0.3})]
    built = {"seconds": {"total": 60.0, "features": 1.0, "optimise": 50.0}, "key": "seed0"}
    builds = [
        {**built, "cached": False},
        {**built, "cached": True},  # the same scene, reused: its build time counts once
        {"seconds": {"total": 80.0}, "key": "seed1", "cached": True},
    ]
    lat = static.latency_summary(trials, builds)
    assert lat["build_total"]["n"] == 2 and lat["build_total"]["median"] == 70.0
    assert lat["build_optimise"]["n"] == 1
    assert lat["query"]["median"] == 0.1 and lat["plan"]["n"] == 0
    rows = static.latency_rows(lat)
    assert any(r[0] == "grasp sampling" and r[2] == 1 for r in rows)


def test_baseline_summary_margin() -> None:
    rows = [
        {"level": "object", "gaussians_iou": 0.9, "points_iou": 0.6},
        {"level": "object", "gaussians_iou": 0.7, "points_iou": 0.6},
        {"level": "part", "gaussians_iou": 0.5, "points_iou": None},
    ]
    b = static.baseline_summary(rows)
    assert b["object"]["pairs"] == 2 and b["object"]["margin"] == pytest.approx(0.2)
    assert b["part"]["pairs"] == 0 and b["part"]["margin"] is None
    # A pair whose target no Gaussian carries (no ground truth to score against) is an IoU
    # of 0 for the Gaussians, not the vacuous 1.0 of two empty sets.
    rows.append({"level": "object", "gaussians_iou": None, "points_iou": 0.9})
    b = static.baseline_summary(rows)
    assert b["object"]["gaussians_iou_mean"] == pytest.approx(1.6 / 3, abs=1e-4)
    assert b["object"]["gaussians_unlabelled"] == 1


def test_replay_scan_returns_the_frames_and_delegates_the_rest() -> None:
    class Inner:
        robot = "arm"

        def scan(self, progress=None):
            raise AssertionError("the replay must not scan again")

    calls = []
    src = static.ReplayScan(Inner(), ["f0", "f1"])
    assert src.scan(lambda *a: calls.append(a)) == ["f0", "f1"] and src.robot == "arm"
    assert calls == [("scan", 2, 2)]


def test_translation_sign_moves_away_from_the_nearest_object() -> None:
    start = np.array([0.5, 0.0])
    shift = np.array([0.0, 0.1])
    assert dynamic.translation_sign(start, np.array([[0.5, 0.15]]), shift) == -1.0
    assert dynamic.translation_sign(start, np.array([[0.5, -0.15]]), shift) == 1.0
    assert dynamic.translation_sign(start, np.zeros((0, 2)), shift) == 1.0
    assert dynamic.translation_sign(start, np.array([[0.5, 0.15]]), np.zeros(2)) == 1.0


def test_latency_pools_trials_and_each_build_once() -> None:
    from app.benches import latency

    build = {"seconds": {"total": 70.0}, "key": "seed0", "cached": False, "device": "cpu"}
    runs = {
        "static": {
            "builds": [build, {"seconds": {"total": 50.0}, "key": "seed1", "cached": True}],
            "trials": [
                {"seconds": {"query": 0.1, "grasp": 0.2, "query_to_grasp": 0.3, "preview": 0.05}}
            ],
        },
        "dynamic": {
            "builds": [{**build, "cached": True}],  # the same scene, reused by this run
            "trials": [{"seconds": {"query": 0.3}, "track": {"rate_hz": 12.0}}],
        },
    }
    lat, samples = latency.pooled(runs)
    assert samples["build_total"] == [70.0, 50.0]
    assert lat["query"]["n"] == 2 and lat["query"]["median"] == pytest.approx(0.2)
    assert lat["track_rate_hz"]["median"] == 12.0 and lat["plan"]["n"] == 0
    assert lat["preview"]["n"] == 1 and lat["preview"]["median"] == 0.05


def test_a_trial_that_raises_is_a_failure_with_the_reason(monkeypatch) -> None:
    def boom(t, *a, **k):
        t.stage = "execute"
        raise RuntimeError("libfranka gripper: Command failed!")

    monkeypatch.setattr(static, "_trial_body", boom)
    ss = static.SeedScene(0, [], None, ("mug",), {}, None)
    t = static.run_trial(ss, "mug", "", None, None)
    assert not t.success and t.stage == "execute"
    assert t.reason == "execute raised RuntimeError: libfranka gripper: Command failed!"
    absent = static.run_trial(ss, "pan", "", None, None)
    assert absent.stage == "setup" and "no 'pan' in arrangement 0" in absent.reason


def test_ablations_change_one_build_setting_and_keep_their_scenes_apart() -> None:
    import argparse

    from app.engine import feature_config

    p = argparse.ArgumentParser()
    static.add_arguments(p)
    base = static.settings_from(p.parse_args([]), default_seeds=3)
    cfg = static.app_config(base)
    assert feature_config(cfg).lift and cfg.splat.init == "depth"
    seen = {}
    for name in static.ABLATIONS:
        s = static.settings_from(p.parse_args(["--ablation", name]), default_seeds=3)
        c = static.app_config(s)
        assert static.scene_key(0, s) == f"{static.scene_key(0, base)}-{name}"
        # The build differs from the default one, so a kept default scene is not reused.
        assert static.build_config(c) != static.build_config(cfg), name
        seen[name] = c
    assert seen["init-random"].splat.init == "random"
    assert feature_config(seen["lambda-2"]).lambda_part == 2.0
    assert seen["no-depth-loss"].splat.lambda_depth == 0.0
    assert not feature_config(seen["no-lift"]).lift
    with pytest.raises(SystemExit):
        p.parse_args(["--ablation", "no-such"])
