"""A small built tabletop shared by the end-to-end tests (execute CLI, operator browser)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import pytest

# A mug in easy reach of the arm, beside a screwdriver (the part query must tell them apart).
SPEC = {
    "name": "browser-test",
    "objects": [
        {"type": "mug", "name": "mug", "xy_m": [0.5, 0.12], "yaw_deg": -90},
        {"type": "screwdriver", "name": "screwdriver", "xy_m": [0.5, -0.15], "yaw_deg": 0},
    ],
}
# Enough for a mug handle that the top grasp holds: with these, the handle query found
# 34-45 Gaussians and the top grasp lifted the mug in 5 of 5 builds (seeds 0-4).
SCAN_FRAMES = 12
ITERATIONS = 400


@dataclass(frozen=True)
class BuiltTabletop:
    spec: Path  # scene spec JSON of the simulated tabletop
    scan: Path  # its wrist scan (data set folder)
    scene: Path  # the feature Gaussians built from it (the spec is stored inside)


@pytest.fixture(scope="session")
def built_tabletop(tmp_path_factory) -> BuiltTabletop:
    """``graspsplats capture`` then ``build`` of :data:`SPEC`, once per test session."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.cli import main

    root = tmp_path_factory.mktemp("tabletop")
    spec, scan, scene = root / "spec.json", root / "scan", root / "scene"
    spec.write_text(json.dumps(SPEC))
    capture = ["capture", "--scene", str(spec), "--frames", str(SCAN_FRAMES), "--out", str(scan)]
    assert main(capture) == 0
    build = ["build", str(scan), "--out", str(scene), "--iterations", str(ITERATIONS), "--quiet"]
    assert main(build) == 0
    return BuiltTabletop(spec, scan, scene)
