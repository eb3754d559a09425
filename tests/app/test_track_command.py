"""``graspsplats track``: its options parse, and a scene without labels is refused clearly."""

from __future__ import annotations

import argparse

import pytest
import torch

from app.cli import build_parser


def test_track_command_parses():
    args = build_parser().parse_args(
        ["track", "scene", "--seed", "0", "--target", "drawer/front", "--motion", "drawer"]
    )
    assert args.func.__module__ == "app.commands.track"
    assert args.target == ["drawer/front"] and args.motion == "drawer" and args.icp


def test_target_needs_ground_truth_labels():
    from app.commands.track import _select
    from splat.scene import GaussianScene

    scene = GaussianScene(torch.zeros(5, 3))
    ns = argparse.Namespace(object=None, target=["block"], scene="s")
    with pytest.raises(ValueError, match="no ground-truth labels"):
        _select(scene, ns)
