"""``TrackConfig``: nested sub-configs with their own checks, and overrides by nested name."""

from __future__ import annotations

import pytest

from track.config import IcpConfig, PredictConfig, TrackConfig


def test_overrides_reach_nested_fields():
    base = TrackConfig()
    cfg = base.with_overrides(**{"icp.every": 0}, predict={"span_steps": 2}, max_cameras=None)
    assert cfg.icp == IcpConfig(every=0) and cfg.predict == PredictConfig(span_steps=2)
    assert cfg.max_cameras == base.max_cameras and cfg.settle == base.settle


def test_overrides_name_unknown_fields():
    with pytest.raises(ValueError, match=r"\['icp.evry', 'nope'\]"):
        TrackConfig().with_overrides(nope=1, **{"icp.evry": 0})


def test_each_sub_config_checks_its_own_fields():
    with pytest.raises(ValueError, match=r"PredictConfig: invalid value\(s\): span_steps=0"):
        TrackConfig().with_overrides(**{"predict.span_steps": 0})
