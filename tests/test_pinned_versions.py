"""The environment the tests run in is the one scripts/constraints.txt pins (what make installs).

A fresh install resolving newer versions from pyproject.toml's ranges once made a test fail
on one machine and pass on another; this test names the package that drifted instead.
"""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

import pytest

LOCK = Path(__file__).resolve().parents[1] / "scripts" / "constraints.txt"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)\s*$")


def pinned() -> dict[str, str]:
    out = {}
    for n, line in enumerate(LOCK.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = PIN.match(line)
        assert m, f"{LOCK.name}:{n}: not a NAME==VERSION pin: {line!r}"
        out[m[1]] = m[2]
    return out


def test_the_lock_pins_the_dependencies_of_pyproject() -> None:
    pins = {k.lower().replace("_", "-") for k in pinned()}
    for name in ("numpy", "scipy", "open3d", "numba", "scikit-learn", "viser", "mujoco", "pytest"):
        assert name in pins, f"{LOCK.name} does not pin {name}"


def test_installed_versions_are_the_pinned_ones() -> None:
    drift = []
    for name, version in pinned().items():
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            pytest.fail(f"{name}=={version} is pinned but not installed: run make setup")
        if have != version:
            drift.append(f"{name}: installed {have}, pinned {version}")
    assert not drift, "the environment is not the pinned one (make setup): " + "; ".join(drift)
