"""The simulated FR3 tabletop: franky-sim's MuJoCo FR3, a table, library objects, cameras.

The arm runs in franky-sim's real-time loop and speaks the libfranka protocol on a loopback
address, so the same franky code that drives a real FR3 drives it. The loop runs in a
process of its own (:mod:`robot_io.sim.physics`, ``SimConfig.process="own"``) that publishes
each step's state; this process keeps a copy of the same model for rendering and queries.
With ``process="in"`` it runs on a background thread here instead. Rendering reads a copy of
the physics state taken under a lock, so renders never see a half-stepped world and always
carry the exact camera pose they were rendered from.
"""

from __future__ import annotations

import concurrent.futures
import copy
import itertools
import math
import os
import queue
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from robot_io.frame import Frame, Labels
from robot_io.geometry import look_at
from robot_io.sim.arm_mend import ArmMendConfig, mend_arm
from robot_io.sim.objects import GEOM_SEP, OBJECT_TYPES, parse_geom_name, sizes_of
from robot_io.sim.spec import SceneSpec

ROBOT_PREFIX = "robot0_"
HAND_BODY = ROBOT_PREFIX + "hand"
WRIST_CAMERA = "wrist"

# libfranka's end-effector frame for the Franka Hand: 0.1034 m along the hand's z axis
# (between the fingertips). The hand body of franky-sim's MJCF already carries the -45°.
HAND_TO_EE_M = 0.1034
BOARD_GEOM = "calibration_board"
# franky-sim steps its physics and its controller once per 1 ms tick (MujocoSimulator sets
# opt.timestep = 0.001; SimulationServer.run_once is one tick) [s]
FRANKY_SIM_STEP_S = 0.001


@dataclass(frozen=True)
class FixedCameraSpec:
    name: str
    eye_m: tuple[float, float, float]  # camera centre in the world [m]
    target_m: tuple[float, float, float]  # point it looks at [m]


@dataclass(frozen=True)
class BoardSpec:
    """A flat calibration board lying on the table; its face is an image file.

    The image covers the board's top face once: image columns run along the board's local +x,
    rows along its local -y (see :attr:`SimWorld.T_world_board`).
    """

    image_path: str  # PNG of the board face (e.g. a ChArUco board drawn by OpenCV)
    size_m: tuple[float, float]  # face extent along local x (image width) and y (height) [m]
    center_xy_m: tuple[float, float] = (0.5, 0.0)  # face centre on the table [m]
    yaw_deg: float = 0.0  # rotation about world +z [deg]
    thickness_m: float = 0.002  # the face sits this far above the table top [m]


@dataclass(frozen=True)
class SimConfig:
    """How the simulated world is built and run."""

    width: int = 640  # image width of every simulated camera [px] (RealSense D435-like)
    height: int = 480  # image height [px]
    fovy_deg: float = 42.5  # vertical field of view [deg]; fy ≈ 615 px at 480 rows, like a D435
    wrist_offset_m: tuple[float, float, float] = (0.065, 0.0, 0.04)  # camera in the hand frame [m]
    fixed_cameras: tuple[FixedCameraSpec, ...] = (
        FixedCameraSpec("left", (1.05, 0.55, 0.55), (0.5, 0.0, 0.02)),
        FixedCameraSpec("right", (1.05, -0.55, 0.55), (0.5, 0.0, 0.02)),
    )
    # franky-sim's factor: wall-clock ms per 1 ms simulated step (1 = real time, 2 = half
    # speed, 0 = as fast as the CPU steps): a slowdown, not a speed-up
    realtime: float = 1.0
    settle_s: float = 0.4  # simulated seconds to let objects come to rest after start [s]
    hostname: str = "127.0.0.1"  # loopback address the simulated FR3 serves on (next free if busy)
    shadows: bool = False  # shadows cost most of a CPU render
    offsamples: int = 0  # multisample anti-aliasing; 0 keeps CPU rendering fast
    floor_drop_m: float = 0.75  # the floor is this far below the table top [m]
    depth_noise_m: float = 0.0  # std-dev of Gaussian depth noise added to renders [m]
    # "shared": depth is read from the colour render's depth buffer (one render per frame);
    # "separate": MuJoCo's depth mode renders the scene again (the reference, 18 ms slower).
    depth_pass: str = "shared"
    # Friction cone and impedance ratio of the contact solver. MuJoCo's default pyramidal
    # cone with impratio 1 lets a pinched object creep out of the fingers (a mug held by its
    # handle slid 36 mm in 3 s); an elliptic cone with impratio 10 holds it (2.5 mm).
    friction_cone: str = "elliptic"  # "elliptic" | "pyramidal"
    impratio: float = 10.0  # ratio of frictional to normal constraint impedance
    board: BoardSpec | None = None  # optional calibration board on the table
    # franky-sim drives each finger with a PD clipped at the commanded force, so its squeeze
    # is gain × the finger's position error: with its gain of 1000 N/m a grasp commanded to
    # close fully pinches a 16 mm handle with 8 N, where the real hand applies the commanded
    # force (40 N). A stiffer gain makes the commanded force the squeeze, as on the hardware;
    # with the fingers' 0.195 kg armature it stays stable at the 1 ms step. None keeps
    # franky-sim's own.
    finger_kp_n_per_m: float | None = 10000.0  # [N/m]
    # The FR3's contact reflex, which franky-sim lacks (robot_io.sim.reflex): a motion is
    # aborted as the arm's reflex aborts it when the net contact force on the arm passes
    # this [N] (franky's default collision threshold is 30 N). None: no reflex, as in
    # franky-sim; off by default, as the simulated tasks were tuned without it.
    reflex_force_n: float | None = None
    # Where franky-sim's 1 kHz physics and server loop runs. "own": a process of its own
    # (robot_io.sim.physics), so this process's GIL and CPU load (builds, numba, torch,
    # rendering) cannot stall it into a lost UDP link (issues 23, 26); "in": a thread of
    # this process, as before (the fallback, and the twin to compare against).
    process: str = "own"
    # Nice value of the physics process relative to this one ("own" only). -5 gives it about
    # 3× the CPU share of a nice-0 process when the cores are contended; it sleeps most of
    # each 1 ms step, so it cannot starve the rest. Needs root; without it, it is ignored.
    physics_nice: int = -5
    # franky-sim's arm mended where it behaves unlike the FR3 (robot_io.sim.arm_mend): the
    # pose it reports and how closely it tracks its command; ArmMendConfig() mends both.
    # None (the default until the tasks and tests are measured with it): franky-sim's own.
    arm: ArmMendConfig | None = None

    def __post_init__(self) -> None:
        if self.depth_pass not in ("shared", "separate"):
            raise ValueError(
                f"SimConfig.depth_pass must be 'shared' or 'separate', got {self.depth_pass!r}"
            )
        if self.process not in ("own", "in"):
            raise ValueError(f"SimConfig.process must be 'own' or 'in', got {self.process!r}")


@dataclass
class _Tables:
    geom_object: np.ndarray  # [ngeom] int32 object id per geom
    geom_part: np.ndarray  # [ngeom] int32 part id per geom
    object_names: tuple[str, ...]
    part_names: tuple[str, ...]
    body_of: dict[str, int] = field(default_factory=dict)  # object name -> root body id


def _require_gl() -> None:
    # MuJoCo picks its GL backend from MUJOCO_GL at import; headless machines need EGL/OSMesa.
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


class _RenderWorker:
    """One thread that owns the offscreen GL context.

    EGL contexts are bound to the thread that made them current, and MuJoCo's renderer must
    be freed there too; funnelling every render through one thread keeps both true whichever
    thread (CLI, UI worker, tracker) asks for a frame.
    """

    def __init__(self, model, height: int, width: int):
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(
            target=self._run, args=(model, height, width), name="sim-render", daemon=True
        )
        self._thread.start()

    def _run(self, model, height: int, width: int) -> None:
        import mujoco

        renderer = None
        try:
            while (item := self._queue.get()) is not None:
                fn, future = item
                try:
                    if renderer is None:
                        renderer = mujoco.Renderer(model, height, width)
                    future.set_result(fn(renderer))
                except BaseException as e:
                    future.set_exception(e)
        finally:
            if renderer is not None:
                renderer.close()

    def call(self, fn):
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put((fn, future))
        return future.result()

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10)


def _depth_pass(r, rd, cid: int) -> np.ndarray:
    """Metric depth from MuJoCo's own depth mode: a second render of the scene."""
    r.enable_depth_rendering()
    try:
        r.update_scene(rd, camera=cid)
        return r.render().astype(np.float32)
    finally:
        r.disable_depth_rendering()


def _rgb_and_depth(r, model) -> tuple[np.ndarray, np.ndarray]:
    """RGB and metric depth of one render: the colour pass's depth buffer read beside it.

    MuJoCo's ``Renderer`` renders the scene again for depth (about 18 ms of a 52 ms CPU frame
    at 640×480); the colour pass's depth buffer holds the same surfaces. The conversion is the
    renderer's own (reversed Z); ``_depth_pass`` is the twin the tests hold this against.
    """
    import mujoco

    if r._gl_context:
        r._gl_context.make_current()
    rgb = np.empty((r.height, r.width, 3), np.uint8)  # [H, W, 3]
    z = np.empty((r.height, r.width), np.float32)  # [H, W] window depth, reversed
    mujoco.mjr_render(r._rect, r._scene, r._mjr_context)
    mujoco.mjr_readPixels(rgb, z, r._rect, r._mjr_context)
    extent = model.stat.extent
    znear = np.float32(model.vis.map.znear * extent)
    zfar = np.float32(model.vis.map.zfar * extent)
    z64 = z.astype(np.float64)
    if r._scene.camera[0].orthographic:
        depth = zfar - z64 * (zfar - znear)
    else:
        c_coef = -(zfar + znear) / (zfar - znear)
        d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)
        d_coef = np.float32(-0.5) * d_coef
        depth = d_coef / (z64 + c_coef)
    # EGL and OSMesa read the image bottom row first.
    return np.ascontiguousarray(rgb[::-1]), np.ascontiguousarray(depth[::-1], dtype=np.float32)


class SimWorld:
    """A running (after :meth:`start`) simulated tabletop with an FR3 on franky-sim."""

    def __init__(self, spec: SceneSpec, config: SimConfig = SimConfig()):
        self.spec = spec
        self.config = config
        self._lock = threading.RLock()
        self._sim = None
        self._server = None
        self._robot = None
        self._tables: _Tables | None = None
        self._render_data = None
        self._render_worker: _RenderWorker | None = None
        self._reflex = None  # robot_io.sim.reflex.ContactReflex when config.reflex_force_n
        self._physics = None  # robot_io.sim.physics.PhysicsProcess when config.process == "own"
        self._scene_xml = ""  # the MJCF that was compiled
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SimWorld:
        if self._started:
            return self
        _require_gl()
        if self.config.process == "in":
            sim, self._robot = self._new_simulator()
            server = self._serve(sim)
            self._prepare_rendering(sim.model)
            server.run_async(realtime=self._realtime)
        else:
            self._start_physics_process()
        self._started = True
        return self

    @property
    def _realtime(self) -> bool | float:
        return self.config.realtime if self.config.realtime > 0 else False

    def _start_physics_process(self) -> None:
        from robot_io.sim.physics import PhysicsProcess

        # The child builds its world while this process builds its copy of the model.
        physics = PhysicsProcess(self.spec, self.config)
        sim = None
        try:
            sim, self._robot = self._new_simulator()
            sim.start()  # compiles the model; this copy is never stepped
            self._sim = sim
            physics.attach(sim.model, self._scene_xml)
            self._prepare_rendering(sim.model)
            self._physics = physics
            with self._lock:
                self._data()
        except BaseException:
            self._physics = None
            physics.close()
            if sim is not None:
                sim.cleanup()
            self._sim = None
            raise

    def _new_simulator(self):
        """franky-sim's MuJoCo simulator with this world's MJCF, not started: (sim, robot)."""
        import mujoco
        from franky_sim.mujoco_simulator import MujocoSimulator

        lock, world = self._lock, self

        class _LockedSimulator(MujocoSimulator):
            def _step(self) -> None:
                with lock:
                    mujoco.mj_step(self._mj_model, self._mj_data)
                    if world._reflex is not None:
                        world._reflex.check(self._mj_data, world._server.robot_servers[0])

        sim = _LockedSimulator()
        sim.init()
        robot = sim.add_robot(position=(0.0, 0.0, self.spec.table.height_m))
        if self.config.arm is not None:
            mend_arm(robot, FRANKY_SIM_STEP_S, self.config.arm)
        if self.config.finger_kp_n_per_m is not None:
            if not hasattr(robot, "_kp_hand"):
                raise RuntimeError(
                    "SimConfig.finger_kp_n_per_m: this franky-sim's robot has no finger gain "
                    "(_kp_hand); set finger_kp_n_per_m=None"
                )
            robot._kp_hand = np.full(2, float(self.config.finger_kp_n_per_m))
        self._build_mjcf(sim)
        self._scene_xml = ET.tostring(sim.scene, encoding="unicode")
        return sim, robot

    def _serve(self, sim):
        """Bind franky-sim's server for ``sim``'s robot (this starts ``sim``), arm the reflex
        and let objects settle; returns the server, its loop not yet running."""
        import franky_sim
        import mujoco

        # Fall back to the next free loopback address when another simulator holds this one.
        candidates = itertools.chain(
            [self.config.hostname],
            (h for h in franky_sim.LocalHostnames() if h != self.config.hostname),
        )
        server = franky_sim.SimulationServer(sim, hostname_candidates=candidates)
        server.init()
        self._sim, self._server = sim, server
        model = sim.model
        if self.config.reflex_force_n is not None:
            from robot_io.sim.reflex import ContactReflex

            reflex = ContactReflex(model, self.config.reflex_force_n, ROBOT_PREFIX)
            rs = server.robot_servers[0]
            rs._get_state_bytes = lambda: reflex.state_bytes(rs)  # names the reflex
            self._reflex = reflex
        # Let objects settle before the control loop (and anyone watching) starts; the arm is
        # held where franky-sim put it, as its controller is not running yet.
        robot = sim.robots[0]
        arm = [*robot._qpos_addrs, *robot._finger_qpos_addrs]
        arm_v = [*robot._dof_addrs, *robot._finger_dof_addrs]
        with self._lock:
            d = sim.data
            q_arm = d.qpos[arm].copy()
            for _ in range(int(self.config.settle_s / model.opt.timestep)):
                mujoco.mj_step(model, d)
                d.qpos[arm] = q_arm
                d.qvel[arm_v] = 0.0
            mujoco.mj_forward(model, d)
        return server

    def _prepare_rendering(self, model) -> None:
        import mujoco

        model.vis.quality.offsamples = self.config.offsamples
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.config.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.config.height)
        self._tables = self._label_tables(model)
        self._render_data = mujoco.MjData(model)

    def _data(self):
        """The physics state to read (MjData), with ``self._lock`` held: in-process the live
        one; else this process's copy, brought to the physics process's last step."""
        if self._physics is not None:
            self._physics.read_into(self._sim.model, self._sim.data)
        return self._sim.data

    def _set_state(self, qpos_idx: list[int], qpos_val: list[float], dof_idx: list[int]) -> None:
        """Teleport joints between two physics steps; the next read sees the change."""
        from robot_io.sim.physics import apply_set

        if self._physics is not None:
            self._physics.call(
                "set", qpos_idx=qpos_idx, qpos_val=[float(v) for v in qpos_val], dof_idx=dof_idx
            )
            return
        with self._lock:
            apply_set(self.model, self._sim.data, qpos_idx, qpos_val, dof_idx)

    def stop(self) -> None:
        if not self._started:
            return
        self._started = False
        if self._render_worker is not None:
            self._render_worker.close()
            self._render_worker = None
        if self._physics is not None:
            physics, self._physics = self._physics, None
            try:
                physics.close()
            finally:
                self._sim.cleanup()
            return
        try:
            self._server.cleanup()
        finally:
            self._sim.cleanup()

    def __enter__(self) -> SimWorld:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ scene building
    def _build_mjcf(self, sim) -> None:
        cfg, spec = self.config, self.spec
        root, world = sim.scene, sim.worldbody
        for geom in list(world.findall("geom")):
            if geom.get("name") == "ground":
                world.remove(geom)
        quality = root.find("visual/quality")
        if quality is not None:
            quality.set("offsamples", str(cfg.offsamples))
            if not cfg.shadows:
                quality.set("shadowsize", "0")
        if not cfg.shadows:
            for light in world.iter("light"):
                light.set("castshadow", "false")
        option = root.find("option")
        if option is None:
            option = ET.SubElement(root, "option")
        option.set("cone", cfg.friction_cone)
        option.set("impratio", f"{cfg.impratio:.6g}")
        visual = root.find("visual")
        ET.SubElement(visual, "global", offwidth=str(cfg.width), offheight=str(cfg.height))
        ET.SubElement(visual, "map", znear="0.005", zfar="20")
        asset = root.find("asset")
        # A speckled texture gives point trackers something to hold on to.
        ET.SubElement(
            asset,
            "texture",
            name="gs_speckle",
            type="2d",
            builtin="flat",
            mark="random",
            random="0.15",
            rgb1="1 1 1",
            rgb2="1 1 1",
            markrgb="0.72 0.72 0.72",
            width="256",
            height="256",
        )
        ET.SubElement(
            asset,
            "texture",
            name="gs_wood",
            type="2d",
            builtin="flat",
            mark="random",
            random="0.3",
            rgb1=_fmt(spec.table.color),
            rgb2=_fmt(spec.table.color),
            markrgb=_fmt(np.array(spec.table.color) * 0.7),
            width="512",
            height="512",
        )
        ET.SubElement(
            asset,
            "material",
            name="gs_table",
            texture="gs_wood",
            texrepeat="6 6",
            texuniform="true",
        )
        ET.SubElement(asset, "material", name="gs_floor", rgba="0.35 0.37 0.4 1")
        t = spec.table
        top = t.height_m
        ET.SubElement(
            world,
            "geom",
            name=f"table{GEOM_SEP}top{GEOM_SEP}0",
            type="box",
            material="gs_table",
            size=_fmt((t.size_xy_m[0] / 2, t.size_xy_m[1] / 2, 0.02)),
            pos=_fmt((t.center_xy_m[0], t.center_xy_m[1], top - 0.02)),
            friction="1 0.01 0.001",
        )
        ET.SubElement(
            world,
            "geom",
            name="floor",
            type="plane",
            material="gs_floor",
            size="5 5 0.1",
            pos=_fmt((0, 0, top - cfg.floor_drop_m)),
        )
        if cfg.board is not None:
            self._build_board(asset, world, cfg.board, top)
        for obj in spec.objects:
            kind = OBJECT_TYPES[obj.type]
            sizes = sizes_of(obj.type, obj.size)
            main_rgb = kind.colors[kind.parts[0]]
            for part in kind.parts:
                # A spec's colour recolours the first part and every part that shares its colour.
                rgb = kind.colors[part]
                if obj.color is not None and rgb == main_rgb:
                    rgb = obj.color
                ET.SubElement(
                    asset,
                    "material",
                    name=f"gs_{obj.name}_{part}",
                    texture="gs_speckle",
                    texrepeat="3 3",
                    texuniform="true",
                    rgba=_fmt((*rgb, 1.0)),
                    specular="0.2",
                    shininess="0.2",
                )
            yaw = math.radians(obj.yaw_deg)
            body = ET.SubElement(
                world,
                "body",
                name=obj.name,
                pos=_fmt((obj.xy_m[0], obj.xy_m[1], top + (0.001 if kind.free else 0))),
                quat=_fmt((math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))),
            )
            if kind.free:
                ET.SubElement(body, "freejoint", name=f"{obj.name}{GEOM_SEP}free")
            kind.build(body, obj.name, sizes, lambda part, o=obj.name: f"gs_{o}_{part}")
            for g in body.iter("geom"):
                g.set("friction", "1.2 0.02 0.002")
                g.set("condim", "4")
        # Wrist camera: MuJoCo cameras look along their -z with +y up; rotating 180° about x
        # makes the OpenCV camera axes coincide with the hand's axes (z towards the fingers).
        hand = next(b for b in world.iter("body") if b.get("name") == HAND_BODY)
        ET.SubElement(
            hand,
            "camera",
            name=WRIST_CAMERA,
            pos=_fmt(cfg.wrist_offset_m),
            quat="0 1 0 0",
            fovy=f"{cfg.fovy_deg:.6g}",
        )
        for cam in cfg.fixed_cameras:
            T = look_at(np.array(cam.eye_m), np.array(cam.target_m))
            # MuJoCo's xyaxes are the camera's x (right) and y (up) = -OpenCV y.
            ET.SubElement(
                world,
                "camera",
                name=cam.name,
                pos=_fmt(cam.eye_m),
                xyaxes=_fmt((*T[:3, 0], *(-T[:3, 1]))),
                fovy=f"{cfg.fovy_deg:.6g}",
            )

    @staticmethod
    def _build_board(asset, world, board: BoardSpec, top: float) -> None:
        ET.SubElement(asset, "texture", name="gs_board", type="2d", file=board.image_path)
        ET.SubElement(
            asset,
            "material",
            name="gs_board",
            texture="gs_board",
            texrepeat="1 1",
            texuniform="false",
            specular="0",
            shininess="0",
            reflectance="0",
        )
        yaw = math.radians(board.yaw_deg)
        hx, hy, ht = board.size_m[0] / 2, board.size_m[1] / 2, board.thickness_m / 2
        # Visual only: a board that collided would tip objects and the arm's fingers.
        ET.SubElement(
            world,
            "geom",
            name=BOARD_GEOM,
            type="box",
            material="gs_board",
            size=_fmt((hx, hy, ht)),
            pos=_fmt((*board.center_xy_m, top + ht)),
            quat=_fmt((math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))),
            contype="0",
            conaffinity="0",
        )

    def _label_tables(self, model) -> _Tables:
        import mujoco

        object_names = ["background", "table", "robot", *(o.name for o in self.spec.objects)]
        part_names = ["background", "table/top", "robot/arm"]
        for o in self.spec.objects:
            part_names += [f"{o.name}/{p}" for p in OBJECT_TYPES[o.type].parts]
        obj_id = {n: i for i, n in enumerate(object_names)}
        part_id = {n: i for i, n in enumerate(part_names)}
        robot_root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROBOT_PREFIX + "base")
        geom_object = np.zeros(model.ngeom, np.int32)
        geom_part = np.zeros(model.ngeom, np.int32)
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            parsed = parse_geom_name(name)
            if parsed is not None:
                geom_object[g] = obj_id[parsed[0]]
                geom_part[g] = part_id[f"{parsed[0]}/{parsed[1]}"]
            elif model.body_rootid[model.geom_bodyid[g]] == robot_root:
                geom_object[g], geom_part[g] = obj_id["robot"], part_id["robot/arm"]
        body_of = {
            o.name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, o.name)
            for o in self.spec.objects
        }
        return _Tables(geom_object, geom_part, tuple(object_names), tuple(part_names), body_of)

    # ------------------------------------------------------------------ accessors
    def _require_started(self) -> None:
        if not self._started:
            raise RuntimeError("the simulated world is not running; call start() first")

    @property
    def hostname(self) -> str:
        """Where franky connects to the simulated FR3 (and its gripper)."""
        self._require_started()
        return self._physics.hostname if self._physics is not None else self._robot.hostname

    @property
    def model(self):
        return self._sim.model

    @property
    def T_world_base(self) -> np.ndarray:
        """[4, 4] pose of the robot base: the robot stands at the origin on the table top."""
        T = np.eye(4)
        T[2, 3] = self.spec.table.height_m
        return T

    @property
    def T_ee_wrist(self) -> np.ndarray:
        """[4, 4] wrist camera (OpenCV axes) in libfranka's EE frame: the hand-eye calibration."""
        T = np.eye(4)
        T[:3, 3] = np.asarray(self.config.wrist_offset_m) - np.array([0.0, 0.0, HAND_TO_EE_M])
        return T

    @property
    def T_world_board(self) -> np.ndarray:
        """[4, 4] the board's face: centre of the top face, x along image columns, z up."""
        b = self.config.board
        if b is None:
            raise ValueError("this world has no calibration board; set SimConfig.board")
        yaw = math.radians(b.yaw_deg)
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:3, 3] = (*b.center_xy_m, self.spec.table.height_m + b.thickness_m)
        return T

    @property
    def camera_names(self) -> tuple[str, ...]:
        return (WRIST_CAMERA, *(c.name for c in self.config.fixed_cameras))

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.spec.objects)

    @property
    def label_names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """``(object_names, part_names)`` that the label ids of every render index."""
        self._require_started()
        return self._tables.object_names, self._tables.part_names

    @property
    def sim_time_s(self) -> float:
        if self._physics is not None:
            return self._physics.time_s()
        return float(self._sim.data.time)

    def intrinsics(self) -> np.ndarray:
        """K [3, 3] shared by all simulated cameras (square pixels, centred principal point)."""
        cfg = self.config
        f = 0.5 * cfg.height / math.tan(math.radians(cfg.fovy_deg) / 2)
        # Pixel centres sit at integer coordinates (OpenCV), so the centre is at (W-1)/2.
        return np.array([[f, 0, (cfg.width - 1) / 2], [0, f, (cfg.height - 1) / 2], [0, 0, 1]])

    def joint_positions(self) -> np.ndarray:
        """Arm joint angles q [7] and finger positions [2] straight from the physics [rad, m]."""
        self._require_started()
        with self._lock:
            d = self._data()
            q = [d.qpos[a] for a in self._robot._qpos_addrs]
            f = [d.qpos[a] for a in self._robot._finger_qpos_addrs]
        return np.array(q + f)

    def body_pose(self, body_id: int) -> np.ndarray:
        with self._lock:
            d = self._data()
            T = np.eye(4)
            T[:3, :3] = d.xmat[body_id].reshape(3, 3)
            T[:3, 3] = d.xpos[body_id]
        return T

    def object_pose(self, name: str) -> np.ndarray:
        """``T_world_obj`` [4, 4]: the object's local frame (origin on the table under it)."""
        self._require_started()
        if name not in self._tables.body_of:
            raise KeyError(f"no object named {name!r}; objects: {list(self._tables.body_of)}")
        return self.body_pose(self._tables.body_of[name])

    def hand_pose(self) -> np.ndarray:
        """``T_world_hand`` [4, 4] from the physics (ground truth)."""
        import mujoco

        return self.body_pose(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY))

    def ee_pose(self) -> np.ndarray:
        """``T_world_ee`` [4, 4]: libfranka's EE frame (between the fingertips), ground truth."""
        T = self.hand_pose()
        T[:3, 3] += T[:3, 2] * HAND_TO_EE_M
        return T

    # ------------------------------------------------------------------ editing
    def set_object_pose(self, name: str, T_world_obj: np.ndarray) -> None:
        """Teleport a free object to ``T_world_obj`` [4, 4] (its velocity is zeroed)."""
        import mujoco
        from scipy.spatial.transform import Rotation

        self._require_started()
        spec = self.spec.object(name)
        if not OBJECT_TYPES[spec.type].free:
            raise ValueError(f"{name!r} ({spec.type}) is fixed to the table; it cannot be moved")
        jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}{GEOM_SEP}free")
        qadr, vadr = self.model.jnt_qposadr[jid], self.model.jnt_dofadr[jid]
        xyzw = Rotation.from_matrix(np.asarray(T_world_obj)[:3, :3]).as_quat()
        q = [*np.asarray(T_world_obj)[:3, 3], xyzw[3], xyzw[0], xyzw[1], xyzw[2]]
        self._set_state(list(range(qadr, qadr + 7)), q, list(range(vadr, vadr + 6)))

    def perturb(self, name: str, T: np.ndarray) -> np.ndarray:
        """Push object ``name`` by ``T`` [4, 4] as an outside hand would; returns the new pose.

        ``T`` is expressed in world axes about the object's own origin: the new pose is
        ``R = R_T R_old``, ``p = p_old + t_T`` (so a pure rotation turns it in place).
        """
        T = np.asarray(T, dtype=np.float64)
        old = self.object_pose(name)
        new = np.eye(4)
        new[:3, :3] = T[:3, :3] @ old[:3, :3]
        new[:3, 3] = old[:3, 3] + T[:3, 3]
        self.set_object_pose(name, new)
        return new

    def set_drawer(self, name: str, opening_m: float) -> None:
        """Open the drawer of cabinet ``name`` to ``opening_m`` [m] (0 = closed)."""
        import mujoco

        self._require_started()
        jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}{GEOM_SEP}slide")
        if jid < 0:
            raise ValueError(f"{name!r} has no drawer")
        lo, hi = self.model.jnt_range[jid]
        m = self.model
        q = [float(np.clip(opening_m, lo, hi))]
        self._set_state([int(m.jnt_qposadr[jid])], q, [int(m.jnt_dofadr[jid])])

    def drawer_opening(self, name: str) -> float:
        import mujoco

        jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}{GEOM_SEP}slide")
        with self._lock:
            return float(self._data().qpos[self.model.jnt_qposadr[jid]])

    def object_boxes(self, name: str) -> np.ndarray:
        """World-axis bounding boxes of object ``name``'s geoms, ``[G, 2, 3]`` (low, high
        corner) [m], ground truth."""
        self._require_started()
        t = self._tables
        if name not in t.object_names[3:]:
            raise KeyError(f"no object named {name!r}; objects: {list(t.object_names[3:])}")
        geoms = np.flatnonzero(t.geom_object == t.object_names.index(name))
        corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
        out = []
        with self._lock:
            d = self._data()
            for g in geoms:
                c, h = self.model.geom_aabb[g, :3], self.model.geom_aabb[g, 3:]
                R = d.geom_xmat[g].reshape(3, 3)
                p = (c + corners * h) @ R.T + d.geom_xpos[g]  # [8, 3]
                out.append((p.min(axis=0), p.max(axis=0)))
        return np.array(out)

    def rests_on(self, name: str, receptacle: str, tolerance_m: float = 0.015) -> dict:
        """Whether object ``name`` rests on (or in) ``receptacle``, from the geometry: a ray
        cast down from its centre (its origin in x/y), past its own geoms, first meets a
        geom of the receptacle (a pan's floor inside the rim, a block's top) within
        ``tolerance_m`` of the object's bottom; and the x/y distance of the two origins [m]."""
        import mujoco

        boxes = self.object_boxes(name)
        T = self.object_pose(name)
        bottom = float(boxes[:, 0, 2].min())
        t = self._tables
        start = np.array([T[0, 3], T[1, 3], bottom + 0.005])
        hit = np.array([-1], dtype=np.int32)
        with self._lock:
            dist = mujoco.mj_ray(
                self.model, self._data(), start, np.array([0.0, 0.0, -1.0]), None, 1,
                t.body_of[name], hit,
            )  # fmt: skip
        g = int(hit[0])
        below = t.object_names[t.geom_object[g]] if dist >= 0 and g >= 0 else None
        part = t.part_names[t.geom_part[g]] if below is not None else None
        gap = None if below is None else float(dist) - 0.005
        return {
            "on": below == receptacle and gap is not None and gap <= tolerance_m,
            "below": below,  # what the ray met first ("table", "pan", ...)
            "below_part": part,  # and its part ("pan/head", "drawer/drawer", ...)
            "gap_m": None if gap is None else round(gap, 4),
            "bottom_m": round(bottom, 4),
            "xy_to_receptacle_m": round(
                float(np.linalg.norm(T[:2, 3] - self.object_pose(receptacle)[:2, 3])), 4
            ),
        }

    def finger_contacts(self) -> set[str]:
        """Part names (``"mug/handle"``) that touch either finger of the hand right now."""
        import mujoco

        self._require_started()
        m = self.model
        fingers = {
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ROBOT_PREFIX + n)
            for n in ("left_finger", "right_finger")
        }
        t = self._tables
        out: set[str] = set()
        with self._lock:
            d = self._data()
            for c in d.contact[: d.ncon]:
                g1, g2 = int(c.geom1), int(c.geom2)
                for a, b in ((g1, g2), (g2, g1)):
                    if m.geom_bodyid[a] in fingers and t.geom_part[b] > 0:
                        out.add(t.part_names[t.geom_part[b]])
        return out

    def robot_contacts(self) -> dict[str, list[str]]:
        """What touches the arm right now: each robot body (``"hand"``, ``"left_finger"``,
        ``"link7"``) with the part names it touches (``"table/top"``), for a reader of a
        blocked motion (judges and benches only)."""
        import mujoco

        self._require_started()
        m, t = self.model, self._tables
        robot = t.part_names.index("robot/arm")
        out: dict[str, set[str]] = {}
        with self._lock:
            d = self._data()
            for c in d.contact[: d.ncon]:
                g1, g2 = int(c.geom1), int(c.geom2)
                for a, b in ((g1, g2), (g2, g1)):
                    if t.geom_part[a] == robot and t.geom_part[b] not in (0, robot):
                        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[a])
                        body = (name or "?").removeprefix(ROBOT_PREFIX)
                        out.setdefault(body, set()).add(t.part_names[t.geom_part[b]])
        return {k: sorted(v) for k, v in sorted(out.items())}

    @property
    def reflexes(self) -> list[tuple[float, float]]:
        """Every contact reflex so far: (simulated time [s], force [N]); ground truth."""
        if self._physics is not None:
            return [tuple(e) for e in self._physics.call("reflexes")["events"]]
        return [] if self._reflex is None else list(self._reflex.events)

    def pause_server(self) -> None:
        """Stop franky-sim's control loop (the arm goes silent, as if its cable were pulled)."""
        self._require_started()
        if self._physics is not None:
            self._physics.call("pause")
            return
        server = self._server
        server.running = False
        if server.async_thread is not None:
            server.async_thread.join(timeout=5)

    def resume_server(self) -> None:
        """Restart the control loop after :meth:`pause_server`; clients must reconnect."""
        self._require_started()
        if self._physics is not None:
            self._physics.call("resume")
        elif not self._server.running:
            self._server.run_async(realtime=self._realtime)

    def wait_sim(self, seconds: float, timeout_s: float | None = None) -> None:
        """Block until ``seconds`` of simulated time have passed, within ``timeout_s`` wall time."""
        t_end = self.sim_time_s + seconds
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else 10 * seconds + 5)
        while self.sim_time_s < t_end:
            if time.monotonic() > deadline:
                raise TimeoutError("the simulation loop is not advancing")
            time.sleep(0.002)

    # ------------------------------------------------------------------ rendering
    def render(
        self, camera: str, *, labels: bool = True, rng: np.random.Generator | None = None
    ) -> Frame:
        """Render ``camera`` now: RGB, metric depth, per-pixel labels and the exact pose.

        Safe to call from any thread: every render runs on the world's one render thread.
        """
        self._require_started()
        if camera not in self.camera_names:
            raise ValueError(f"unknown camera {camera!r}; cameras: {list(self.camera_names)}")
        if self._render_worker is None:
            with self._lock:
                if self._render_worker is None:
                    cfg = self.config
                    self._render_worker = _RenderWorker(self.model, cfg.height, cfg.width)
        return self._render_worker.call(lambda r: self._render_with(r, camera, labels, rng))

    def _render_with(self, r, camera: str, labels: bool, rng) -> Frame:
        import mujoco

        m, rd = self.model, self._render_data
        with self._lock:
            d = self._data()
            rd.qpos[:] = d.qpos
            rd.time = d.time
        mujoco.mj_kinematics(m, rd)
        mujoco.mj_camlight(m, rd)
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        T = np.eye(4)
        # MuJoCo camera axes (x right, y up, looking down -z) -> OpenCV (x right, y down, z fwd).
        T[:3, :3] = rd.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = rd.cam_xpos[cid]
        r.update_scene(rd, camera=cid)
        if self.config.depth_pass == "shared":
            rgb, depth = _rgb_and_depth(r, m)
        else:
            rgb = r.render().copy()
            depth = _depth_pass(r, rd, cid)
        depth[~np.isfinite(depth) | (depth > m.vis.map.zfar * m.stat.extent * 0.99)] = 0.0
        if self.config.depth_noise_m > 0:
            rng = rng or np.random.default_rng()
            depth = np.where(
                depth > 0, depth + rng.normal(0, self.config.depth_noise_m, depth.shape), 0
            ).astype(np.float32)
        lab = None
        if labels:
            r.enable_segmentation_rendering()
            r.update_scene(rd, camera=cid)
            seg = r.render()
            r.disable_segmentation_rendering()
            gid = seg[..., 0]
            is_geom = (gid >= 0) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
            gid = np.where(is_geom, gid, 0)
            t = self._tables
            lab = Labels(
                object_ids=np.where(is_geom, t.geom_object[gid], 0).astype(np.int32),
                part_ids=np.where(is_geom, t.geom_part[gid], 0).astype(np.int32),
                object_names=t.object_names,
                part_names=t.part_names,
            )
        return Frame(
            rgb=rgb,
            depth=depth,
            K=self.intrinsics(),
            T_world_cam=T,
            stamp=float(rd.time),
            camera=camera,
            labels=lab,
        )

    def spec_json(self) -> dict:
        """The scene spec plus the ground truth a benchmark needs (as JSON-ready values)."""
        data = copy.deepcopy(self.spec.to_json())
        if self._started:
            data["ground_truth"] = {
                "T_world_obj": {n: self.object_pose(n).tolist() for n in self.object_names},
                "T_world_base": self.T_world_base.tolist(),
                "T_ee_wrist": self.T_ee_wrist.tolist(),
            }
        return data
