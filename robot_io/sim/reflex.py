"""The FR3's contact reflex, which franky-sim does not simulate.

A real FR3 aborts a motion when the estimated external force on the hand passes its
collision threshold (franky sets 30 N by default) and reports it as a reflex: libfranka
raises ``ControlException("... motion aborted by reflex! ["cartesian_reflex"]")`` and
the arm holds until the client runs its automatic error recovery. franky-sim acknowledges
the collision thresholds and the recovery but never raises a reflex ("collision behavior is
not simulated"), so a hand driven into an obstacle keeps pushing to the end of its
trajectory and franky reports the motion as done. :class:`ContactReflex` closes that gap
on the simulator's side of the wire: it reads MuJoCo's contact forces on the arm each
physics step and, past the threshold, answers the running motion as the arm would.
"""

from __future__ import annotations

import numpy as np

# libfranka's Errors, in wire order: index 7 is "cartesian_reflex" (0 joint position limits,
# 1 cartesian position limits, 2 self collision, 3 joint velocity, 4 cartesian velocity,
# 5 force control safety, 6 joint reflex, 7 cartesian reflex, ...).
CARTESIAN_REFLEX_BIT = 7
REARM_FRACTION = 0.5  # of the threshold: the force that lets the reflex trip again


def external_force_n(
    frames: np.ndarray, forces: np.ndarray, robot_is_geom2: np.ndarray
) -> np.ndarray:
    """The net force [3] [N] (world axes) that contacts exert on the robot.

    frames [C, 3, 3]: each contact's frame (MuJoCo ``contact.frame``, rows = axes);
    forces [C, 3]: each contact's force in its frame (``mj_contactForce``, which is the
    force geom1 exerts on geom2); robot_is_geom2 [C] bool: the robot is the contact's geom2
    (else its geom1). Forces between two robot geoms, or two others, must not be passed in.
    """
    world = np.einsum("cij,ci->cj", frames, forces)  # [C, 3] frame rows -> world
    sign = np.where(robot_is_geom2, 1.0, -1.0)[:, None]
    return (sign * world).sum(axis=0)


class ContactReflex:
    """Aborts the running motion of a franky-sim robot server when the net contact force on
    the arm (links, hand and fingers) rises past ``threshold_n`` [N], as the FR3's reflex does.

    ``check`` runs in franky-sim's control loop, right after each physics step, with the
    physics lock held. Each reflex is appended to :attr:`events` (simulated time [s], force
    [N]) for a test or bench to read as ground truth.
    """

    def __init__(self, model, threshold_n: float, robot_prefix: str):
        import mujoco

        if not threshold_n > 0:
            raise ValueError(f"reflex threshold_n must be > 0 [N], got {threshold_n}")
        self.threshold_n = float(threshold_n)
        names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)
        ]
        robot_body = np.array([n.startswith(robot_prefix) for n in names], dtype=bool)
        self._geom_is_robot = robot_body[model.geom_bodyid]  # [ngeom]
        self._model = model
        self._force6 = np.zeros(6)
        self._reflexed = False  # the last motion ended in a reflex (until the next one starts)
        self._motion = 0  # the motion id watched
        # A motion that starts in contact, pressing on the obstacle that stopped the last
        # one, can back out of it, as an operator backs a real arm out: the reflex arms only
        # once the force has fallen to REARM_FRACTION of the threshold. (An arm held on a
        # block pressed it with 30-35 N, around the threshold: without the margin its noise
        # tripped the reflex again as the hand rose.)
        self._armed = False
        self._stale_command: tuple | None = None  # O_T_EE_c at the last reflex (see check)
        self.events: list[tuple[float, float]] = []

    def force_n(self, data) -> float:
        """The magnitude of the net external contact force on the robot now [N]."""
        import mujoco

        n = data.ncon
        if n == 0:
            return 0.0
        g1 = self._geom_is_robot[data.contact.geom1[:n]]
        g2 = self._geom_is_robot[data.contact.geom2[:n]]
        idx = np.flatnonzero(g1 != g2)  # robot against the world
        if not len(idx):
            return 0.0
        forces = np.empty((len(idx), 3))
        for k, i in enumerate(idx):
            mujoco.mj_contactForce(self._model, data, int(i), self._force6)
            forces[k] = self._force6[:3]
        frames = data.contact.frame[:n][idx].reshape(-1, 3, 3)
        return float(np.linalg.norm(external_force_n(frames, forces, g2[idx])))

    def check(self, data, server) -> None:
        """Abort ``server``'s (a franky-sim ``FrankaRobotServer``) running motion when the
        contact force is past the threshold; the arm then holds where it is."""
        from franky_sim.franka_robot_protocol import MoveStatus, RobotCommand
        from franky_sim.franka_server import BaseCommand

        motion = server.current_motion_id
        if not motion or not server.tcp_connected:
            return
        force = self.force_n(data)
        released = force <= REARM_FRACTION * self.threshold_n
        if motion != self._motion:  # a new motion clears the last one's errors
            self._motion, self._reflexed = motion, False
            self._armed = released
        self._armed = self._armed or released
        if force <= self.threshold_n or not self._armed:
            return  # (not armed: it started pressing on what stopped the last one)
        self.events.append((float(data.time), force))
        self._reflexed = True
        # The last Cartesian command, inside the obstacle, stays in franky-sim's state; the
        # next Cartesian motion would start from it (franky starts from O_T_EE_c) and push
        # on into the obstacle. Until a new command replaces it, the state says the arm's
        # measured pose instead, as the FR3 does after its reflex.
        self._stale_command = tuple(server.robot_state.O_T_EE_c)
        BaseCommand.send_response(
            server._tcp_socket, RobotCommand.kMove, motion, MoveStatus.kReflexAborted
        )
        # Idle, holding the joints where they are now (not the commanded ones inside the
        # obstacle), as the arm does after its reflex.
        server._reset_state()

    def state_bytes(self, server) -> bytes:
        """``server``'s robot state on the wire, with ``cartesian_reflex`` as its reflex
        reason after a reflex (libfranka's ``last_motion_errors``, which it names in the
        exception)."""
        state = server.robot_state
        if self._stale_command is not None:
            if tuple(state.O_T_EE_c) == self._stale_command:
                state = state.replace(O_T_EE_c=state.O_T_EE, O_T_EE_d=state.O_T_EE)
            else:  # a new Cartesian command: franky started from the measured pose
                self._stale_command = None
        if self._reflexed:
            reason = [False] * len(state.reflex_reason)
            reason[CARTESIAN_REFLEX_BIT] = True
            state = state.replace(reflex_reason=tuple(reason))
        return state.pack_state()
