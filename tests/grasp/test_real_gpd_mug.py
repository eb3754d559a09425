"""The sampler on the real GPD table mug (shared data): grasps on the mug, above the table."""

from __future__ import annotations

import numpy as np

from grasp import GraspConfig, propose_grasps
from grasp.cloud import read_cloud, segment_plane
from grasp.sampler import table_distances

MUG_CROP = (-0.012, -0.011, 0.692, 0.157, 0.146, 0.824)


def test_real_gpd_mug(gpd_mug_path):
    pts = read_cloud(gpd_mug_path)
    plane, _ = segment_plane(pts, towards=np.zeros(3))
    height = pts @ plane[:3] + plane[3]
    c = np.array(MUG_CROP)
    part = np.all((pts >= c[:3]) & (pts <= c[3:]), 1) & (height > 0.005) & (height < 0.25)
    cfg = GraspConfig(up=tuple(plane[:3]))
    r = propose_grasps(pts, part, camera_positions=np.zeros((1, 3)), table_plane=plane, config=cfg)
    assert len(r.grasps) >= 5, r.reason
    T = np.stack([g.T_world_grasp for g in r.grasps[:10]])
    assert table_distances(T, plane, cfg).min() >= 0.0  # no box below the table
    for g in r.grasps[:10]:
        assert g.antipodal
        assert np.all(g.contacts >= c[:3] - 0.005) and np.all(g.contacts <= c[3:] + 0.005)
        assert np.all(g.contacts @ plane[:3] + plane[3] > 0.004)  # on the mug, not the table
        assert np.degrees(np.arccos(np.clip(-g.approach @ plane[:3], -1, 1))) <= 45 + 1e-6
