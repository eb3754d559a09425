"""The viser scene: robot, table, camera frusta, scanned point cloud, status panel.

Factories take a viser server and data first, keyword-only options after, and return the
handles they create, so the demo and, later, the operator app compose the same pieces.
Node names form one scene tree: ``/world/robot``, ``/world/table``,
``/world/cameras/<camera>/<i>``, ``/world/cloud``.

Nothing here prints. The operator app (``app.ui``) composes these pieces over the engine.
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from robot_io.frame import Frame
from robot_io.geometry import backproject, voxel_groups, voxel_means

# Where a new browser tab looks from: the workspace in front of the robot, seen from the
# right-front so both the arm and the objects on the table are in view.
DEFAULT_CAMERA_POSITION = (1.9, -1.25, 1.25)
DEFAULT_CAMERA_LOOK_AT = (0.35, 0.0, 0.2)
DEFAULT_CAMERA_FOV_DEG = 50.0  # vertical

# Frustum colours per camera name; wrist frames differ from the fixed third-person cameras.
_CAMERA_COLORS = {"wrist": (40, 110, 230)}
_FIXED_COLOR = (235, 130, 30)


def fr3_urdf_path() -> Path:
    """franky-sim's FR3 URDF (meshes next to it): the same arm the simulator runs."""
    import franky_sim

    path = Path(franky_sim.__file__).parent / "assets" / "fr3.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"franky-sim has no FR3 URDF at {path}; reinstall franky-sim")
    return path


def make_server(host: str = "127.0.0.1", port: int = 8080) -> viser.ViserServer:
    """A viser server on ``host:port`` with z up, its start-up banner swallowed.

    viser prints a banner on start regardless of ``verbose``; library code must not print,
    so callers print the URL themselves (:func:`server_url`).
    """
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+z")
    return server


def camera_message(
    position: Sequence[float] = DEFAULT_CAMERA_POSITION,
    look_at: Sequence[float] = DEFAULT_CAMERA_LOOK_AT,
) -> dict:
    """viser's wire message a page sends first (its camera), as a client that is no browser
    (a soak's viewer, a test's) joins with it; z up, 640 x 480."""
    return {
        "type": "ViewerCameraMessage",
        "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [float(v) for v in position],
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 480,
        "image_width": 640,
        "look_at": [float(v) for v in look_at],
        "up_direction": [0.0, 0.0, 1.0],
    }


def server_url(server: viser.ViserServer) -> str:
    host = server.get_host()
    host = "127.0.0.1" if host in ("0.0.0.0", "") else host
    return f"http://{host}:{server.get_port()}"


def set_initial_camera(
    server: viser.ViserServer,
    *,
    position: Sequence[float] = DEFAULT_CAMERA_POSITION,
    look_at: Sequence[float] = DEFAULT_CAMERA_LOOK_AT,
    fov_deg: float = DEFAULT_CAMERA_FOV_DEG,
) -> None:
    """Camera pose of clients that connect from now on (the connected ones keep theirs)."""
    cam = server.initial_camera
    cam.position = tuple(float(v) for v in position)
    cam.look_at = tuple(float(v) for v in look_at)
    cam.up = (0.0, 0.0, 1.0)
    cam.fov = math.radians(fov_deg)


def _pose_kwargs(T: np.ndarray) -> dict:
    T = np.asarray(T, dtype=np.float64)
    return {"wxyz": vtf.SO3.from_matrix(T[:3, :3]).wxyz, "position": T[:3, 3].copy()}


# ---------------------------------------------------------------------------- robot
class RobotHandle:
    """The FR3 drawn from its URDF under ``name``; :meth:`update` poses its joints."""

    def __init__(self, base: viser.FrameHandle, urdf: viser.extras.ViserUrdf):
        self.base = base
        self.urdf = urdf
        self.joint_names: tuple[str, ...] = tuple(urdf.get_actuated_joint_names())
        self._last: np.ndarray | None = None
        self._lock = threading.Lock()

    def update(self, q: np.ndarray, *, atol: float = 1e-4) -> bool:
        """Pose the arm from q [7] or [7 + fingers] [rad, m]; False when nothing moved.

        Unchanged poses are not re-sent: every update is a websocket message per joint.
        """
        q = np.asarray(q, dtype=np.float64).ravel()
        n = len(self.joint_names)
        if len(q) < n:
            # An arm-only state (7 joints) leaves the gripper as it was drawn last.
            prev = self._last if self._last is not None else np.zeros(n)
            q = np.concatenate([q, prev[len(q) :]])
        q = q[:n]
        with self._lock:
            if self._last is not None and np.allclose(q, self._last, atol=atol):
                return False
            self._last = q.copy()
            self.urdf.update_cfg(q)
        return True

    def remove(self) -> None:
        self.urdf.remove()
        self.base.remove()


def load_fr3_urdf(urdf_path: Path | None = None, *, hulls: bool = False) -> Any:
    """The FR3's yourdfpy URDF (franky-sim's unless ``urdf_path``) with its visual meshes
    (185k vertices, ~1 s), or with its collision hulls only (``hulls``: 1.3k, 0.1 s)."""
    import yourdfpy

    path = Path(urdf_path) if urdf_path is not None else fr3_urdf_path()
    if not hulls:
        return yourdfpy.URDF.load(str(path), mesh_dir=str(path.parent))
    return yourdfpy.URDF.load(
        str(path),
        mesh_dir=str(path.parent),
        load_meshes=False,
        build_scene_graph=False,
        load_collision_meshes=True,
        build_collision_scene_graph=True,
    )


def add_robot(
    server: viser.ViserServer | viser.ClientHandle,
    urdf_path: Path | None = None,
    *,
    name: str = "/world/robot",
    T_world_base: np.ndarray | None = None,
    q: np.ndarray | None = None,
    urdf: Any = None,  # a loaded load_fr3_urdf() to draw, instead of loading one
    hulls: bool = False,  # draw the collision hulls (``urdf`` loaded with them), not the meshes
    color: tuple[float, ...] | None = None,  # RGB or RGBA in [0, 1] for every mesh (None: theirs)
) -> RobotHandle:
    """Draw the FR3 (franky-sim's URDF unless ``urdf_path``) with its base at ``T_world_base``,
    for every client (a server) or for one (a client handle)."""
    from viser.extras import ViserUrdf

    urdf = load_fr3_urdf(urdf_path, hulls=hulls) if urdf is None else urdf
    base = server.scene.add_frame(
        name, show_axes=False, **_pose_kwargs(np.eye(4) if T_world_base is None else T_world_base)
    )
    if hulls:
        drawn = ViserUrdf(
            server,
            urdf,
            root_node_name=name,
            load_meshes=False,
            load_collision_meshes=True,
            collision_mesh_color_override=color,
        )
    else:
        drawn = ViserUrdf(server, urdf, root_node_name=name, mesh_color_override=color)
    handle = RobotHandle(base, drawn)
    if q is not None:
        handle.update(q)
    return handle


class LiveJoints:
    """Polls ``read_q`` on a daemon thread and poses ``robot`` at ``rate_hz``.

    A failing read (the world stopping under us) ends the thread quietly; ``error`` keeps
    the exception for whoever asks.
    """

    def __init__(
        self, robot: RobotHandle, read_q: Callable[[], np.ndarray], *, rate_hz: float = 15.0
    ):
        self.robot = robot
        self.read_q = read_q
        self.period_s = 1.0 / rate_hz
        self.error: BaseException | None = None
        self.updates = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viewer-joints", daemon=True)

    def start(self) -> LiveJoints:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                if self.robot.update(self.read_q()):
                    self.updates += 1
            except Exception as e:  # the source went away; nothing left to draw
                self.error = e
                return
            self._stop.wait(max(0.0, self.period_s - (time.monotonic() - t0)))


# ---------------------------------------------------------------------------- table
def add_table(
    server: viser.ViserServer,
    *,
    center_xy_m: Sequence[float] = (0.45, 0.0),
    size_xy_m: Sequence[float] = (1.4, 1.4),
    height_m: float = 0.0,
    color: Sequence[float] = (0.62, 0.5, 0.38),  # RGB in [0, 1]
    name: str = "/world/table",
) -> viser.GridHandle:
    """A tinted 10 cm grid the size of the table top: the ground reference."""
    return server.scene.add_grid(
        name,
        width=float(size_xy_m[0]),
        height=float(size_xy_m[1]),
        cell_size=0.1,
        section_size=0.5,
        cell_color=(170, 160, 150),
        section_color=(120, 110, 100),
        plane_color=tuple(int(255 * c) for c in color),
        plane_opacity=0.35,
        # A hair below the top, so scanned table points are not hidden in the plane.
        position=(float(center_xy_m[0]), float(center_xy_m[1]), height_m - 0.002),
        shadow_opacity=0.0,
    )


# ---------------------------------------------------------------------------- cameras
def frustum_fov_aspect(K: np.ndarray, width: int, height: int) -> tuple[float, float]:
    """Vertical field of view [rad] and aspect (w / h) of a pinhole camera."""
    return 2.0 * math.atan2(height / 2.0, float(K[1, 1])), width / height


def _thumbnail(rgb: np.ndarray, max_width: int) -> np.ndarray:
    step = max(1, math.ceil(rgb.shape[1] / max_width))
    return np.ascontiguousarray(rgb[::step, ::step])


def add_camera_frusta(
    server: viser.ViserServer,
    frames: Sequence[Frame],
    *,
    name: str = "/world/cameras",
    scale: float = 0.05,
    thumbnail_width: int | None = 128,
) -> list[viser.CameraFrustumHandle]:
    """One frustum per frame at ``T_world_cam``, named ``<name>/<camera>/<i>``.

    viser draws frusta in the OpenCV convention (+z forward, +y down), the same as
    ``Frame.T_world_cam``, so the pose goes in unchanged. ``thumbnail_width`` puts a small
    copy of the image on the far plane (None: wireframe only).
    """
    handles = []
    per_camera: dict[str, int] = {}
    for f in frames:
        i = per_camera.get(f.camera, 0)
        per_camera[f.camera] = i + 1
        fov, aspect = frustum_fov_aspect(f.K, f.width, f.height)
        handles.append(
            server.scene.add_camera_frustum(
                f"{name}/{f.camera}/{i}",
                fov=fov,
                aspect=aspect,
                scale=scale,
                thickness=0.002,
                color=_CAMERA_COLORS.get(f.camera, _FIXED_COLOR),
                image=None if thumbnail_width is None else _thumbnail(f.rgb, thumbnail_width),
                format="jpeg",
                jpeg_quality=70,
                cast_shadow=False,
                receive_shadow=False,
                **_pose_kwargs(f.T_world_cam),
            )
        )
    return handles


# ---------------------------------------------------------------------------- cloud
def voxel_downsample(
    points: np.ndarray,  # [N, 3]
    colors: np.ndarray,  # [N, 3] uint8
    voxel_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean point and colour per occupied voxel of edge ``voxel_m`` ([M, 3], [M, 3] uint8)."""
    if len(points) == 0 or voxel_m <= 0:
        return points, colors
    group, counts = voxel_groups(points, voxel_m)
    out_c = voxel_means(colors, group, counts)
    return voxel_means(points, group, counts), np.clip(np.rint(out_c), 0, 255).astype(np.uint8)


def frames_point_cloud(
    frames: Sequence[Frame],
    *,
    stride: int = 2,
    voxel_m: float = 0.004,
    max_points: int = 300_000,
    exclude_objects: Sequence[str] = ("robot",),
    max_depth_m: float | None = 2.5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The coloured, back-projected cloud of all ``frames``: ``(p_world [N, 3] float32,
    rgb [N, 3] uint8)``, voxel-averaged and then subsampled to at most ``max_points``.

    Pixels whose label is one of ``exclude_objects`` are dropped (frames without labels keep
    every pixel): the arm moves during a scan and would otherwise smear over the table.
    """
    pts, cols = [], []
    for f in frames:
        depth = f.depth
        if f.labels is not None and exclude_objects:
            drop = [i for i, n in enumerate(f.labels.object_names) if n in exclude_objects]
            if drop:
                depth = np.where(np.isin(f.labels.object_ids, drop), 0.0, depth)
        if max_depth_m is not None:
            depth = np.where(depth > max_depth_m, 0.0, depth)
        p, uv = backproject(depth, f.K, f.T_world_cam, stride=stride)
        pts.append(p)
        cols.append(f.rgb[uv[:, 1], uv[:, 0]])
    if not pts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    p, c = voxel_downsample(np.concatenate(pts), np.concatenate(cols), voxel_m)
    if len(p) > max_points:
        keep = np.random.default_rng(seed).choice(len(p), max_points, replace=False)
        p, c = p[keep], c[keep]
    return p.astype(np.float32), c.astype(np.uint8)


def add_point_cloud(
    server: viser.ViserServer,
    points: np.ndarray,  # [N, 3] world [m]
    colors: np.ndarray,  # [N, 3] uint8
    *,
    name: str = "/world/cloud",
    point_size_m: float = 0.004,
) -> viser.PointCloudHandle:
    # float32: float16 positions quantise to ~1 mm near 1 m, visible on table edges.
    return server.scene.add_point_cloud(
        name, points, colors, point_size=point_size_m, precision="float32", point_shading="flat"
    )


# ---------------------------------------------------------------------------- status
class StatusPanel:
    """A status line and a progress bar in the GUI."""

    def __init__(self, server: viser.ViserServer, *, title: str = "GraspSplats"):
        self._title = title
        self.text = "starting"
        self.markdown = server.gui.add_markdown(self._md())
        self.bar = server.gui.add_progress_bar(0.0, animated=False)

    def _md(self) -> str:
        return f"**{self._title}** · {self.text}"

    def set(self, text: str, fraction: float | None = None, *, busy: bool = False) -> None:
        self.text = text
        self.markdown.content = self._md()
        if fraction is not None:
            self.bar.value = float(np.clip(100.0 * fraction, 0.0, 100.0))
        self.bar.animated = busy
