"""What the 3-D view draws follows the scene, or goes and the page says so: the operator's
page in-process on a real viser server over the engine of test_engine_chains (the fake
arm, the mug selected, one grasp proposed), its verbs called on the engine directly (the
page hears their events as it would from a press). Every Gaussian the page sends goes
through ``server.scene.add_gaussian_splats``, counted here."""

from __future__ import annotations

import numpy as np
import pytest
import viser.transforms as vtf

from app.engine import Event
from splat.query import Selection
from tests.app.test_engine_chains import PLACE_XY, chain_engine
from tests.app.test_ui_roles import open_page


@pytest.fixture
def page(tmp_path):
    eng = chain_engine()
    with open_page(tmp_path, eng) as ui:
        ui.sends = []  # (scene path, centers [M, 3]) of every Gaussian node the page sent
        add = ui.server.scene.add_gaussian_splats

        def counted(name, **kw):
            ui.sends.append((name, np.array(kw["centers"])))
            return add(name, **kw)

        ui.server.scene.add_gaussian_splats = counted
        ui._redraw_splats()  # the scene as a load would have drawn it
        ui._draw_selection(eng.query_result, "query")
        yield ui, eng


def _pose(handle) -> np.ndarray:  # [4, 4] a scene node's pose as sent
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(np.asarray(handle.wxyz)).as_matrix()
    T[:3, 3] = handle.position
    return T


def _node_matches_scene(ui, eng) -> None:
    """The split-off node's Gaussians, posed as the page sent the pose, are where the scene
    has them now (float32 scene: 20 µm)."""
    split = ui._split
    (centers,) = [c for name, c in ui.sends if name == f"{split.root}/splats"][-1:]
    op = eng.scene.opacities.detach().numpy()
    idx = np.nonzero(split.mask & (op >= ui.config.splat_opacity_min))[0]
    T = _pose(split.frame)
    np.testing.assert_allclose(
        centers @ T[:3, :3].T + T[:3, 3], eng.scene.means[idx].numpy(), atol=2e-5
    )


# viser sends a point cloud's points as float16: within half a step of 2^-11 m below 1 m.
HIGHLIGHT_ATOL_M = 2.5e-4


def _highlight_world(ui) -> np.ndarray:  # [K, 3] the object highlight's points, world frame
    out = []
    for h in ui._selection_nodes:
        if not h.name.endswith("/object"):
            continue
        T = _pose(ui._split.frame) if h.name.startswith("/world/objects/") else np.eye(4)
        out.append(np.asarray(h.points) @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def test_a_ride_ends_in_the_objects_own_node_with_no_resend(page) -> None:
    ui, eng = page
    n0 = len(ui.sends)
    grasp = eng.plan_grasp(0)
    assert eng.execute(grasp.plan_hash).ok
    # At the close the mug was split off (the rest once, the mug once); it rode up with the
    # hand, and at the plan's end it stays in its node, lifted: nothing sent again.
    assert ui._split is not None and not ui._split.active
    assert [name for name, _ in ui.sends[n0:]] == ["/world/splats", f"{ui._split.root}/splats"]
    _node_matches_scene(ui, eng)
    assert _pose(ui._split.frame)[2, 3] > 0.05  # lifted

    n1 = len(ui.sends)
    place = eng.plan_place(*PLACE_XY)
    assert eng.execute(place.plan_hash).ok
    # The place's ride went on from the lifted pose, and ended (the fall to rest included,
    # which the engine applies after the release) with the node where the scene has the mug.
    assert ui.sends[n1:] == []
    _node_matches_scene(ui, eng)
    # The selection's highlight went with it: no ghost where the mug stood.
    mug = eng.scene.means[eng.query_result.object.indices].numpy()
    np.testing.assert_allclose(_highlight_world(ui), mug, atol=HIGHLIGHT_ATOL_M)

    # The next full redraw merges it back: one node for every Gaussian, the split gone.
    ui._redraw_splats()
    assert ui._split is None and [name for name, _ in ui.sends[-1:]] == ["/world/splats"]
    assert len(ui.sends[-1][1]) == len(eng.scene)
    np.testing.assert_allclose(_highlight_world(ui), mug, atol=HIGHLIGHT_ATOL_M)


def test_the_highlight_follows_a_tracked_object_and_stays_after(page) -> None:
    import torch

    ui, eng = page
    info = {"object": "mug", "status": "tracking", "T_total": np.eye(4).tolist()}
    ui._on_event(Event("track", "track_start", "tracking mug", {"info": info}))
    T = np.eye(4)
    T[:3, :3] = vtf.SO3.from_z_radians(0.4).as_matrix()
    T[:3, 3] = (0.05, -0.02, 0.0)
    mask = eng.query_result.object.mask(len(eng.scene))
    eng.scene.apply_rigid(torch.as_tensor(T, dtype=torch.float32), mask)  # as the tracker does
    n = len(ui.sends)
    # The last step's pose may be dropped by the page's 10 Hz limit; the stop carries it.
    stop = {**info, "status": "stopped", "T_total": T.tolist()}
    ui._on_event(Event("track", None, "tracking stopped", {"info": stop}))
    assert ui.sends[n:] == [] and ui.track_toggle.value is False
    _node_matches_scene(ui, eng)
    mug = eng.scene.means[eng.query_result.object.indices].numpy()
    np.testing.assert_allclose(_highlight_world(ui), mug, atol=HIGHLIGHT_ATOL_M)


def test_proposals_and_grippers_go_with_what_they_were_drawn_for_and_the_page_says_so(
    page, tmp_path
) -> None:
    ui, eng = page
    boxes = [Selection(eng.query_result.object.indices[:50], None, text="")] * 2
    ui._on_event(Event("proposals", "propose_objects", "", {"proposals": boxes}))
    assert len(ui._proposal_nodes) == 2
    ui._on_event(Event("selection", "query", "", {"result": eng.query_result}))
    assert ui._proposal_nodes == []
    assert "the 2 object proposal boxes were cleared: a new selection" in ui.overlay_md.content

    ui._on_event(Event("grasps", "propose_grasps", "", {"result": eng.grasps}))
    assert len(ui._grasp_nodes) == 1 and "1 grasps drawn: pick one" in ui.plan_md.content
    grasp = eng.plan_grasp(0)
    assert eng.execute(grasp.plan_hash).ok  # the mug moved: its grasps point at nothing
    assert ui._grasp_nodes == []
    assert "the 1 grippers drawn were cleared: the object moved" in ui.overlay_md.content

    # A loaded scene clears the selection (and says why) and draws every Gaussian again.
    ui._on_event(Event("proposals", "propose_objects", "", {"proposals": boxes}))
    path = eng.save(tmp_path / "scene")
    eng.load(path)
    assert ui._proposal_nodes == [] and ui._split is None and ui._selection_nodes == []
    assert "selection: none (a scene was loaded: query again)" in ui.selection_md.content


def test_the_view_hides_what_lies_outside_the_workspace_until_asked(page):
    import torch

    from robot_io.reach import WorkspaceBox

    ui, eng = page

    # A floater 1.5 m behind the table: outside the arm's box grown by the margin.
    with eng.scene_lock:
        means = eng.scene.means.detach().clone()
        means[0] = torch.tensor([2.5, 0.0, 0.1], dtype=means.dtype)
        eng.scene.means.data.copy_(means)
    ui.sends.clear()
    ui._redraw_splats()
    (centers,) = [c for name, c in ui.sends if name == "/world/splats"]
    box = WorkspaceBox()
    T = np.linalg.inv(np.asarray(eng.source.T_world_base))
    p = centers @ T[:3, :3].T + T[:3, 3]
    m = ui.config.view_margin_m
    assert np.all(p >= np.asarray(box.min_m) - m - 1e-6) and np.all(p <= np.asarray(box.max_m) + m)
    assert not np.any(np.all(np.isclose(centers, [2.5, 0.0, 0.1]), axis=1))
    # Ticked, "Show everything" sends it too.
    ui.show_all.value = True
    ui.sends.clear()
    ui._redraw_splats()
    (centers,) = [c for name, c in ui.sends if name == "/world/splats"]
    assert np.any(np.all(np.isclose(centers, [2.5, 0.0, 0.1], atol=1e-3), axis=1))


def test_at_most_five_grippers_are_drawn_with_their_ranks_the_best_solid(page):
    ui, eng = page
    g = eng.grasps.grasps[0]
    from dataclasses import replace as dc_replace

    from grasp.types import GraspResult

    many = GraspResult([dc_replace(g, score=1.0 - 0.01 * k) for k in range(8)])
    ui._draw_grasps(many)
    assert len(ui._grasp_nodes) == 5 and [h.text for h in ui._grasp_labels] == [
        f"#{k}" for k in range(5)
    ]
    assert ui._grasp_nodes[0].opacity > 0.8 and all(n.opacity < 0.5 for n in ui._grasp_nodes[1:])
    assert "5 of 8 grasps" in ui.plan_md.content or "top 5 of 8" in ui.plan_md.content, (
        ui.plan_md.content
    )
    ui._draw_grasps(None, "a test cleared them")
    assert ui._grasp_nodes == [] and ui._grasp_labels == []


def test_the_threshold_sliders_show_the_querys_histogram_and_recount_as_they_move(page):
    from dataclasses import replace as dc_replace

    from tests.app.hostile_client import settle
    from tests.app.test_ui_roles import _unlock

    ui, eng = page
    counts = [0] * 100
    counts[30], counts[65], counts[90] = 400, 20, 5
    qr = eng.query_result
    qr = dc_replace(qr, object=dc_replace(qr.object, info={"histogram": counts}))
    ui.object_threshold.value = 0.6
    ui._draw_selection(qr, "query")
    assert 'data-kept="25"' in ui.object_histogram.content
    assert ui.part_histogram.content == ""  # no part was asked
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.update(ui.object_threshold, {"value": 0.2})  # the operator drags the slider down
    settle(lambda: 'data-kept="425"' in ui.object_histogram.content, what="the recount")
