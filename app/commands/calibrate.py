"""``graspsplats calibrate --sim``: calibrate the simulated cameras from a ChArUco board.

A board lies on the simulated table; the fixed cameras are calibrated by solvePnP, the wrist
camera by hand-eye calibration over arm poses moved through franky, and the base from the
same observations. The result goes to a calibration file (``--out``) that the engine loads;
the errors against the simulator's true poses are printed as JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("calibrate", help="calibrate cameras and hand-eye from a ChArUco board")
    p.add_argument("--sim", action="store_true", help="calibrate the simulated FR3 tabletop")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("calibration.json"),
        help="calibration file to write (default %(default)s)",
    )
    p.add_argument("--views", type=int, default=10, help="wrist-camera arm poses (10)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from robot_io.calibration import (
        SIM_BOARD,
        SIM_BOARD_PLACEMENT,
        board_in_sim,
        calibrate_sim,
        save_calibration,
    )
    from robot_io.franky_robot import FrankyRobot, RobotConfig
    from robot_io.sim.spec import ObjectSpec, SceneSpec
    from robot_io.sim.world import SimConfig, SimWorld

    if not args.sim:
        raise RuntimeError(
            "calibrating a real FR3 and RealSense cameras needs the hardware; "
            "only --sim is available here"
        )
    if args.views < 3:
        raise ValueError(f"--views must be at least 3, got {args.views}")
    board = SIM_BOARD
    # One small object: the board is the subject; objects would only hide it.
    spec = SceneSpec(objects=(ObjectSpec("toy_block", "block", xy_m=(0.3, 0.4)),), name="calib")
    with tempfile.TemporaryDirectory() as tmp:
        sim = replace(SimConfig(), board=board_in_sim(board, tmp, **SIM_BOARD_PLACEMENT))
        with SimWorld(spec, sim) as world:
            robot = FrankyRobot(RobotConfig(hostname=world.hostname))
            report = calibrate_sim(world, robot, board, views=args.views)
    path = save_calibration(args.out, report.calibration)
    out = {
        "file": str(path),
        "views": report.views,
        "errors": {
            k: {"translation_mm": round(t * 1000, 3), "rotation_deg": round(r, 4)}
            for k, (t, r) in report.errors.items()
        },
        "residual_px": report.calibration.residual_px,
    }
    print(json.dumps(out, indent=2))
    return 0
