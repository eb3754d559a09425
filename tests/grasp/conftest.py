from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def shared_data() -> Path:
    env = os.environ.get("GRASPSPLATS_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture
def gpd_mug_path() -> Path:
    p = shared_data() / "gpd_table_mug" / "table_mug.pcd"
    if not p.is_file():
        pytest.skip(f"real data absent: {p}")
    return p
