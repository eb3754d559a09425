"""CPU fast path: the torch backend's maths as numba kernels (optional dependency).

Same semantics as ``project.py`` + ``pairs.py`` + ``composite.py`` (and so as gsplat 1.5),
but each stage is one compiled loop instead of dozens of full-length tensor passes:

- ``project``: EWA projection per Gaussian with a hand-written backward (the chain rule of
  ``project_gaussians``; gradients flow to means, quaternions and log-scales, not to the
  camera: with a camera that requires grad the caller keeps the autograd projection).
- ``composite``: exact per-pixel pair lists (the ellipse rows of ``pairs.py``, counted and
  filled per band of rows in parallel, Gaussians visited front to back so each pixel's
  list is already depth-sorted), front-to-back compositing per pixel, and the 3DGS
  backward per pixel (front to back again: what lies behind a pair is the pixel's total
  minus its running prefix), each thread accumulating per-Gaussian gradients into its own
  buffer, summed afterwards (no atomics, deterministic for a given thread count).

``render_numba`` runs both, and the depth normalisation, as one autograd step with numpy
between the kernels (no torch op on the way: each woke torch's thread pool, which on busy
cores cost more than the kernels); with camera gradients, ``rasterize`` keeps autograd's
projection and calls ``composite_numba``, on the same numpy cores.

All arithmetic is float64 inside the kernels whatever the input dtype; results are cast
back. Kernels are compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import functools
import math
import os
import threading

import numpy as np
import torch
from torch import Tensor

from splat.raster.config import RasterConfig
from splat.raster.project import Projected

try:  # numba is optional: without it the torch backend is the CPU path
    import numba
    from numba import njit, prange

    NUMBA_IMPORT_ERROR: str | None = None
except ImportError as e:  # pragma: no cover - exercised only without numba
    numba = None
    NUMBA_IMPORT_ERROR = str(e)

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f

        return wrap(args[0]) if args and callable(args[0]) else wrap

    prange = range  # type: ignore[assignment]

if numba is not None and "NUMBA_THREADING_LAYER" not in os.environ:
    # Measured here: OpenMP's pool (a second libgomp beside torch's) spins between kernels
    # and steals the core the next torch op needs, costing ~15 ms a frame on 2 cores;
    # the workqueue layer sleeps. It is not re-entrant, hence _LOCK around every launch.
    numba.config.THREADING_LAYER = "workqueue"
_LOCK = threading.Lock()

_MARGIN_PX = 1e-3  # as pairs._MARGIN_PX
_DET_MIN = 1e-10  # as project_gaussians' det clamp
_NORM_EPS = 1e-12  # F.normalize's eps
_NP_DTYPE = {torch.float64: np.float64, torch.float32: np.float32, torch.float16: np.float16}


def numba_unavailable_reason() -> str | None:
    """Why the numba backend cannot run (None when it can)."""
    if NUMBA_IMPORT_ERROR is not None:
        return f"numba is not importable ({NUMBA_IMPORT_ERROR}); pip install numba"
    return None


def _locked(f):
    @functools.wraps(f)
    def run(*args):
        with _LOCK:
            return f(*args)

    return run


def _set_threads() -> int:
    n = max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))
    if numba.get_num_threads() != n:
        numba.set_num_threads(n)
    return n


def _np64(t: Tensor) -> np.ndarray:
    return np.ascontiguousarray(_np(t), dtype=np.float64)


def _np(t: Tensor) -> np.ndarray:
    # numpy's conversions run on the calling thread; torch's wake its pool, which on busy
    # cores costs a scheduler tick per call (measured here: 5-20 ms per op, two threads,
    # load 4).
    return t.detach().numpy()


def _torch(a: np.ndarray, dtype: torch.dtype) -> Tensor:
    if dtype not in _NP_DTYPE:  # bfloat16: numpy has none
        return torch.from_numpy(a).to(dtype)
    return torch.from_numpy(np.ascontiguousarray(a, dtype=_NP_DTYPE[dtype]))


# --------------------------------------------------------------------------- projection


@njit(cache=True, inline="always")
def _to_camera(Rv, tv, means, i):
    """Gaussian ``i``'s centre in the camera frame: ``Rv @ means[i] + tv``."""
    x = Rv[0, 0] * means[i, 0] + Rv[0, 1] * means[i, 1] + Rv[0, 2] * means[i, 2] + tv[0]
    y = Rv[1, 0] * means[i, 0] + Rv[1, 1] * means[i, 1] + Rv[1, 2] * means[i, 2] + tv[1]
    z = Rv[2, 0] * means[i, 0] + Rv[2, 1] * means[i, 1] + Rv[2, 2] * means[i, 2] + tv[2]
    return x, y, z


@njit(cache=True, inline="always")
def _unit_quat_rotmat(quats, i, Rq):
    """Writes the rotation of quaternion ``i`` (wxyz, normalised) into ``Rq`` [3, 3];
    returns its raw norm and the unit components."""
    n_raw = math.sqrt(quats[i, 0] ** 2 + quats[i, 1] ** 2 + quats[i, 2] ** 2 + quats[i, 3] ** 2)
    n = max(n_raw, _NORM_EPS)
    qw, qx, qy, qz = quats[i, 0] / n, quats[i, 1] / n, quats[i, 2] / n, quats[i, 3] / n
    Rq[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    Rq[0, 1] = 2 * (qx * qy - qw * qz)
    Rq[0, 2] = 2 * (qx * qz + qw * qy)
    Rq[1, 0] = 2 * (qx * qy + qw * qz)
    Rq[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    Rq[1, 2] = 2 * (qy * qz - qw * qx)
    Rq[2, 0] = 2 * (qx * qz - qw * qy)
    Rq[2, 1] = 2 * (qy * qz + qw * qx)
    Rq[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    return n_raw, qw, qx, qy, qz


@njit(cache=True, parallel=True)
def _project_fwd(
    means, quats, log_scales, opac, Rv, tv, cam, width, height, cfg, m2d, con, dep, rad
):
    # cam = (fx, fy, cx, cy); cfg = (eps2d, near, far, thr, extent_sigmas, max_radius or -1)
    fx, fy, cx, cy = cam[0], cam[1], cam[2], cam[3]
    eps2d, near, far, thr, ext_sig, max_r = cfg[0], cfg[1], cfg[2], cfg[3], cfg[4], cfg[5]
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    lxp = (width - cx) / fx + 0.3 * tan_fovx
    lxn = cx / fx + 0.3 * tan_fovx
    lyp = (height - cy) / fy + 0.3 * tan_fovy
    lyn = cy / fy + 0.3 * tan_fovy
    for i in prange(means.shape[0]):
        x, y, z = _to_camera(Rv, tv, means, i)
        Rq = np.empty((3, 3))
        _unit_quat_rotmat(quats, i, Rq)
        # P = Rv Rq diag(s); cov_c = P Pᵀ
        P = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                P[r, c] = (
                    Rv[r, 0] * Rq[0, c] + Rv[r, 1] * Rq[1, c] + Rv[r, 2] * Rq[2, c]
                ) * math.exp(log_scales[i, c])
        zs = z if z > near else near
        rz = 1.0 / zs
        tx = zs * min(max(x * rz, -lxn), lxp)
        ty = zs * min(max(y * rz, -lyn), lyp)
        J00, J02 = fx * rz, -fx * tx * rz * rz
        J11, J12 = fy * rz, -fy * ty * rz * rz
        # rows of J P: (J P)[0] = J00 P[0] + J02 P[2]; (J P)[1] = J11 P[1] + J12 P[2]
        a0 = J00 * P[0, 0] + J02 * P[2, 0]
        a1 = J00 * P[0, 1] + J02 * P[2, 1]
        a2 = J00 * P[0, 2] + J02 * P[2, 2]
        b0 = J11 * P[1, 0] + J12 * P[2, 0]
        b1 = J11 * P[1, 1] + J12 * P[2, 1]
        b2 = J11 * P[1, 2] + J12 * P[2, 2]
        c00 = a0 * a0 + a1 * a1 + a2 * a2 + eps2d
        c11 = b0 * b0 + b1 * b1 + b2 * b2 + eps2d
        c01 = a0 * b0 + a1 * b1 + a2 * b2
        det = c00 * c11 - c01 * c01
        ds = max(det, _DET_MIN)
        mx = fx * x * rz + cx
        my = fy * y * rz + cy
        m2d[i, 0] = mx
        m2d[i, 1] = my
        con[i, 0] = c11 / ds
        con[i, 1] = -c01 / ds
        con[i, 2] = c00 / ds
        dep[i] = z
        o = max(opac[i], thr)
        extend = min(math.sqrt(2.0 * math.log(o / thr)), ext_sig)
        rx = math.ceil(extend * math.sqrt(max(c00, 0.0)))
        ry = math.ceil(extend * math.sqrt(max(c11, 0.0)))
        if max_r > 0:
            rx = min(rx, max_r)
            ry = min(ry, max_r)
        keep = (
            det > 0
            and z >= near
            and z <= far
            and opac[i] >= thr
            and rx > 0
            and ry > 0
            and mx + rx > 0
            and mx - rx < width
            and my + ry > 0
            and my - ry < height
            and math.isfinite(mx)
            and math.isfinite(my)
        )
        rad[i, 0] = int(rx) if keep else 0
        rad[i, 1] = int(ry) if keep else 0


@njit(cache=True, parallel=True)
def _project_bwd(
    means,
    quats,
    log_scales,
    Rv,
    tv,
    cam,
    width,
    height,
    cfg,
    g_m2d,
    g_con,
    g_dep,
    g_means,
    g_quats,
    g_ls,
):
    fx, fy, cx, cy = cam[0], cam[1], cam[2], cam[3]
    eps2d, near = cfg[0], cfg[1]
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    lxp = (width - cx) / fx + 0.3 * tan_fovx
    lxn = cx / fx + 0.3 * tan_fovx
    lyp = (height - cy) / fy + 0.3 * tan_fovy
    lyn = cy / fy + 0.3 * tan_fovy
    for i in prange(means.shape[0]):
        gmx, gmy = g_m2d[i, 0], g_m2d[i, 1]
        gc0, gc1, gc2, gdz = g_con[i, 0], g_con[i, 1], g_con[i, 2], g_dep[i]
        if gmx == 0 and gmy == 0 and gc0 == 0 and gc1 == 0 and gc2 == 0 and gdz == 0:
            for k in range(3):
                g_means[i, k] = 0.0
                g_ls[i, k] = 0.0
            for k in range(4):
                g_quats[i, k] = 0.0
            continue
        # ---- recompute the forward
        x, y, z = _to_camera(Rv, tv, means, i)
        Rq = np.empty((3, 3))
        n_raw, qw, qx, qy, qz = _unit_quat_rotmat(quats, i, Rq)
        n = max(n_raw, _NORM_EPS)
        s = np.empty(3)
        for c in range(3):
            s[c] = math.exp(log_scales[i, c])
        RR = np.empty((3, 3))  # Rv Rq
        P = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                RR[r, c] = Rv[r, 0] * Rq[0, c] + Rv[r, 1] * Rq[1, c] + Rv[r, 2] * Rq[2, c]
                P[r, c] = RR[r, c] * s[c]
        zs = z if z > near else near
        rz = 1.0 / zs
        ux = x * rz
        uy = y * rz
        tx = zs * min(max(ux, -lxn), lxp)
        ty = zs * min(max(uy, -lyn), lyp)
        J = np.zeros((2, 3))
        J[0, 0], J[0, 2] = fx * rz, -fx * tx * rz * rz
        J[1, 1], J[1, 2] = fy * rz, -fy * ty * rz * rz
        JP = np.empty((2, 3))
        for r in range(2):
            for c in range(3):
                JP[r, c] = J[r, 0] * P[0, c] + J[r, 1] * P[1, c] + J[r, 2] * P[2, c]
        A = JP[0, 0] ** 2 + JP[0, 1] ** 2 + JP[0, 2] ** 2 + eps2d
        C = JP[1, 0] ** 2 + JP[1, 1] ** 2 + JP[1, 2] ** 2 + eps2d
        B = JP[0, 0] * JP[1, 0] + JP[0, 1] * JP[1, 1] + JP[0, 2] * JP[1, 2]
        det = A * C - B * B
        d = max(det, _DET_MIN)
        # ---- conic = (C, -B, A) / d
        gA = gc2 / d
        gC = gc0 / d
        gB = -gc1 / d
        if det >= _DET_MIN:
            gd = -(gc0 * C - gc1 * B + gc2 * A) / (d * d)
            gA += gd * C
            gC += gd * A
            gB += -2.0 * B * gd
        G2 = np.empty((2, 2))
        G2[0, 0], G2[0, 1], G2[1, 0], G2[1, 1] = gA, 0.5 * gB, 0.5 * gB, gC
        # ---- cov2d = J cov_c Jᵀ with cov_c = P Pᵀ
        covc = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                covc[r, c] = P[r, 0] * P[c, 0] + P[r, 1] * P[c, 1] + P[r, 2] * P[c, 2]
        G2J = np.empty((2, 3))
        for r in range(2):
            for c in range(3):
                G2J[r, c] = G2[r, 0] * J[0, c] + G2[r, 1] * J[1, c]
        gJ = np.empty((2, 3))  # 2 G2 J cov_c
        for r in range(2):
            for c in range(3):
                gJ[r, c] = 2.0 * (
                    G2J[r, 0] * covc[0, c] + G2J[r, 1] * covc[1, c] + G2J[r, 2] * covc[2, c]
                )
        gcov = np.empty((3, 3))  # Jᵀ G2 J
        for r in range(3):
            for c in range(3):
                gcov[r, c] = J[0, r] * G2J[0, c] + J[1, r] * G2J[1, c]
        gP = np.empty((3, 3))  # 2 gcov P
        for r in range(3):
            for c in range(3):
                gP[r, c] = 2.0 * (
                    gcov[r, 0] * P[0, c] + gcov[r, 1] * P[1, c] + gcov[r, 2] * P[2, c]
                )
        # P = Rv Rq diag(s): gRq = Rvᵀ gP diag(s); gs_c = sum_r (Rv Rq)[r, c] gP[r, c]
        G = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                G[r, c] = (Rv[0, r] * gP[0, c] + Rv[1, r] * gP[1, c] + Rv[2, r] * gP[2, c]) * s[c]
        for c in range(3):
            g_ls[i, c] = (RR[0, c] * gP[0, c] + RR[1, c] * gP[1, c] + RR[2, c] * gP[2, c]) * s[c]
        gw = 2 * (
            -qz * G[0, 1] + qy * G[0, 2] + qz * G[1, 0] - qx * G[1, 2] - qy * G[2, 0] + qx * G[2, 1]
        )
        gx = 2 * (
            qy * G[0, 1]
            + qz * G[0, 2]
            + qy * G[1, 0]
            - 2 * qx * G[1, 1]
            - qw * G[1, 2]
            + qz * G[2, 0]
            + qw * G[2, 1]
            - 2 * qx * G[2, 2]
        )
        gy = 2 * (
            -2 * qy * G[0, 0]
            + qx * G[0, 1]
            + qw * G[0, 2]
            + qx * G[1, 0]
            + qz * G[1, 2]
            - qw * G[2, 0]
            + qz * G[2, 1]
            - 2 * qy * G[2, 2]
        )
        gz = 2 * (
            -2 * qz * G[0, 0]
            - qw * G[0, 1]
            + qx * G[0, 2]
            + qw * G[1, 0]
            - 2 * qz * G[1, 1]
            + qy * G[1, 2]
            + qx * G[2, 0]
            + qy * G[2, 1]
        )
        if n_raw > _NORM_EPS:
            dot = qw * gw + qx * gx + qy * gy + qz * gz
            g_quats[i, 0] = (gw - qw * dot) / n
            g_quats[i, 1] = (gx - qx * dot) / n
            g_quats[i, 2] = (gy - qy * dot) / n
            g_quats[i, 3] = (gz - qz * dot) / n
        else:
            g_quats[i, 0] = gw / n
            g_quats[i, 1] = gx / n
            g_quats[i, 2] = gy / n
            g_quats[i, 3] = gz / n
        # ---- J and the mean
        g_rz = (
            gJ[0, 0] * fx
            + gJ[1, 1] * fy
            - 2.0 * gJ[0, 2] * fx * tx * rz
            - 2.0 * gJ[1, 2] * fy * ty * rz
            + gmx * fx * x
            + gmy * fy * y
        )
        g_tx = -gJ[0, 2] * fx * rz * rz
        g_ty = -gJ[1, 2] * fy * rz * rz
        g_x = gmx * fx * rz
        g_y = gmy * fy * rz
        g_zs = g_tx * min(max(ux, -lxn), lxp) + g_ty * min(max(uy, -lyn), lyp)
        if -lxn < ux < lxp:
            g_x += g_tx * zs * rz
            g_rz += g_tx * zs * x
        if -lyn < uy < lyp:
            g_y += g_ty * zs * rz
            g_rz += g_ty * zs * y
        g_zs += -g_rz * rz * rz
        g_z = gdz + (g_zs if z > near else 0.0)
        for k in range(3):
            g_means[i, k] = Rv[0, k] * g_x + Rv[1, k] * g_y + Rv[2, k] * g_z


def _project_arrays(m, q, ls, o, Kd, Td, width, height, config):
    """The compiled projection on float64 arrays: (m2d [N,2], con [N,3], dep [N],
    rad [N,2] int32, state for :func:`_project_grads`)."""
    N = m.shape[0]
    Rv, tv = np.ascontiguousarray(Td[:3, :3]), np.ascontiguousarray(Td[:3, 3])
    cam = np.array([Kd[0, 0], Kd[1, 1], Kd[0, 2], Kd[1, 2]])
    max_r = -1.0 if config.max_radius_px is None else float(math.ceil(config.max_radius_px))
    cfg = np.array(
        [config.eps2d, config.near, config.far, config.alpha_threshold, config.extent_sigmas, max_r]
    )
    m2d = np.empty((N, 2))
    con = np.empty((N, 3))
    dep = np.empty(N)
    rad = np.empty((N, 2), dtype=np.int32)
    _project_fwd(m, q, ls, o, Rv, tv, cam, width, height, cfg, m2d, con, dep, rad)
    return m2d, con, dep, rad, (m, q, ls, Rv, tv, cam, width, height, cfg)


def _project_grads(state, g_m2d, g_con, g_dep):
    """Gradients (means [N,3], quats [N,4], log-scales [N,3]) from those of the
    projection's outputs, all float64 arrays."""
    m, q, ls, Rv, tv, cam, width, height, cfg = state
    N = m.shape[0]
    gm, gq, gl = np.empty((N, 3)), np.empty((N, 4)), np.empty((N, 3))
    _project_bwd(m, q, ls, Rv, tv, cam, width, height, cfg, g_m2d, g_con, g_dep, gm, gq, gl)
    return gm, gq, gl


class _Project(torch.autograd.Function):
    @staticmethod
    @_locked
    def forward(ctx, means, quats, log_scales, opacities, K, T, width, height, config):
        _set_threads()
        arrays = (_np64(t) for t in (means, quats, log_scales, opacities, K, T))
        m2d, con, dep, rad, ctx.state = _project_arrays(*arrays, width, height, config)
        radii = torch.from_numpy(rad)
        ctx.mark_non_differentiable(radii)
        dt = means.dtype
        return _torch(m2d, dt), _torch(con, dt), _torch(dep, dt), radii

    @staticmethod
    @_locked
    def backward(ctx, g_m2d, g_con, g_dep, _g_radii):
        _set_threads()
        N = ctx.state[0].shape[0]

        def arr(g, shape):
            return np.zeros(shape) if g is None else _np64(g)

        grads = _project_grads(ctx.state, arr(g_m2d, (N, 2)), arr(g_con, (N, 3)), arr(g_dep, (N,)))
        dt = g_m2d.dtype if g_m2d is not None else torch.float64
        return (*(_torch(a, dt) for a in grads), None, None, None, None, None, None)


def project_numba(
    means: Tensor,
    quats: Tensor,
    log_scales: Tensor,
    opacities: Tensor,
    K: Tensor,
    T_cam_world: Tensor,
    width: int,
    height: int,
    config: RasterConfig,
) -> Projected:
    """``project_gaussians`` with compiled forward and backward (no camera gradients)."""
    m2d, con, dep, radii = _Project.apply(
        means, quats, log_scales, opacities, K, T_cam_world, width, height, config
    )
    return Projected(means2d=m2d, conics=con, depths=dep, radii=radii)


# --------------------------------------------------------------------------- compositing


@njit(cache=True)
def _rows(par, rad, r, thr, height):
    # The y-range of pixel rows rank r can reach (as pairs.build_pairs), plus its s_max/det.
    a, b, c = par[r, 2], par[r, 3], par[r, 4]
    s_max = max(math.log(par[r, 5] / thr), 0.0)
    det = max(a * c - b * b, 1e-20)
    ey = min(math.sqrt(2.0 * s_max * a / det) + _MARGIN_PX, rad[r, 1])
    y0 = max(math.ceil(par[r, 1] - ey - 0.5), 0.0)
    y1 = min(math.floor(par[r, 1] + ey - 0.5), height - 1.0)
    return int(y0), int(y1), s_max, det


@njit(cache=True)
def _cols(par, rad, r, iy, s_max, det, width):
    mx, a, b = par[r, 0], par[r, 2], par[r, 3]
    dy = iy + 0.5 - par[r, 1]
    half = math.sqrt(max(2.0 * a * s_max - det * dy * dy, 0.0)) / a
    centre = mx - b * dy / a
    lo = max(centre - half - _MARGIN_PX, mx - rad[r, 0])
    hi = min(centre + half + _MARGIN_PX, mx + rad[r, 0])
    x0 = max(math.ceil(lo - 0.5), 0.0)
    x1 = min(math.floor(hi - 0.5), width - 1.0)
    return int(x0), int(x1)


@njit(cache=True, parallel=True)
def _build_pairs(par, rad, slot, thr, width, height, n_bands):
    # par [V, >=6] ranked front to back, slot [V] where rank r's row lives in the composite's
    # table; returns CSR offsets [P + 1] and the slot of each pair [M] (int32), each pixel's
    # run front to back.
    V = par.shape[0]
    y0s = np.empty(V, dtype=np.int64)
    n_rows = np.empty(V, dtype=np.int64)
    for r in prange(V):
        y0, y1, _, _ = _rows(par, rad, r, thr, height)
        y0s[r] = y0
        n_rows[r] = max(y1 - y0 + 1, 0)
    seg = np.empty(V + 1, dtype=np.int64)
    seg[0] = 0
    seg[1:] = np.cumsum(n_rows)
    xs = np.empty((seg[V], 2), dtype=np.int32)  # per (Gaussian, row): first and last column
    for r in prange(V):
        _, _, s_max, det = _rows(par, rad, r, thr, height)
        for j in range(n_rows[r]):
            x0, x1 = _cols(par, rad, r, y0s[r] + j, s_max, det, width)
            xs[seg[r] + j, 0] = x0
            xs[seg[r] + j, 1] = x1
    band = (height + n_bands - 1) // n_bands
    # Pairs per pixel: +1 where a row interval starts, -1 past its end, then a running sum
    # along each row (O(intervals + pixels), not O(pairs)).
    diff = np.zeros((height, width + 1), dtype=np.int64)
    for k in prange(n_bands):
        lo_row, hi_row = k * band, min((k + 1) * band, height) - 1
        for r in range(V):
            ya, yb = max(y0s[r], lo_row), min(y0s[r] + n_rows[r] - 1, hi_row)
            for iy in range(ya, yb + 1):
                j = seg[r] + iy - y0s[r]
                if xs[j, 1] >= xs[j, 0]:
                    diff[iy, xs[j, 0]] += 1
                    diff[iy, xs[j, 1] + 1] -= 1
    counts = np.zeros(width * height + 1, dtype=np.int64)
    for iy in prange(height):
        run = 0
        for ix in range(width):
            run += diff[iy, ix]
            counts[iy * width + ix + 1] = run
    crow = np.cumsum(counts)
    ids = np.empty(crow[-1], dtype=np.int32)
    cursor = crow[:-1].copy()
    for k in prange(n_bands):
        lo_row, hi_row = k * band, min((k + 1) * band, height) - 1
        for r in range(V):
            ya, yb = max(y0s[r], lo_row), min(y0s[r] + n_rows[r] - 1, hi_row)
            sr = slot[r]
            for iy in range(ya, yb + 1):
                j = seg[r] + iy - y0s[r]
                base = iy * width
                for ix in range(xs[j, 0], xs[j, 1] + 1):
                    ids[cursor[base + ix]] = sr
                    cursor[base + ix] += 1
    return crow, ids


@njit(cache=True)
def _balanced_blocks(crow, n_blocks):
    # Pixel ranges [bounds[k], bounds[k + 1]) holding about equal numbers of pairs.
    P = crow.shape[0] - 1
    bounds = np.empty(n_blocks + 1, dtype=np.int64)
    bounds[0] = 0
    total = crow[P]
    for k in range(1, n_blocks):
        bounds[k] = min(max(np.searchsorted(crow, total * k // n_blocks), bounds[k - 1]), P)
    bounds[n_blocks] = P
    return bounds


@njit(cache=True, parallel=True)
def _composite_fwd(par, crow, ranks, width, bounds, thr, max_alpha, cutoff, out, acc, last, gauss):
    # gauss [M]: exp(-sigma) of each pair up to the pixel's stop (0 where sigma < 0), so
    # the backward streams it instead of calling exp again.
    C = out.shape[1]
    for blk in prange(bounds.shape[0] - 1):
        for p in range(bounds[blk], bounds[blk + 1]):
            px = p % width + 0.5
            py = p // width + 0.5
            T = 1.0
            stop = crow[p + 1]
            for k in range(crow[p], crow[p + 1]):
                r = ranks[k]
                dx = px - par[r, 0]
                dy = py - par[r, 1]
                sigma = 0.5 * (par[r, 2] * dx * dx + par[r, 4] * dy * dy) + par[r, 3] * dx * dy
                if sigma < 0:
                    gauss[k] = 0.0
                    continue
                g = math.exp(-sigma)
                gauss[k] = g
                alpha = min(par[r, 5] * g, max_alpha)
                if alpha < thr:
                    continue
                nT = T * (1.0 - alpha)
                if nT <= cutoff:
                    stop = k
                    break
                w = alpha * T
                for ch in range(C):
                    out[p, ch] += w * par[r, 6 + ch]
                T = nT
            acc[p] = 1.0 - T
            last[p] = stop


@njit(cache=True, parallel=True)
def _composite_bwd(
    par, crow, ranks, last, gauss, width, bounds, thr, max_alpha, out, acc, g_out, g_sum, grads
):
    # grads [n_blocks, V, 6 + C]: per-block sums, reduced by the caller.
    C = out.shape[1]
    for blk in prange(bounds.shape[0] - 1):
        G = grads[blk]
        for p in range(bounds[blk], bounds[blk + 1]):
            px = p % width + 0.5
            py = p // width + 0.5
            gs = g_sum[p]
            total = gs * acc[p]
            for ch in range(C):
                total += g_out[p, ch] * out[p, ch]
            T = 1.0
            prefix = 0.0
            for k in range(crow[p], last[p]):
                r = ranks[k]
                dx = px - par[r, 0]
                dy = py - par[r, 1]
                g = gauss[k]
                raw = par[r, 5] * g
                alpha = min(raw, max_alpha)
                if alpha < thr:
                    continue
                w = alpha * T
                q = gs
                for ch in range(C):
                    q += g_out[p, ch] * par[r, 6 + ch]
                    G[r, 6 + ch] += w * g_out[p, ch]
                prefix += q * w
                if raw <= max_alpha:
                    g_alpha = q * T - (total - prefix) / (1.0 - alpha)
                    g_sigma = -g_alpha * alpha
                    a, b, c = par[r, 2], par[r, 3], par[r, 4]
                    G[r, 0] -= g_sigma * (a * dx + b * dy)
                    G[r, 1] -= g_sigma * (b * dx + c * dy)
                    G[r, 2] += 0.5 * g_sigma * dx * dx
                    G[r, 3] += g_sigma * dx * dy
                    G[r, 4] += 0.5 * g_sigma * dy * dy
                    G[r, 5] += g_alpha * g
                T *= 1.0 - alpha


@njit(cache=True, parallel=True)
def _reduce_blocks(grads, out):
    n_blocks, V, K = grads.shape
    for r in prange(V):
        for j in range(K):
            s = 0.0
            for blk in range(n_blocks):
                s += grads[blk, r, j]
            out[r, j] = s


def _spatial_order(par: np.ndarray, width: int, height: int, tile: int = 8) -> np.ndarray:
    tw, th = -(-width // tile), -(-height // tile)
    kx = np.clip(np.floor(par[:, 0] / tile), 0, tw - 1).astype(np.int64)
    ky = np.clip(np.floor(par[:, 1] / tile), 0, th - 1).astype(np.int64)
    key = ky * tw + kx
    # numpy's stable sort of 16-bit keys is a radix sort: ~10x its merge sort of int64s
    return np.argsort(key.astype(np.uint16) if tw * th <= 1 << 16 else key, kind="stable")


def _front_to_back(dep: np.ndarray, rad: np.ndarray) -> np.ndarray:
    # The visible Gaussians' indices by depth (stable, as the torch backend sorts).
    visible = np.flatnonzero(rad[:, 0] > 0)
    d = dep[visible]
    if d.dtype == np.float32 and d.shape[0] < 1 << 32 and bool((d > 0).all()):
        # Positive floats sort as their bits; the index below them makes every key unique,
        # so numpy's (vectorised, unstable) sort of them is a stable sort by depth.
        key = d.view(np.uint32).astype(np.uint64) << np.uint64(32)
        key |= np.arange(d.shape[0], dtype=np.uint64)
        return visible[(np.sort(key) & np.uint64(0xFFFFFFFF)).astype(np.int64)]
    return visible[np.argsort(d, kind="stable")]


def _composite_arrays(ranked, rad, width, height, config):
    """Pairs and front-to-back compositing of ``ranked`` [V, 6 + C] (means2d, conics,
    opacity, channels; float64, front to back, V > 0) with radii ``rad`` [V, 2]:
    (out [P, C] over black, acc [P], state for :func:`_composite_grads`)."""
    n_threads = _set_threads()
    n_pix = width * height
    # The compositing table is laid out in screen-tile order, so the Gaussians that
    # neighbouring pixels read sit close in memory (a depth-ordered table is scattered).
    sp = _spatial_order(ranked, width, height)
    slot = np.empty_like(sp, dtype=np.int32)
    slot[sp] = np.arange(sp.shape[0], dtype=np.int32)
    par = np.ascontiguousarray(ranked[sp])
    n_bands = max(1, min(height, 8 * n_threads))
    crow, ranks = _build_pairs(ranked, rad, slot, config.alpha_threshold, width, height, n_bands)
    C = ranked.shape[1] - 6
    n_blocks = n_threads if crow[-1] > 0 else 1
    bounds = _balanced_blocks(crow, n_blocks)
    out = np.zeros((n_pix, C))
    acc = np.empty(n_pix)
    last = np.empty(n_pix, dtype=np.int64)
    gauss = np.empty(ranks.shape[0])
    _composite_fwd(
        par,
        crow,
        ranks,
        width,
        bounds,
        config.alpha_threshold,
        config.max_alpha,
        config.transmittance_cutoff,
        out,
        acc,
        last,
        gauss,
    )
    return out, acc, (par, sp, crow, ranks, last, gauss, bounds, out, acc, width, config)


def _composite_grads(state, g_out, g_sum):
    """Gradients [V, 6 + C] of the ranked table from ``g_out`` [P, C] (of the composite
    over black) and ``g_sum`` [P] (of the accumulated alpha), float64."""
    par, sp, crow, ranks, last, gauss, bounds, out, acc, width, config = state
    V, K = par.shape
    n_blocks = bounds.shape[0] - 1
    grads = np.zeros((n_blocks, V, K))
    _composite_bwd(
        par,
        crow,
        ranks,
        last,
        gauss,
        width,
        bounds,
        config.alpha_threshold,
        config.max_alpha,
        out,
        acc,
        g_out,
        g_sum,
        grads,
    )
    if n_blocks > 1:
        g_par = np.empty((V, K))
        _reduce_blocks(grads, g_par)
    else:
        g_par = grads[0]
    g_ranked = np.empty_like(g_par)
    g_ranked[sp] = g_par
    return g_ranked


class _Composite(torch.autograd.Function):
    @staticmethod
    @_locked
    def forward(
        ctx, means2d, conics, opacities, channels, background, order, radii, width, height, config
    ):
        o = order.numpy()
        cols = (means2d, conics, opacities[:, None], channels)
        ranked = np.concatenate([_np(t)[o] for t in cols], axis=1, dtype=np.float64)
        out, acc, ctx.state = _composite_arrays(ranked, radii.numpy()[o], width, height, config)
        ctx.meta = (o, means2d.shape[0])
        ctx.save_for_backward(background)
        dt = means2d.dtype
        if background is not None:
            out = out + (1.0 - acc)[:, None] * _np(background)
        return _torch(out, dt), _torch(acc, dt)

    @staticmethod
    @_locked
    def backward(ctx, g_out, g_acc):
        _set_threads()
        (background,) = ctx.saved_tensors
        o, N = ctx.meta
        go, gs = _np64(g_out), _np64(g_acc)
        if background is not None:
            gs = gs - go @ _np64(background)
        g_ranked = _composite_grads(ctx.state, go, gs)
        g_full = np.zeros((N, g_ranked.shape[1]), dtype=_np(g_out).dtype)
        g_full[o] = g_ranked
        g_bg = None
        if background is not None and ctx.needs_input_grad[4]:
            g_bg = _torch((1.0 - ctx.state[8]) @ go, g_out.dtype)
        g = torch.from_numpy(g_full)
        return (g[:, 0:2], g[:, 2:5], g[:, 5], g[:, 6:], g_bg, None, None, None, None, None)


def composite_numba(
    proj: Projected,
    opacities: Tensor,  # [N]
    channels: Tensor,  # [N, C]
    width: int,
    height: int,
    config: RasterConfig,
    background: Tensor | None,  # [C]
) -> tuple[Tensor, Tensor]:  # [P, C], [P]
    """Pair building and compositing in one differentiable step (as ``_composite_torch``)."""
    order = torch.from_numpy(_front_to_back(_np(proj.depths), proj.radii.numpy()))
    if order.numel() == 0:
        n_pix = width * height
        out = channels.new_zeros(n_pix, channels.shape[1])
        if background is not None:
            out = out + background
        return out, channels.new_zeros(n_pix)
    return _Composite.apply(
        proj.means2d,
        proj.conics,
        opacities,
        channels,
        background,
        order,
        proj.radii,
        width,
        height,
        config,
    )


class _Render(torch.autograd.Function):
    # Projection, compositing and the depth normalisation in one step, in numpy between
    # the kernels: the torch ops this replaces (casts, concatenations, gathers and their
    # backward) each woke torch's thread pool, which on busy cores cost more than the work.
    @staticmethod
    @_locked
    def forward(
        ctx, means, quats, log_scales, opacities, colors, features, background, K, T, w, h, cfg
    ):
        _set_threads()
        dt = means.dtype
        arrays = (_np64(t) for t in (means, quats, log_scales, opacities, K, T))
        m2d, con, dep, rad, ctx.proj = _project_arrays(*arrays, w, h, cfg)
        o = _front_to_back(_torch(dep, dt).numpy(), rad)
        N, D, n_pix = means.shape[0], 0 if features is None else features.shape[1], w * h
        ctx.meta = (o, N, D, dt)
        if o.shape[0]:
            # Cast through the input dtype as the torch backend's tensors are, then ranked.
            cols = [m2d, con, opacities[:, None], colors, dep[:, None]]
            cols += [] if features is None else [features]
            cols = [_torch(c, dt).numpy() if isinstance(c, np.ndarray) else _np(c) for c in cols]
            ranked = np.concatenate([c[o] for c in cols], axis=1, dtype=np.float64)
            out, acc, ctx.comp = _composite_arrays(ranked, rad[o], w, h, cfg)
        else:
            out, acc, ctx.comp = np.zeros((n_pix, 4 + D)), np.zeros(n_pix), None
        depth = out[:, 3] / np.maximum(acc, 1e-10)
        rgb = out[:, :3]
        if background is not None:
            rgb = rgb + (1.0 - acc)[:, None] * _np64(background)
        ctx.out = (out[:, 3], acc)
        ctx.save_for_backward(background)
        radii = torch.from_numpy(rad)
        ctx.mark_non_differentiable(radii)
        return (
            _torch(rgb, dt).reshape(h, w, 3),
            _torch(depth, dt).reshape(h, w),
            _torch(out[:, 4:], dt).reshape(h, w, D),
            _torch(acc, dt).reshape(h, w),
            radii,
        )

    @staticmethod
    @_locked
    def backward(ctx, g_rgb, g_depth, g_feat, g_alpha, _g_radii):
        _set_threads()
        (background,) = ctx.saved_tensors
        o, N, D, dt = ctx.meta
        ed, acc = ctx.out
        n_pix = acc.shape[0]

        def arr(g, shape):
            return np.zeros(shape) if g is None else _np64(g).reshape(shape)

        g_rgb, g_feat = arr(g_rgb, (n_pix, 3)), arr(g_feat, (n_pix, D))
        g_depth, g_sum = arr(g_depth, (n_pix,)), arr(g_alpha, (n_pix,))
        # depth = ed / max(acc, 1e-10): the clamp passes no gradient below its floor
        safe = np.maximum(acc, 1e-10)
        g_sum = g_sum - np.where(acc >= 1e-10, g_depth * ed / (safe * safe), 0.0)
        g_bg = None
        if background is not None:
            bg = _np64(background)
            g_sum = g_sum - g_rgb @ bg
            if ctx.needs_input_grad[6]:
                g_bg = _torch((1.0 - acc) @ g_rgb, dt)
        g_full = np.zeros((N, 10 + D))  # means2d, conics, opacity, colour, depth, features
        if ctx.comp is not None:
            g_out = np.concatenate([g_rgb, (g_depth / safe)[:, None], g_feat], axis=1)
            g_full[o] = _composite_grads(ctx.comp, g_out, g_sum)
        gm, gq, gl = _project_grads(
            ctx.proj, g_full[:, 0:2].copy(), g_full[:, 2:5].copy(), g_full[:, 9].copy()
        )
        g_features = _torch(g_full[:, 10:], dt) if ctx.needs_input_grad[5] else None
        return (
            _torch(gm, dt),
            _torch(gq, dt),
            _torch(gl, dt),
            _torch(g_full[:, 5], dt),
            _torch(g_full[:, 6:9], dt),
            g_features,
            g_bg,
            *(None,) * 5,
        )


def render_numba(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    log_scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, 3]
    features: Tensor | None,  # [N, D]
    background: Tensor | None,  # [3]
    K: Tensor,  # [3, 3]
    T_cam_world: Tensor,  # [4, 4]
    width: int,
    height: int,
    config: RasterConfig,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The whole numba render in one differentiable step (no camera gradients): rgb
    [H, W, 3] over ``background``, depth [H, W] (expected z, 0 where alpha is), features
    [H, W, D] (D = 0 if None), alpha [H, W], radii [N, 2]."""
    return _Render.apply(
        means,
        quats,
        log_scales,
        opacities,
        colors,
        features,
        background,
        K,
        T_cam_world,
        width,
        height,
        config,
    )
