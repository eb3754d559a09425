"""Grasps on a built Gaussian scene: render a dense surface around the part, then sample.

A built scene holds ~1 cm apart, soft, nearly isotropic Gaussians (median opacity ~0.2): a
mug handle is ~50-60 of them, and neither their centres (too sparse for the closing
region's point count) nor their shortest axes (blobs have no clear one) carry a usable
surface. What the scene *does* carry well is its rendered surface (held-out depth error
below a millimetre). So around the asked part we render a few small depth images from
the directions the scene was observed from, with the part (and object) as one extra
feature channel each, back-project them into a dense labelled cloud whose normals come from
the depth images (oriented towards their camera), and run ``propose_grasps`` on that cloud.
Farther away, where only the palm can touch, the Gaussian centres stand in for the scene.

Views are cheap because they are small: only the Gaussians near the part are drawn, into
images of about 2 mm pixels cropped to where the dense region projects; the table's own
Gaussians are replaced by its plane, opaque, behind the render. Gaussians of the region
that no rendered pixel represents (thin rims, seen only as dropped edge pixels) join the
cloud as centres, so that hands cannot slide into those holes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from grasp.config import SCENE_GRASP_CONFIG, GraspConfig, SurfaceConfig
from grasp.sampler import propose_grasps
from grasp.types import STAGES, GraspResult
from robot_io.geometry import unit


@dataclass(frozen=True)
class SurfaceCloud:
    """The cloud ``propose_grasps`` runs on: rendered surface near the part + far centres."""

    points: np.ndarray  # [M, 3] world
    normals: np.ndarray  # [M, 3] unit, oriented outwards (towards a camera that saw them)
    is_part: np.ndarray  # [M] bool
    is_object: np.ndarray  # [M] bool (False everywhere without an object selection)
    rendered: np.ndarray  # [M] bool: from a depth image (else a Gaussian centre)
    cameras: np.ndarray  # [V, 3] positions of the rendered views


def estimate_table_plane(
    means: np.ndarray,  # [N, 3]
    up: np.ndarray,  # [3]
    min_inlier_fraction: float = 0.25,
) -> np.ndarray | None:  # [4] (n, d) with n·up > 0, or None
    """The dominant plane of the centres, if it holds enough of them and faces ``up``."""
    from grasp.cloud import segment_plane

    if len(means) < 50:
        return None
    plane, inliers = segment_plane(means, distance_m=0.01, towards=means.mean(0) + 10.0 * up)
    if inliers.mean() < min_inlier_fraction or plane[:3] @ up < np.cos(np.deg2rad(20.0)):
        return None
    return plane


def pick_views(
    centre: np.ndarray,  # [3] the part's centre
    camera_positions: np.ndarray | None,  # [C, 3]
    up: np.ndarray,  # [3]
    config: SurfaceConfig,
) -> np.ndarray:  # [V, 3] camera positions
    """Up to ``config.views`` cameras seeing the part from directions far apart.

    Given cameras: farthest-point sampling over their viewing directions, starting with the
    most top-down one (views from under ``min_elevation_deg`` are skipped). Without any: a
    ring at 60° elevation plus one from straight above.
    """
    sin_min = np.sin(np.deg2rad(config.min_elevation_deg))
    if camera_positions is not None and len(camera_positions):
        cams = np.asarray(camera_positions, dtype=np.float64).reshape(-1, 3)
        dirs = unit(cams - centre)
        ok = dirs @ up >= sin_min
        if ok.any():
            cams, dirs = cams[ok], dirs[ok]
        chosen = [int(np.argmax(dirs @ up))]
        far = np.full(len(cams), np.inf)
        while len(chosen) < min(config.views, len(cams)):
            far = np.minimum(far, 1.0 - dirs @ dirs[chosen[-1]])
            far[chosen] = -np.inf
            chosen.append(int(np.argmax(far)))
        return cams[chosen]
    # No cameras: synthesise them round the part (world up, any azimuth).
    a = unit(np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0]))
    b = np.cross(up, a)
    n_ring = max(config.views - 1, 0)
    el = np.deg2rad(60.0)
    dirs = [up]
    for k in range(n_ring):
        az = 2 * np.pi * k / max(n_ring, 1)
        dirs.append(np.cos(el) * (np.cos(az) * a + np.sin(az) * b) + np.sin(el) * up)
    return centre + config.view_distance_m * np.stack(dirs)


def _view(
    eye: np.ndarray,  # [3]
    centre: np.ndarray,  # [3]
    radius_m: float,
    up: np.ndarray,  # [3]
    res: int,
) -> tuple[np.ndarray, np.ndarray]:  # T_world_cam [4, 4], K [3, 3]
    from robot_io.geometry import look_at

    T = look_at(eye, centre, up)
    dist = float(np.linalg.norm(centre - eye))
    half = np.arctan2(radius_m, max(dist - radius_m, 1e-3))
    f = (res / 2.0) / np.tan(half)
    K = np.array([[f, 0.0, res / 2.0], [0.0, f, res / 2.0], [0.0, 0.0, 1.0]])
    return T, K


def _crop_to_box(
    T_world_cam: np.ndarray,  # [4, 4]
    K: np.ndarray,  # [3, 3] of a res x res view
    res: int,
    lo: np.ndarray,  # [3] the region's lower corner (world)
    hi: np.ndarray,  # [3] upper corner
    pad_px: int,
) -> tuple[np.ndarray, int, int]:  # K of the crop [3, 3], width, height
    """The part of a square view that the region's box projects into, plus ``pad_px``
    pixels on each side (same pixels, shifted principal point). Only points inside the box
    are kept, so the rest of the square is rendered for nothing: a long part (a pan's
    handle) fills a third of the square that holds its bounding sphere."""
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    p = (corners - t) @ R
    if np.any(p[:, 2] <= 1e-6):
        return K, res, res
    u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    u0 = int(np.clip(np.floor(u.min()) - pad_px, 0, res))
    u1 = int(np.clip(np.ceil(u.max()) + pad_px, 0, res))
    v0 = int(np.clip(np.floor(v.min()) - pad_px, 0, res))
    v1 = int(np.clip(np.ceil(v.max()) + pad_px, 0, res))
    if u1 - u0 < 8 or v1 - v0 < 8:
        return K, res, res
    Kc = K.copy()
    Kc[0, 2] -= u0
    Kc[1, 2] -= v0
    return Kc, u1 - u0, v1 - v0


def _pixel_rays(K: np.ndarray, H: int, W: int) -> np.ndarray:  # -> [H, W, 3], z = 1
    """Camera-frame rays through the pixel centres, scaled to unit depth."""
    v, u = np.mgrid[0:H, 0:W]
    return np.stack(
        [(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones((H, W))], -1
    )


def _over_table(
    alpha: np.ndarray,  # [H, W] accumulated opacity of the rendered Gaussians
    depth: np.ndarray,  # [H, W] their expected depth (normalised by alpha)
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray,  # [4, 4]
    plane: np.ndarray,  # [4] (n, d), unit normal up
) -> tuple[np.ndarray, np.ndarray]:  # alpha, depth with an opaque table plane behind
    """Composite an opaque plane behind a render: where a pixel's ray meets the plane in
    front of the camera, the remaining transmittance ``1 - alpha`` lands on it, so alpha
    becomes 1 and the depth the blend a table of Gaussians gave."""
    ray = _pixel_rays(K, *alpha.shape)
    n, d = plane[:3], plane[3]
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    denom = ray @ (R.T @ n)  # n · (R ray)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_table = -(n @ t + d) / denom  # camera depth where the ray meets the plane
    hit = np.isfinite(z_table) & (z_table > 0)
    rest = np.where(hit, 1.0 - alpha, 0.0)
    out_alpha = alpha + rest
    blended = depth * alpha + rest * np.where(hit, z_table, 0.0)
    out_depth = np.where(out_alpha > 1e-10, blended / np.maximum(out_alpha, 1e-10), 0.0)
    return out_alpha, out_depth


def _depth_points(
    depth: np.ndarray,  # [H, W] expected z, 0 where nothing
    valid: np.ndarray,  # [H, W] bool
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray,  # [4, 4]
    config: SurfaceConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # points [M,3], normals [M,3], pixel mask [H,W]
    """Back-projected surface pixels with normals from depth differences (camera-facing)."""
    H, W = depth.shape
    z = depth
    P = _pixel_rays(K, H, W) * z[..., None]
    ok = valid & (z > 0)
    # A depth jump to any 4-neighbour marks an edge pixel (its expected depth mixes two
    # surfaces): those are not surface.
    jump = np.zeros_like(ok)
    tol = config.max_depth_jump_fraction * np.where(z > 0, z, np.inf)
    for axis in (0, 1):
        d = np.abs(np.diff(z, axis=axis))
        bad = d > (tol[:-1] if axis == 0 else tol[:, :-1])
        if axis == 0:
            jump[:-1] |= bad
            jump[1:] |= bad
        else:
            jump[:, :-1] |= bad
            jump[:, 1:] |= bad
    ok &= ~jump
    s = config.normal_step_px
    n = np.zeros_like(P)
    has = np.zeros_like(ok)
    if 2 * s < H and 2 * s < W:
        du = P[s:-s, 2 * s :] - P[s:-s, : -2 * s]
        dv = P[2 * s :, s:-s] - P[: -2 * s, s:-s]
        c = np.cross(du, dv)
        nb = ok[s:-s, 2 * s :] & ok[s:-s, : -2 * s] & ok[2 * s :, s:-s] & ok[: -2 * s, s:-s]
        n[s:-s, s:-s] = c
        has[s:-s, s:-s] = nb & (np.linalg.norm(c, axis=-1) > 1e-12)
    keep = ok & has
    p_cam = P[keep]
    n_cam = unit(n[keep])
    flip = np.einsum("ij,ij->i", n_cam, p_cam) > 0  # must face the camera (at the origin)
    n_cam[flip] *= -1.0
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    return p_cam @ R.T + t, n_cam @ R.T, keep


def surface_cloud(
    means: np.ndarray,  # [N, 3]
    quats: np.ndarray,  # [N, 4] wxyz
    log_scales: np.ndarray,  # [N, 3]
    opacities: np.ndarray,  # [N] in (0, 1)
    part_indices: np.ndarray,  # [K] int
    object_indices: np.ndarray | None,  # [L] int
    camera_positions: np.ndarray | None,  # [C, 3]
    table_plane: np.ndarray | None,  # [4]
    up: np.ndarray,  # [3]
    config: SurfaceConfig,
    timings: dict[str, float] | None = None,
) -> SurfaceCloud:
    """The dense labelled surface around the part plus far Gaussian centres (collision)."""
    import torch

    from grasp.normals import normals_from_gaussians
    from splat.raster import rasterize

    timings = {} if timings is None else timings
    t = time.perf_counter()
    n = len(means)
    is_part_g = np.zeros(n, dtype=bool)
    is_part_g[part_indices] = True
    is_obj_g = np.zeros(n, dtype=bool)
    if object_indices is not None:
        is_obj_g[object_indices] = True
    part_pts = means[part_indices]
    lo = part_pts.min(0) - config.dense_margin_m
    hi = part_pts.max(0) + config.dense_margin_m
    centre = (lo + hi) / 2.0
    radius = float(np.linalg.norm(hi - lo)) / 2.0
    sigma = np.exp(log_scales.max(1))
    # Gaussians that can draw into the region (3 σ reach), the ones the views render.
    near = np.all(
        (means >= lo[None] - 3 * sigma[:, None]) & (means <= hi[None] + 3 * sigma[:, None]), 1
    )
    culled = table_plane is not None and config.table_cull_m >= 0
    if culled:
        # The table's Gaussians were most of the compositing work (large footprints), yet
        # they only draw pixels that the table band drops. They are replaced by the plane
        # itself, opaque, behind everything (:func:`_over_table`): the views look down on
        # the table, so it hides nothing above it.
        h_g = means @ table_plane[:3] + table_plane[3]
        near &= (h_g > config.table_cull_m) | is_part_g
    sel = np.flatnonzero(near)
    cams = pick_views(
        centre, camera_positions if config.views_from == "cameras" else None, up, config
    )
    dev = torch.device("cpu")
    f32 = dict(dtype=torch.float32, device=dev)
    g_means = torch.as_tensor(means[sel], **f32)
    g_quats = torch.as_tensor(quats[sel], **f32)
    g_scales = torch.as_tensor(log_scales[sel], **f32)
    g_op = torch.as_tensor(opacities[sel], **f32)
    feats = torch.as_tensor(np.stack([is_part_g[sel], is_obj_g[sel]], 1), **f32)
    colors = torch.zeros(len(sel), 3, **f32)
    timings["surface_setup"] = time.perf_counter() - t

    t = time.perf_counter()
    pts, nrm, part, obj = [], [], [], []
    res = int(
        np.clip(
            np.ceil(2.0 * radius / config.max_pixel_m),
            config.resolution_px,
            max(config.resolution_px, config.max_resolution_px),
        )
    )
    for eye in cams:
        T, K = _view(eye, centre, radius, up, res)
        K, w, h = _crop_to_box(T, K, res, lo, hi, config.normal_step_px + 2)
        out = rasterize(
            g_means,
            g_quats,
            g_scales,
            g_op,
            colors,
            torch.as_tensor(K, **f32),
            torch.as_tensor(np.linalg.inv(T), **f32),
            w,
            h,
            features=feats,
        )
        alpha = out.alpha.numpy().astype(np.float64)
        depth = out.depth.numpy().astype(np.float64)
        feat = out.features.numpy().astype(np.float64)
        if culled:
            alpha, depth = _over_table(alpha, depth, K, T, table_plane)
        share = feat / np.maximum(alpha, 1e-6)[..., None]
        p, nn, keep = _depth_points(depth, alpha >= config.min_alpha, K, T, config)
        inside = np.all((p >= lo) & (p <= hi), axis=1)
        pts.append(p[inside])
        nrm.append(nn[inside])
        part.append(share[keep, 0][inside] >= config.part_threshold)
        obj.append(share[keep, 1][inside] >= config.part_threshold)
    timings["surface_render"] = time.perf_counter() - t

    t = time.perf_counter()
    opaque = opacities >= config.collision_min_opacity
    inside_g = np.all((means >= lo) & (means <= hi), axis=1)
    far_idx = np.flatnonzero(~inside_g & opaque)
    if config.hole_fill_m > 0:
        # Thin geometry (a mug's rim, a wall seen edge-on) renders as edge pixels that the
        # depth-jump filter drops, which left holes that hands slid into (seen: the palm
        # over a mug rim whose nearest surface point was 2 cm away). Gaussians in the region
        # with no rendered point near them stand in for it, as the far ones do.
        cand = np.flatnonzero(inside_g & opaque)
        rendered_pts = np.concatenate(pts) if pts else np.zeros((0, 3))
        if len(cand) and len(rendered_pts):
            from scipy.spatial import cKDTree

            d, _ = cKDTree(rendered_pts).query(means[cand], distance_upper_bound=config.hole_fill_m)
            cand = cand[~np.isfinite(d)]
        far_idx = np.concatenate([far_idx, cand])
    pts.append(means[far_idx])
    nrm.append(normals_from_gaussians(quats[far_idx], log_scales[far_idx]))
    part.append(is_part_g[far_idx])
    obj.append(is_obj_g[far_idx])
    rendered = np.concatenate(
        [np.ones(len(p), bool) for p in pts[:-1]] + [np.zeros(len(far_idx), bool)]
    )
    P, N = np.concatenate(pts), np.concatenate(nrm)
    is_part, is_obj = np.concatenate(part), np.concatenate(obj)
    if table_plane is not None:
        h = P @ table_plane[:3] + table_plane[3]
        keep = (h > config.table_band_m) | (is_part & rendered & (h > config.part_band_m))
        P, N, is_part, is_obj, rendered = (
            P[keep],
            N[keep],
            is_part[keep],
            is_obj[keep],
            rendered[keep],
        )
    timings["surface_merge"] = time.perf_counter() - t
    return SurfaceCloud(P, N, is_part, is_obj, rendered, cams)


def propose_on_scene(
    scene,  # splat.GaussianScene
    part_indices: np.ndarray,  # [K] int indices of the part's Gaussians
    *,
    object_indices: np.ndarray | None = None,  # [L] int, the part's object (labels only)
    camera_positions: np.ndarray | None = None,  # [C, 3] where the scene was seen from
    table_plane: np.ndarray | None = None,  # [4] (a, b, c, d), normal up; None = estimate
    estimate_table: bool = True,  # with table_plane None: find it (False: no table)
    config: GraspConfig = SCENE_GRASP_CONFIG,
    surface: SurfaceConfig = SurfaceConfig(),
    rng: np.random.Generator | None = None,
) -> GraspResult:
    """Antipodal grasps on a part of a Gaussian scene; never raises on empty results.

    The part's surface is rendered from the scene (see the module docstring) and
    ``propose_grasps`` runs on it with every other Gaussian kept for collision.
    ``object_indices`` only labels the rendered cloud (``surface_cloud``'s ``is_object``);
    it does not change the grasps. The views are synthesised round the part (a top view and
    a 60° ring) unless ``surface.views_from`` is ``"cameras"`` and ``camera_positions`` are
    given (see ``SurfaceConfig.views_from``).
    ``timings`` gains the surface stages (``surface_*``); ``counts["part_points"]`` is the
    number of part Gaussians handed in, ``surface_points`` / ``surface_part_points`` the
    rendered surface points (all / on the part) the sampler drew from.
    """
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    means = _np(scene.means)
    n = len(means)
    idx = _indices("part_indices", part_indices, n)
    obj = None if object_indices is None else _indices("object_indices", object_indices, n)
    if camera_positions is not None:
        camera_positions = np.asarray(camera_positions, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(camera_positions)):
            raise ValueError("camera_positions holds NaN or infinite values")
    up = np.asarray(config.up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    counts = {k: 0 for k in STAGES}
    if len(idx) == 0:
        timings["total"] = time.perf_counter() - t_all
        return GraspResult(
            [], "no Gaussians in the part (empty selection)", timings, counts, stage="part"
        )
    t = time.perf_counter()
    if table_plane is None:
        table_plane = estimate_table_plane(means, up) if estimate_table else None
    else:
        table_plane = np.asarray(table_plane, dtype=np.float64).reshape(-1)
        if table_plane.shape != (4,) or not np.all(np.isfinite(table_plane)):
            raise ValueError("table_plane must be 4 finite numbers (a, b, c, d)")
        table_plane = table_plane / np.linalg.norm(table_plane[:3])
    timings["table"] = time.perf_counter() - t
    log_scales, opacities = _np(scene.log_scales), _np(scene.opacities)
    cloud = surface_cloud(
        means,
        _np(scene.quats),
        log_scales,
        opacities,
        idx,
        obj,
        camera_positions,
        table_plane,
        up,
        surface,
        timings,
    )
    result = propose_grasps(
        cloud.points,
        cloud.is_part,
        normals=cloud.normals,
        normals_oriented=True,
        camera_positions=cloud.cameras,
        table_plane=table_plane,
        config=config,
        rng=rng,
    )
    timings.update({k: v for k, v in result.timings.items() if k != "total"})
    grasps = result.grasps
    if grasps and surface.pad_sweep_weight > 0:
        t = time.perf_counter()
        grasps = _rescore_by_pad_sweep(
            means, log_scales, opacities, idx, grasps, table_plane, config, surface
        )
        timings["pad_sweep"] = time.perf_counter() - t
    counts = dict(result.counts)
    # The selection handed in (Gaussians), as ``propose_grasps`` counts its input points;
    # what the sampler drew from is ``surface_part_points``.
    counts["part_points"] = len(idx)
    counts["surface_points"] = int(cloud.rendered.sum())
    counts["surface_part_points"] = int((cloud.rendered & cloud.is_part).sum())
    reason, stage, tip = result.reason, result.stage, result.suggestion
    if reason is not None and counts["surface_part_points"] == 0:
        reason = (
            f"the part's {len(idx)} Gaussians render no surface (too faint or hidden in every "
            f"view: a pixel needs an opacity of {surface.min_alpha:g}, SurfaceConfig.min_alpha)"
        )
        stage, tip = "surface", None
    timings["total"] = time.perf_counter() - t_all
    return GraspResult(grasps, reason, timings, counts, stage=stage, suggestion=tip)


def _rescore_by_pad_sweep(
    means: np.ndarray,  # [N, 3]
    log_scales: np.ndarray,  # [N, 3]
    opacities: np.ndarray,  # [N]
    part_idx: np.ndarray,  # [K] int
    grasps: list,
    table_plane: np.ndarray | None,  # [4]
    config: GraspConfig,
    surface: SurfaceConfig,
) -> list:
    """The grasps with the pads' sweep term in their score, best first (see
    ``SurfaceConfig.pad_sweep_weight``)."""
    from grasp.pad_sweep import pad_sweep_mass

    sigma = np.exp(log_scales.max(1))
    keep = opacities >= surface.pad_sweep_min_opacity
    keep[part_idx] = False
    if table_plane is not None:
        # The table is the plane test's, exactly; its Gaussians would count as obstacles.
        keep &= means @ table_plane[:3] + table_plane[3] > surface.table_band_m
    # Only what a pad can reach: near the hands' centres.
    centres = np.stack([g.T_world_grasp[:3, 3] for g in grasps])
    reach = config.gripper.max_opening_m + 3 * float(sigma.max(initial=0.0))
    lo, hi = centres.min(0) - reach, centres.max(0) + reach
    keep &= np.all((means >= lo) & (means <= hi), axis=1)
    mass = pad_sweep_mass(
        np.stack([g.T_world_grasp for g in grasps]),
        np.stack([g.contacts for g in grasps]),
        means[keep],
        sigma[keep],
        opacities[keep],
        gripper=config.gripper,
        contact_tolerance_m=config.contact_tolerance_m,
        sigmas=surface.pad_sweep_sigmas,
    ).max(1)
    clear = 1.0 - np.minimum(1.0, mass / surface.pad_sweep_full_mass)
    w_hand = sum(config.score_weights())
    w = surface.pad_sweep_weight
    scores = [(g.score * w_hand + w * c) / (w_hand + w) for g, c in zip(grasps, clear, strict=True)]
    order = sorted(range(len(grasps)), key=lambda i: -scores[i])  # stable: ties keep rank
    return [
        replace(
            grasps[i],
            score=float(scores[i]),
            terms={**grasps[i].terms, "clearance": float(clear[i])},
            weights={**grasps[i].weights, "clearance": float(w)},
        )
        for i in order
    ]


def _np(t) -> np.ndarray:
    if hasattr(t, "detach"):
        t = t.detach().cpu().numpy()
    return np.asarray(t, dtype=np.float64)


def _indices(name: str, a, n: int) -> np.ndarray:
    a = _np(a) if hasattr(a, "detach") else np.asarray(a)
    if a.dtype == bool:
        if a.shape != (n,):
            raise ValueError(f"{name}: a bool mask must be [{n}], got {a.shape}")
        return np.flatnonzero(a)
    a = np.asarray(a).reshape(-1)
    if a.size == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.issubdtype(a.dtype, np.integer):
        if np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise ValueError(f"{name} must be integer indices, got dtype {a.dtype}")
    if a.min() < 0 or a.max() >= n:
        raise ValueError(f"{name} must lie in [0, {n}), got [{a.min()}, {a.max()}]")
    return np.unique(a.astype(np.int64))
