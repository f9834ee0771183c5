"""The simulated robot process: a steel structure, a depth camera and the robot's kinematics.

It stands in for the robot's driver, with the same keys:

- ``control/cmd_vel`` in: the newest command is applied while it is fresh. Expiry is checked
  at every kinematics step (``step_rate_hz``), so the robot stops within one step of the
  last command's ``expires_ns`` when commands stop coming (a lost link, a dead controller).
- ``state/odom`` out at ``pose_rate_hz`` (the executed velocities with it): the wheel
  odometry pose in ``odom`` (:class:`bridgenav.sim.odometry.WheelOdometry`: 2 % scale error
  and 0.5 deg/m heading drift by default, none with ``odometry_drift = false``).
- ``sim/truth_pose`` out at the same rate: the true pose in ``map``, for tests and outside
  observers only (no service reads it).
- ``sensor/cloud`` out: a frame of :class:`bridgenav.sim.camera.DepthCamera` from the true
  pose, carrying the odometry pose at capture, the camera extrinsic and the camera's view
  footprint on the steel plane (``view_xy``), every ``1 / cloud_rate_hz`` and whenever a
  ``mission/goal`` asks for a frame (``request_frame``). Frames are ray-cast in a thread of
  their own, so the kinematics never wait for the camera.

Every command passes the driver's safety gate (:mod:`bridgenav.safety`, the contract a
real driver keeps too): clamped to the robot's limits, applied at most ``lifetime_s`` from
receipt whatever its expiry says, and each step is taken only if it keeps the feet on the
steel the robot knows (:class:`~bridgenav.services.known_steel.KnownSteel`, in ``map``),
from where the robot believes it is: its odometry mapped by the localizer's ``T_map_odom``
(``state/localization``; identity before the first, as ``map`` is anchored where odometry
starts). A real driver knows no better, and the map is drawn where the robot believed it
was: checked from the true pose instead, the gate refused safe steps wherever the odometry
had drifted, the controller fell 8 cm behind its reference and aborted (measured on the
grid). A clamped or refused command and a refused step are reported as
``CommandRefusedError`` events (once per change, not every step).

It alone knows the ground truth: every kinematics step checks both feet against the true
steel (PIBC), and each time the robot goes from on-steel to off-steel it publishes an
``OffSteelError`` on ``events/sim_robot`` (pose and count in the message). The demo counts
off-steel poses itself, independently, from the published poses and the same ground truth.
"""

from __future__ import annotations

import threading

import numpy as np

from bridgenav.config import SimRobotSettings
from bridgenav.errors import BridgenavError
from bridgenav.layout import load_layout
from bridgenav.localization import compose
from bridgenav.msgs import (
    LocalizationStatusMsg,
    MissionGoalMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    VelocityCommandMsg,
    keys,
)
from bridgenav.pibc import poses_safe, prepare_steel
from bridgenav.robot import RobotModel
from bridgenav.safety import (
    AdmittedCommand,
    CommandRefusedError,
    admit_command,
    step_keeps_feet_on,
)
from bridgenav.services import runner
from bridgenav.services.common import Latest
from bridgenav.services.known_steel import KnownSteel
from bridgenav.services.runner import Service, TypedPublisher
from bridgenav.sim.camera import CameraConfig, DepthCamera, mount
from bridgenav.sim.odometry import WheelOdometry
from bridgenav.sim.robot import SimRobot
from bridgenav.sim.structures import SteelStructure, make_structure

__all__ = ["OffSteelError", "run"]

#: The longest wall-clock gap integrated as one step: after a longer stall (CPU starved)
#: the robot does not jump. On a simulated clock k times faster the step is k times longer
#: (in simulated seconds), or the robot would fall behind its commands at every hiccup.
_MAX_STALL_S = 0.05


class OffSteelError(BridgenavError):
    """The simulated robot's feet left the steel (ground truth)."""


class _Camera:
    """Captures and publishes a frame on request or on a period, off the kinematics loop."""

    def __init__(self, svc: Service, settings: SimRobotSettings, structure: SteelStructure,
                 out: TypedPublisher[PointCloudMsg], pose: _SharedPose) -> None:
        self.svc = svc
        self.structure = structure
        self.out = out
        self.pose = pose
        self.camera = DepthCamera(CameraConfig(extrinsic=mount(settings.camera_mount)))
        self.extrinsic = RigidTransformMsg.from_transform(self.camera.config.extrinsic)
        self.view_xy = self.camera.view_xy()
        self.period_s = 1.0 / settings.cloud_rate_hz if settings.cloud_rate_hz > 0 else None
        self.seed = settings.seed
        self.requested = threading.Event()
        self.request_key = keys.goal(svc.robot_id)

    def run(self) -> None:
        frame = 0
        while not self.svc.stopping:
            wait_s = self.period_s if self.period_s is not None else 0.5
            asked = self.requested.wait(self.svc.clock.wall_s(wait_s))
            if self.svc.stopping:
                return
            if not asked and self.period_s is None:
                continue
            self.requested.clear()
            with self.svc.guard(self.request_key):
                self._capture(frame)
            frame += 1

    def _capture(self, frame: int) -> None:
        stamp = self.svc.clock.now_ns()
        pose, odom = self.pose.get()
        shot = self.camera.capture(self.structure, pose, seed=self.seed + frame)
        self.out.put(PointCloudMsg(
            header=self.out.header("camera", stamp_ns=stamp),
            points=np.ascontiguousarray(shot.points),
            robot_pose=Pose2DMsg(x_m=float(odom[0]), y_m=float(odom[1]), yaw_rad=float(odom[2])),
            base_z_m=self.structure.top_z_m, camera_extrinsic=self.extrinsic,
            view_xy=self.view_xy,
        ))
        self.svc.log.info("frame %d: %d points from (%.3f, %.3f, %.3f), odometry "
                          "(%.3f, %.3f, %.3f)", frame, len(shot.points), *pose, *odom)


def _admit(svc: Service, key: str, c: VelocityCommandMsg, now_ns: int, robot: RobotModel,
           previous: AdmittedCommand | None, lifetime_s: float) -> AdmittedCommand | None:
    """The gate's verdict on a new command (reported when clamped or refused); a refused
    command replaces the previous one by nothing, so the robot stops."""
    try:
        a = admit_command(c.v_mps, c.omega_radps, stamp_ns=c.header.stamp_ns,
                          expires_ns=c.expires_ns, received_ns=now_ns, robot=robot,
                          lifetime_s=lifetime_s)
    except CommandRefusedError as err:
        svc.report(err, input_key=key, input_seq=c.header.seq)
        return None
    if a.clamped and not (previous is not None and previous.clamped):
        svc.report(CommandRefusedError(f"command clamped: {a.reason}"), input_key=key,
                   input_seq=c.header.seq)
    return a


class _SharedPose:
    """The true and the odometry pose of one instant, written by the kinematics loop, read
    by the camera thread (together, so a frame's two poses belong to the same step)."""

    def __init__(self, pose: np.ndarray) -> None:
        self._lock = threading.Lock()
        self._poses = (np.array(pose, dtype=np.float64), np.array(pose, dtype=np.float64))

    def set(self, pose: np.ndarray, odom: np.ndarray) -> None:
        with self._lock:
            self._poses = (np.array(pose, dtype=np.float64), np.array(odom, dtype=np.float64))

    def get(self) -> tuple[np.ndarray, np.ndarray]:
        """``(true pose in map, odometry pose in odom)``."""
        with self._lock:
            return self._poses[0].copy(), self._poses[1].copy()


def run(settings: SimRobotSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    structure = (load_layout(settings.layout) if settings.layout is not None
                 else make_structure(settings.shape, seed=settings.structure_seed))
    robot = settings.robot.model()
    truth = prepare_steel(structure.steel)
    start = (np.asarray(settings.start_pose, dtype=np.float64) if settings.start_pose
             else np.array(structure.view_pose))
    sim = SimRobot(start, rate_hz=settings.step_rate_hz, slip_v=settings.slip_v,
                   slip_omega=settings.slip_omega, noise_v_mps=settings.noise_v_mps,
                   noise_omega_radps=settings.noise_omega_radps, seed=settings.seed)
    odometry = WheelOdometry(start, errors=settings.odometry_errors(), seed=settings.seed)
    shared = _SharedPose(start)
    with runner.service(settings) as svc:
        rid = svc.robot_id
        cmd = Latest(svc, keys.cmd_vel(rid), VelocityCommandMsg)
        located = Latest(svc, keys.localization(rid), LocalizationStatusMsg)
        map_from_odom = np.zeros(3)
        goals = svc.subscriber(keys.goal(rid), MissionGoalMsg)
        odoms = svc.publisher(keys.odom(rid), RobotPoseMsg)
        truths = svc.publisher(keys.truth_pose(rid), RobotPoseMsg)
        camera = _Camera(svc, settings, structure, svc.publisher(keys.cloud(rid), PointCloudMsg),
                         shared)

        def listen_for_requests() -> None:
            for goal in svc.messages(goals, MissionGoalMsg):
                if goal.request_frame:
                    camera.requested.set()

        # Worker threads whose death ends the process (exit 1, systemd restarts it): a dead
        # goal listener would leave a robot that never takes another frame.
        svc.thread(listen_for_requests, "sim-goals")
        svc.thread(camera.run, "sim-camera")
        svc.ready()
        svc.log.info("%s (seed %d) from pose (%.3f, %.3f, %.3f)", structure.name,
                     structure.seed, *start)
        off_steel = 0
        was_safe = True
        pose_every = max(1, round(settings.step_rate_hz / settings.pose_rate_hz))
        clock = svc.clock
        last = clock.monotonic()
        known = KnownSteel(svc).start()
        admitted = None
        step_refused = False
        for tick in svc.every(1.0 / settings.step_rate_hz):
            now = clock.monotonic()
            dt, last = min(now - last, _MAX_STALL_S * clock.scale), now
            steel = known.region
            c = cmd.poll()
            status = located.poll()
            if status is not None:
                map_from_odom = status.map_from_odom.as_array()
            now_ns = clock.now_ns()  # the step's time: receipt, freshness, the pose's stamp
            if c is not None:
                admitted = _admit(svc, cmd.key, c, now_ns, robot, admitted,
                                  settings.command_lifetime_s)
            v, omega = 0.0, 0.0
            if admitted is not None and admitted.is_fresh(now_ns):
                v, omega = admitted.v_mps, admitted.omega_radps
                here = compose(map_from_odom, odometry.pose)
                if step_keeps_feet_on(steel, here, v, omega, dt, robot):
                    truth_was = np.asarray(sim.pose, dtype=np.float64)
                    odometry.update(truth_was, sim.step(v, omega, dt))
                    step_refused = False
                else:
                    if not step_refused:
                        svc.report(CommandRefusedError(
                            f"step refused: v={v:.3f} m/s, omega={omega:.3f} rad/s from "
                            f"({here[0]:.3f}, {here[1]:.3f}, {here[2]:.3f}) would take a foot "
                            f"off the robot's steel ({known.source})"), input_key=cmd.key)
                    step_refused = True
                    v, omega = 0.0, 0.0
            # else: no fresh command, the robot stands still (brakes on, no velocity noise)
            pose = np.asarray(sim.pose, dtype=np.float64)
            odom = odometry.pose
            shared.set(pose, odom)
            safe = bool(poses_safe(truth, pose[None], robot)[0])
            if not safe:
                off_steel += 1
                if was_safe:
                    svc.report(OffSteelError(
                        f"feet off the steel at ({pose[0]:.3f}, {pose[1]:.3f}, "
                        f"{pose[2]:.3f}); {off_steel} off-steel steps so far"
                    ), input_key=cmd.key)
            was_safe = safe
            if tick % pose_every == 0:
                for pub, frame, p in ((odoms, "odom", odom), (truths, "map", pose)):
                    pub.put(RobotPoseMsg(
                        header=pub.header(frame, stamp_ns=now_ns),
                        x_m=float(p[0]), y_m=float(p[1]), yaw_rad=float(p[2]),
                        v_mps=float(v), omega_radps=float(omega),
                    ))
        svc.log.info("stopped after %d off-steel steps", off_steel)
