"""The localizer process: odometry and frames in; the pose in ``map`` and the steel map out.

- ``state/odom`` in (``odom``): each odometry pose is published at once on ``state/pose`` as
  ``T_map_odom o odom`` (``map``), a new ``T_map_odom`` blended in over ``blend_s``. Frames
  are registered in a *worker process* of the service, so registration never holds this
  process's interpreter lock: the pose keeps the odometry rate whatever a frame costs (with
  frames in a thread of the same process, a loaded machine saw 0.5 s without a pose, and
  the motion controller aborted).
- ``sensor/cloud`` in (a ring of one: a frame arriving while the last is registered replaces
  any older one waiting), its bytes handed to the worker: decode,
  :func:`bridgenav.localization.plane_frame`, then
  :meth:`bridgenav.localization.Localizer.process` (register to the map from the odometry
  guess, update ``T_map_odom`` along the constrained directions, fuse the frame). The
  worker answers with the new ``T_map_odom``, the status, the map when it is to be published
  (below) and the error, if any.
- ``state/localization`` out (:class:`~bridgenav.msgs.LocalizationStatusMsg`) after each
  frame and every second: ``registered``, or ``dead_reckoning`` (no frame for
  ``dead_reckoning_after_s``, or the last frame did not register), with ``T_map_odom``.
- ``map/steel`` out (:class:`~bridgenav.msgs.SteelMapMsg`) when frames changed it, at most
  every ``map_period_s`` (a change between two due frames goes with the next), and unchanged
  again every ``map_refresh_s``; latched, so a query on the same key gets the newest map
  (:meth:`~bridgenav.services.runner.Service.fetch`).

Frames that cannot be used are typed error events on ``events/localizer``: ``NoPlaneError``
(no dominant plane), ``RegistrationError`` (too little outline), ``FarFromMapError`` (the
view does not overlap the known map), ``ImplausibleCorrectionError`` (a correction larger
than the drift explains: refused, the frame not fused), ``InvalidInputError`` (a cloud
without ``view_xy``), ``CodecError``. The pose is then odometry propagated from the last good
``T_map_odom``.

With ``state_dir`` set (default ``$STATE_DIRECTORY``), the worker saves its state there
after every frame (:meth:`~bridgenav.localization.Localizer.save`; the map when it changed,
at most every ``save_period_s``) and a restarted localizer continues from it: the same
``T_map_odom`` from its first pose, the same map on ``map/steel`` at once. A state that
cannot be read is a ``LocalizerStateError`` event, and the localizer starts afresh.
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Literal

import numpy as np

from bridgenav.config import LocalizerSettings, SimClock
from bridgenav.errors import BridgenavError, InvalidInputError
from bridgenav.localization import (
    Localizer,
    LocalizerConfig,
    LocalizerStateError,
    PlaneFrame,
    compose,
    plane_frame,
)
from bridgenav.msgs import (
    CodecError,
    Header,
    LocalizationStatusMsg,
    PointCloudMsg,
    Pose2DMsg,
    RobotPoseMsg,
    SteelMapMsg,
    decode,
    keys,
)
from bridgenav.services import runner
from bridgenav.services.clock import Clock
from bridgenav.steel_map import SteelMap

__all__ = ["run", "steel_map_message"]

#: How long the worker may take to end once its pipe is closed (it is idle or finishing one
#: frame) before it is killed: the whole stop stays within the launcher's 5 s grace.
_WORKER_EXIT_S = 1.5


def steel_map_message(steel_map: SteelMap, *, header: Header) -> SteelMapMsg:
    """The wire message of a steel map (its states over every allocated tile)."""
    grid = steel_map.states()
    rows, cols = grid.states.shape
    return SteelMapMsg(
        header=header, resolution_m=grid.resolution_m, origin_x_m=grid.origin_xy_m[0],
        origin_y_m=grid.origin_xy_m[1], rows=rows, cols=cols,
        cells_zlib=SteelMapMsg.compress(grid.states), frames_fused=steel_map.frames_fused,
    )


@dataclass(frozen=True, slots=True)
class _Report:
    """What the worker answers for one frame (pickled across the pipe)."""

    seq: int
    map_from_odom: tuple[float, float, float]
    mode: Literal["registered", "dead_reckoning"]
    stamp_ns: int | None
    frames_fused: int
    information: tuple[float, float, float] | None
    constrained: int
    message: str
    error: BridgenavError | None         # exceptions pickle: the type travels too
    steel_map: SteelMapMsg | None        # when due, and changed since the last sent or stale
    log: str
    save_error: str | None = None        # the last save failed (said once until it works)
    changed: bool = False                # this frame changed the map


@dataclass(frozen=True)
class _Start:
    """What the worker answers first: the state it starts from."""

    map_from_odom: tuple[float, float, float]
    steel_map: SteelMapMsg | None        # a restored map, stamped with its newest frame
    error: LocalizerStateError | None    # a saved state that could not be read or written
    log: str


def _frame_report(loc: Localizer, data: bytes, map_due: bool, resend: bool) -> _Report:
    """Decode one cloud, process it, and say what happened; the map goes with it when it is
    due and this frame changed it or ``resend`` (an earlier change not sent yet, or a map
    due again unchanged)."""
    try:
        cloud = decode(data, PointCloudMsg)
    except CodecError as err:
        return _Report(0, tuple(loc.map_from_odom), "dead_reckoning", None,
                       loc.map.frames_fused, None, 0, f"CodecError: {err}",
                       err, None, f"undecodable cloud: {err}")
    o = cloud.robot_pose
    frame: PlaneFrame | BridgenavError
    if cloud.view_xy is None:
        frame = InvalidInputError(
            "the cloud has no view_xy (the camera's view footprint); it cannot be registered")
        view = np.zeros((0, 2))
    else:
        view = cloud.view_xy
        try:
            frame = plane_frame(cloud.points, cloud.camera_extrinsic.to_transform())
        except BridgenavError as err:
            frame = err
    out = loc.process(frame, view, [o.x_m, o.y_m, o.yaw_rad], stamp_ns=cloud.header.stamp_ns)
    reg = out.registration
    changed = out.fusion is not None and out.fusion.n_changed > 0
    message = (f"{type(out.error).__name__}: {out.error}" if out.error is not None
               else reg.message if reg is not None else "")
    steel = (steel_map_message(loc.map, header=Header.now("map"))
             if map_due and (changed or resend) and loc.map.frames_fused else None)
    log = (f"frame {cloud.header.seq}: {out.mode}; pose ({out.pose[0]:.3f}, {out.pose[1]:.3f}, "
           f"{out.pose[2]:.3f})"
           + ("" if reg is None else
              f", {reg.n_constrained}/3 constrained, rms {reg.rms_m:.4f} m")
           + "; " + ", ".join(f"{k} {1e3 * v:.0f} ms" for k, v in out.timings_s.items()))
    return _Report(
        cloud.header.seq, tuple(float(v) for v in out.map_from_odom), out.mode, out.stamp_ns,
        loc.map.frames_fused,
        None if reg is None else tuple(float(max(v, 0.0)) for v in reg.eigenvalues),
        0 if reg is None else reg.n_constrained, message[:2000],
        out.error, steel, log, changed=changed)


def _worker(conn: Connection, config: dict[str, Any], state_dir: Path | None,
            save_period_s: float, sim_clock: SimClock) -> None:
    """The worker process: its start state, then frames in, reports out, until the pipe
    closes; with ``state_dir``, the state is saved after each frame."""
    # A stop signal sent to the whole process group must stop the service, not this worker
    # first: its death mid-shutdown made the frame thread fail and the service exit non-zero.
    # The worker ends when the service closes the pipe (or exits: it is a daemon process).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    cfg = LocalizerConfig(**config)
    clock = Clock(sim_clock)
    loc, error = None, None
    if state_dir is not None:
        try:
            state_dir.mkdir(parents=True, exist_ok=True)
            loc = Localizer.restore(state_dir, cfg)
        except LocalizerStateError as err:
            error = err
        except OSError as err:
            error = LocalizerStateError(f"state_dir {str(state_dir)!r} is not usable ({err}); "
                                        "nothing is saved")
            state_dir = None
    if loc is None:
        conn.send(_Start(tuple(np.zeros(3)), None, error,
                         "no saved state: the first frame anchors map" if error is None
                         else f"starting afresh: {error}"))
        loc = Localizer(cfg)
    else:
        t = loc.map_from_odom
        stamp = loc.map_stamp_ns if loc.map_stamp_ns is not None else clock.now_ns()
        steel = (steel_map_message(loc.map, header=Header(stamp_ns=stamp, frame_id="map"))
                 if loc.map.frames_fused else None)
        conn.send(_Start(tuple(float(v) for v in t), steel, None,
                         f"restored from {state_dir}: {loc.map.frames_fused} frames fused, "
                         f"T_map_odom ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f})"))
    unsaved_map, last_map_save = False, -np.inf
    failed: str | None = None  # a save error for the next reply, said once until it works
    said: str | None = None
    unsent = False  # a change since the last map sent: frames between due times change it
    while True:
        try:
            data, map_due, refresh = conn.recv()
        except EOFError:
            return
        report = _frame_report(loc, data, map_due, unsent or refresh)
        unsent = (unsent or report.changed) and report.steel_map is None
        try:
            conn.send(replace(report, save_error=failed))
        except (BrokenPipeError, ConnectionResetError):
            return  # the service stopped with this frame in flight: nobody reads it
        if state_dir is None or not loc.map.frames_fused:
            continue  # nothing to keep before the first frame anchors the map
        # after the reply: saving never delays the frame's T_map_odom
        fused = loc.last.fusion if loc.last is not None else None
        unsaved_map |= fused is not None and fused.n_changed > 0
        now = clock.monotonic()
        with_map = unsaved_map and now - last_map_save >= save_period_s
        try:
            loc.save(state_dir, with_map=with_map)
        except OSError as err:
            message = f"cannot save the state in {str(state_dir)!r}: {err}"
            failed, said = (message if message != said else None), message
            continue
        failed = said = None
        if with_map:
            unsaved_map, last_map_save = False, now


class _State:
    """What the frame thread shares with the odometry loop and the status thread.

    A new ``T_map_odom`` is blended in over ``blend_s`` (linearly in x, y, yaw) rather than
    jumped to: a frame's correction of a few millimetres then reaches the motion controller
    as a smooth drift, not as a step it would chase.
    """

    def __init__(self, blend_s: float, map_from_odom: np.ndarray, clock: Clock) -> None:
        self.lock = threading.Lock()
        self.clock = clock
        self.blend_s = blend_s
        self.map_from_odom = map_from_odom.copy()  # the newest, from the worker
        self._from = map_from_odom.copy()          # what was in use when it arrived
        self._since_s = -np.inf
        self.last: _Report | None = None
        self.last_frame_s: float | None = None

    def update(self, map_from_odom: np.ndarray, report: _Report) -> None:
        now = self.clock.monotonic()
        with self.lock:
            self._from = self._blended(now)
            self.map_from_odom = map_from_odom
            self._since_s = now
            self.last = report
            self.last_frame_s = now

    def in_use(self) -> np.ndarray:
        """``T_map_odom`` for a pose published now."""
        with self.lock:
            return self._blended(self.clock.monotonic())

    def _blended(self, now: float) -> np.ndarray:
        f = 1.0 if self.blend_s <= 0 else min(1.0, (now - self._since_s) / self.blend_s)
        d = self.map_from_odom - self._from
        d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
        return self._from + f * d


def _status_msg(state: _State, header: Header, settings: LocalizerSettings
                ) -> LocalizationStatusMsg:
    with state.lock:
        last, seen_s, t = state.last, state.last_frame_s, state.map_from_odom
    age = None if seen_s is None else state.clock.monotonic() - seen_s
    fresh = age is not None and age <= settings.dead_reckoning_after_s
    message = "" if last is None else last.message
    if not fresh:
        message = ("no frame yet" if age is None else f"no frame for {age:.1f} s") + (
            f"; {message}" if message else "")
    return LocalizationStatusMsg(
        header=header, mode=last.mode if fresh and last is not None else "dead_reckoning",
        map_from_odom=Pose2DMsg(x_m=float(t[0]), y_m=float(t[1]), yaw_rad=float(t[2])),
        frames_fused=0 if last is None else last.frames_fused,
        last_registration_ns=None if last is None else last.stamp_ns,
        information=None if last is None else last.information,
        constrained=0 if last is None else last.constrained, message=message[:2000])


def run(settings: LocalizerSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    config = {k: getattr(settings, k) for k in ("resolution_m", "method", "min_information")
              if getattr(settings, k) is not None}
    ours, theirs = multiprocessing.get_context("spawn").Pipe()
    worker = multiprocessing.get_context("spawn").Process(
        target=_worker, args=(theirs, config, settings.state_dir, settings.save_period_s,
                              settings.clock),
        name="localizer-worker", daemon=True)
    worker.start()
    theirs.close()
    try:
        start: _Start = ours.recv()
        # the service (and its svc.clock) starts after the worker's first reply
        state = _State(settings.blend_s, np.array(start.map_from_odom), Clock(settings.clock))
        with runner.service(settings) as svc:
            rid = svc.robot_id
            odoms = svc.subscriber(keys.odom(rid), RobotPoseMsg)
            clouds = svc.subscriber(keys.cloud(rid), PointCloudMsg)
            poses = svc.publisher(keys.pose(rid), RobotPoseMsg)
            status = svc.publisher(keys.localization(rid), LocalizationStatusMsg)
            maps = svc.publisher(keys.steel_map(rid), SteelMapMsg, latch=True)
            cloud_key = keys.cloud(rid)
            svc.log.info("%s", start.log)
            if start.error is not None:
                svc.report(start.error, input_key=str(settings.state_dir))
            if start.steel_map is not None:
                maps.put(start.steel_map.model_copy(update={"header": maps.header(
                    "map", stamp_ns=start.steel_map.header.stamp_ns)}))

            def frames() -> None:
                last_map = -np.inf
                for sample in clouds:
                    if svc.stopping:
                        return
                    since = svc.clock.monotonic() - last_map
                    ours.send((sample.payload.to_bytes(), since >= settings.map_period_s,
                               since >= settings.map_refresh_s))
                    # a stop must not wait for the frame in flight (the worker is killed if
                    # it takes too long, see _WORKER_EXIT_S)
                    while not ours.poll(0.1):
                        if svc.stopping:
                            return
                    report: _Report = ours.recv()
                    state.update(np.array(report.map_from_odom), report)
                    svc.log.info("%s", report.log)
                    if report.error is not None:
                        svc.report(report.error, input_key=cloud_key, input_seq=report.seq)
                    if report.save_error is not None:
                        svc.report(LocalizerStateError(report.save_error),
                                   input_key=str(settings.state_dir))
                    status.put(_status_msg(state, status.header("map"), settings))
                    if report.steel_map is not None:
                        maps.put(report.steel_map.model_copy(
                            update={"header": maps.header("map")}))
                        last_map = svc.clock.monotonic()

            def heartbeat() -> None:
                while not svc.wait(1.0 / settings.status_rate_hz):
                    status.put(_status_msg(state, status.header("map"), settings))

            svc.thread(frames, "localizer-frames")
            svc.thread(heartbeat, "localizer-status")
            svc.ready()
            for odom in svc.messages(odoms, RobotPoseMsg):
                with svc.guard(odoms.key_expr, odom):
                    p = compose(state.in_use(), [odom.x_m, odom.y_m, odom.yaw_rad])
                    poses.put(RobotPoseMsg(
                        header=poses.header("map", stamp_ns=odom.header.stamp_ns),
                        x_m=float(p[0]), y_m=float(p[1]), yaw_rad=float(p[2]),
                        v_mps=odom.v_mps, omega_radps=odom.omega_radps,
                    ))
    finally:
        ours.close()
        worker.join(timeout=_WORKER_EXIT_S)
        if worker.is_alive():
            # its state is saved atomically after every frame: at most the frame in flight
            # is lost, and the stop stays within a launcher's (or systemd's) grace
            logging.getLogger(f"bridgenav.{settings.name}").warning(
                "the worker (pid %s) has not ended %g s after its pipe closed; killing it",
                worker.pid, _WORKER_EXIT_S)
            worker.kill()
            worker.join(timeout=_WORKER_EXIT_S)
