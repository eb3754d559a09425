"""One call from a scene (spec or seed) to a saved, simulated scan."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from robot_io.dataset import check_destination, save_dataset
from robot_io.progress import ProgressFn, no_progress
from robot_io.scan import ScanConfig
from robot_io.sim.capture import capture_scan
from robot_io.sim.spec import SceneSpec
from robot_io.sim.world import SimConfig, SimWorld


@dataclass(frozen=True)
class CaptureReport:
    path: Path
    frames: int
    seconds: dict[str, float]  # start, scan, save, total [s]


def capture_dataset(
    spec: SceneSpec,
    out: str | Path,
    *,
    scan: ScanConfig = ScanConfig(),
    sim: SimConfig = SimConfig(),
    overwrite: bool = False,
    progress: ProgressFn = no_progress,
) -> CaptureReport:
    """Start the simulated world, scan it through franky and write a data set to ``out``."""
    check_destination(out, overwrite)  # fail before a scan, not after it
    t0 = time.perf_counter()
    with SimWorld(spec, sim) as world:
        t1 = time.perf_counter()
        frames = capture_scan(world, scan, progress=progress)
        t2 = time.perf_counter()
        meta = {
            "source": "franky-sim (MuJoCo) simulated FR3 tabletop",
            "scene": world.spec_json(),
            "scan": {"frames": scan.frames, "target_m": list(scan.target_m)},
        }
    path = save_dataset(frames, out, meta=meta, overwrite=overwrite, progress=progress)
    t3 = time.perf_counter()
    return CaptureReport(
        path=Path(path),
        frames=len(frames),
        seconds={"start": t1 - t0, "scan": t2 - t1, "save": t3 - t2, "total": t3 - t0},
    )
