"""The mission process: the executive that drives inspection frames end to end, and keeps
the mission's state so that a restarted process continues the same mission.

It waits (with a deadline) for the liveliness token of every service in ``services``,
reporting which are missing; then, from the robot's current pose, publishes a
``mission/goal`` that asks for a fresh frame, and follows the frame through structure,
route, path, trajectory and execution, each with a deadline. Coverage is measured from the
executed poses (``state/pose``) over the perceived structure's bars
(:func:`bridgenav.progress.inspected_spans`, through
:class:`bridgenav.executive.MissionExecutive`). ``mission/status`` reports the phase, the
progress, the coverage of every bar and a message: DONE when every bar is inspected and the
controller reports the trajectory complete, FAILED with the reason otherwise (a deadline, a
typed error event from the service of the current stage, the feet off the steel, a bar
missed). The liveliness of every other process is fed to the executive: losing one the frame
needs (the controller while executing...) PAUSES it, reported at once on ``mission/status``;
when it is back, a new goal for the same frame is published from the current pose with the
bars inspected so far.

State (:class:`bridgenav.mission_store.MissionStore` in ``state_dir``, one writer): every
executed pose, the phase and goal in flight, the frame's structure, the inspected spans and
the newest steel map (``map/steel``, kept in its wire form as the ``steel_map`` blob) are
stored as they change, one transaction per loop tick, and a goal's id is stored before
the goal is published. At start the store's content is handed to the executive
(:class:`bridgenav.executive.PriorState`): the plan the previous life left in flight is
adopted, then the stored frame is continued with what the pose record has not covered. The
logic is pure and lives in :mod:`bridgenav.executive`; this module only moves messages and
state in and out.
"""
from __future__ import annotations

import contextlib
import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from bridgenav.config import MissionSettings
from bridgenav.errors import InvalidInputError
from bridgenav.executive import FrameRecord, GoalRequest, MissionExecutive, Phase, PriorState
from bridgenav.mission_store import GoalInFlight, MissionStore
from bridgenav.msgs import (
    BarCoverageMsg,
    ClusterMsg,
    CodecError,
    ControlProgressMsg,
    ErrorEventMsg,
    Header,
    MissionGoalMsg,
    MissionStatusMsg,
    PathMsg,
    Pose2DMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureMsg,
    TrajectoryMsg,
    decode,
    encode,
    keys,
)
from bridgenav.services import runner
from bridgenav.services.common import Latest, drain
from bridgenav.services.runner import Service, TypedPublisher
from bridgenav.steel_map import STEEL, StateGrid, SteelMap
from bridgenav.whole_bridge import BridgeGoal, MapContradictionError, WholeBridge

__all__ = ["run"]

_TICK_S = 0.05


class _Alive:
    """Live liveliness tokens under ``health/*`` (a history subscriber, callback-light), and
    the changes not yet taken by the loop: losses first, then returns.

    A token lost is reported at once (once per loss, whether or not its return was); a token
    back (or there at start) is reported, and counts as present for :meth:`missing`, only
    once it has stayed ``hold_s`` of wall time: measured in the link-loss test, the base
    station's tokens reappeared for about a second while the link was still cut, and the
    mission resumed into a route that could not arrive."""

    def __init__(self, session: zenoh.Session, robot_id: str, *, hold_s: float = 2.0) -> None:
        self._lock = threading.Lock()
        self._hold_s = hold_s
        self._alive: dict[str, float] = {}         # name -> wall time its token appeared
        self._up: set[str] = set()                 # reported present
        self._down: set[str] = set()               # reported lost, not back since
        self._lost: list[str] = []                 # losses not yet taken
        self._sub = session.liveliness().declare_subscriber(
            keys.health_all(robot_id), self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.setdefault(name, time.monotonic())
                return
            self._alive.pop(name, None)
            self._up.discard(name)
            if name not in self._down:
                self._down.add(name)
                self._lost.append(name)

    def changes(self) -> list[tuple[bool, str]]:
        """(back, name) of every change since the last call: losses, then settled returns."""
        now = time.monotonic()
        with self._lock:
            out = [(False, name) for name in self._lost]
            self._lost.clear()
            for name, since in sorted(self._alive.items(), key=lambda kv: kv[1]):
                if name not in self._up and now - since >= self._hold_s:
                    self._up.add(name)
                    self._down.discard(name)
                    out.append((True, name))
        return out

    def missing(self, names: tuple[str, ...]) -> list[str]:
        """Of ``names``, those not reported present (by :meth:`changes`)."""
        with self._lock:
            return [n for n in names if n not in self._up]


def _status(out: TypedPublisher[MissionStatusMsg], ex: MissionExecutive) -> MissionStatusMsg:
    r = ex.report
    return MissionStatusMsg(
        header=out.header("map"), goal_id=r.goal_id, state=r.phase,
        progress=min(1.0, max(0.0, r.progress)),
        coverage=tuple(BarCoverageMsg(bar_id=b.bar_id, inspected=b.inspected,
                                   fraction=min(1.0, max(0.0, b.fraction))) for b in r.bars),
        message=r.message[:2000],
    )


def _prior(store: MissionStore, svc: Service) -> PriorState | None:
    """What the store holds of earlier lives (None for a new mission)."""
    record = store.record()
    if record.n_poses == 0 and record.goal is None and "frame" not in record.blobs:
        return None
    frame = None
    raw = store.blob("frame")
    if raw is not None:
        try:
            frame = FrameRecord.from_dict(json.loads(raw))
        except (ValueError, InvalidInputError) as err:
            svc.log.error("stored frame unreadable, continuing without it: %s", err)
    goal = record.goal
    prior = PriorState(poses=store.poses(), next_goal_id=record.next_ids.get("goal", 0),
                       plan_in_flight=None if goal is None else goal.goal_id, frame=frame)
    svc.log.info("continuing mission %s: %d poses, next goal %d, frame %s, plan in flight %s",
                 record.mission_id, len(prior.poses), prior.next_goal_id,
                 None if frame is None else frame.frame_index, prior.plan_in_flight)
    return prior


class _Mission:
    def __init__(self, svc: Service, settings: MissionSettings, store: MissionStore) -> None:
        self.svc = svc
        self.settings = settings
        self.store = store
        rid = svc.robot_id
        self.ex = MissionExecutive(settings.deadlines(), end=settings.end,
                                   stages=settings.stages.model(),
                                   max_replans=settings.max_replans, prior=_prior(store, svc))
        self._new_poses: list[tuple[int, np.ndarray]] = []
        self._stored: tuple[object, ...] = ()
        self._stored_frame: tuple[int, int] | None = None
        self._stored_fraction: np.ndarray | None = None
        self.maps = svc.subscriber(keys.steel_map(rid), SteelMapMsg, capacity=1)
        self._map: SteelMapMsg | None = None
        self._stored_map: SteelMapMsg | None = None
        self.poses = svc.subscriber(keys.pose(rid), RobotPoseMsg, capacity=256)
        self.inputs = [
            (svc.subscriber(keys.structure(rid), StructureMsg), StructureMsg, self._structure),
            (svc.subscriber(keys.route(rid), RouteMsg), RouteMsg, self._route),
            (svc.subscriber(keys.path(rid), PathMsg), PathMsg, self._path),
            (svc.subscriber(keys.trajectory(rid), TrajectoryMsg), TrajectoryMsg, self._trajectory),
            (svc.subscriber(keys.progress(rid), ControlProgressMsg), ControlProgressMsg,
             self._progress),
            (svc.subscriber(keys.events_all(rid), ErrorEventMsg), ErrorEventMsg, self._event),
        ]
        self.goal_out = svc.publisher(keys.goal(rid), MissionGoalMsg)
        self.status_out = svc.publisher(keys.status(rid), MissionStatusMsg)
        self.frame_out = svc.publisher(keys.bridge(rid), StructureMsg)
        self.alive = _Alive(svc.session, rid)
        self.pose: np.ndarray | None = None
        self.started_s = svc.clock.monotonic()
        self.changed = True
        raw = store.blob("frame_structure")
        self.frame_msg: StructureMsg | None = None
        if raw is not None:
            try:
                self.frame_msg = decode(raw, StructureMsg)
            except CodecError as err:
                svc.log.error("stored frame structure unreadable: %s", err)

    # -- inputs ------------------------------------------------------------------------
    def _structure(self, msg: StructureMsg, now: float) -> bool:
        bars = [c.id for c in msg.clusters if c.kind == "bar"]
        taken = self.ex.on_structure(now, msg.header.stamp_ns, msg.to_graph(), bars)
        if taken and self.ex.frame_record is not None:
            self.frame_msg = msg
        return taken

    def _route(self, msg: RouteMsg, now: float) -> bool:
        return self.ex.on_route(now, msg.plan_id, msg.length_m, msg.structure_stamp_ns)

    def _path(self, msg: PathMsg, now: float) -> bool:
        return self.ex.on_path(now, msg.plan_id, msg.length_m)

    def _trajectory(self, msg: TrajectoryMsg, now: float) -> bool:
        return self.ex.on_trajectory(now, msg.plan_id, msg.duration_s)

    def _progress(self, msg: ControlProgressMsg, now: float) -> bool:
        return self.ex.on_progress(now, msg.plan_id, msg.state, msg.message)

    def _event(self, msg: ErrorEventMsg, now: float) -> bool:
        if msg.service == self.svc.name:
            return False
        return self.ex.on_error(now, msg.service, msg.error_type, msg.message)

    # -- the loop ----------------------------------------------------------------------
    def tick(self, now: float) -> None:
        for pose in drain(self.svc, self.poses, RobotPoseMsg):
            self.pose = pose.pose.as_array()
            if self.ex.on_pose(self.pose):
                self._new_poses.append((pose.header.stamp_ns, self.pose))
        for steel in drain(self.svc, self.maps, SteelMapMsg):
            self._map = steel
        for back, name in self.alive.changes():
            if name == self.svc.name:
                continue
            if back:
                self.changed |= self.ex.on_service_back(now, name)
            else:
                self.svc.log.warning("%s lost its liveliness token", name)
                self.changed |= self.ex.on_service_lost(now, name)
        for sub, kind, handle in self.inputs:
            key = str(sub.key_expr)
            for msg in drain(self.svc, sub, kind):
                with self.svc.guard(key, msg):
                    self.changed |= handle(msg, now)
        if self.ex.phase is Phase.IDLE:
            self._maybe_start(now)
        if self.ex.can_resume and self.pose is not None:
            self._resume(now)
        self.changed |= self.ex.tick(now)
        self.persist()

    def _goal_in_flight(self) -> GoalInFlight | None:
        ex = self.ex
        if ex.adopting is not None:
            return GoalInFlight(ex.adopting, ex.phase.value, ex.report.frame_index)
        r = ex.report
        if r.goal_id is None or r.phase is Phase.DONE:
            return None
        return GoalInFlight(r.goal_id, r.phase.value, r.frame_index)

    def persist(self) -> None:
        """Store what changed since the last call, in one transaction: the poses recorded,
        the phase, the goal in flight, the frame, the inspected spans."""
        ex = self.ex
        goal = self._goal_in_flight()
        state = (ex.phase, ex.message, goal)
        frame = ex.frame_record
        key = None if frame is None else (frame.frame_index, frame.structure_stamp_ns)
        spans = ex.spans
        fraction = None if spans is None else spans.fraction
        new_spans = fraction is not None and (
            self._stored_fraction is None or fraction.shape != self._stored_fraction.shape
            or not np.array_equal(fraction, self._stored_fraction))
        new_map = self._map is not self._stored_map
        if not self._new_poses and state == self._stored and key == self._stored_frame \
                and not new_spans and not new_map:
            return
        blobs: dict[str, bytes] = {}
        if frame is not None and key != self._stored_frame:
            blobs["frame"] = json.dumps(frame.to_dict()).encode()
            if self.frame_msg is not None \
                    and self.frame_msg.header.stamp_ns == frame.structure_stamp_ns:
                blobs["frame_structure"] = encode(self.frame_msg)
        if new_map and self._map is not None:
            blobs["steel_map"] = encode(self._map)  # the wire form: SteelMapMsg, decodable
        poses = self._new_poses
        self.store.update(
            poses=np.array([p for _, p in poses]).reshape(-1, 3) if poses else None,
            stamps_ns=[t for t, _ in poses] if poses else None,
            goal_id=None if goal is None else goal.goal_id,
            phase=ex.phase.value, message=ex.message[:2000], goal=goal,
            intervals=spans.by_edge() if new_spans and spans is not None else None,
            blobs=blobs or None,
        )
        self._new_poses = []
        self._stored, self._stored_frame = state, key
        if new_spans:
            self._stored_fraction = fraction
        self._stored_map = self._map

    def _publish_goal(self, goal: GoalRequest, header: Header) -> None:
        x, y, yaw = (float(v) for v in goal.start_pose)
        # The id is stored before it is published: a restarted mission never reuses it.
        self.store.update(ids_used={"goal": goal.goal_id},
                          goal=GoalInFlight(goal.goal_id, self.ex.phase.value,
                                            goal.frame_index))
        if goal.structure_stamp_ns is not None:
            # The planners keep only the last few structures (frames stream at ~1 Hz): give
            # them the frame's again, under its own stamp, which the goal names.
            msg = self.frame_msg
            if msg is None or msg.header.stamp_ns != goal.structure_stamp_ns:
                self.ex.fail(f"goal {goal.goal_id}: the frame's structure (stamped "
                             f"{goal.structure_stamp_ns}) is not kept, nothing to plan on")
                return
            self.frame_out.put(msg)
        self.goal_out.put(MissionGoalMsg(
            header=header, goal_id=goal.goal_id, start=Pose2DMsg(x_m=x, y_m=y, yaw_rad=yaw),
            end=goal.end, inspected_bars=goal.inspected_bars,
            request_frame=goal.request_frame, frame_index=goal.frame_index,
            structure_stamp_ns=goal.structure_stamp_ns,
        ))
        self.svc.log.info("goal %d: frame %d %s from (%.3f, %.3f, %.3f), bars %s inspected",
                          goal.goal_id, goal.frame_index,
                          "requested" if goal.request_frame else "re-planned", x, y, yaw,
                          list(goal.inspected_bars))

    def _resume(self, now: float) -> None:
        assert self.pose is not None
        header = self.goal_out.header("map")
        goal = self.ex.resume(now, self.pose, goal_stamp_ns=header.stamp_ns)
        if not self.ex.finished:
            self._publish_goal(goal, header)
        self.changed = True

    def _maybe_start(self, now: float) -> None:
        missing = self.alive.missing(self.settings.required_services)
        waiting = (f"waiting for services: {', '.join(missing)}" if missing
                   else "waiting for a robot pose" if self.pose is None else "")
        if waiting and now - self.started_s > self.settings.services_timeout_s:
            self.changed |= self.ex.fail(
                f"{waiting} (none after {self.settings.services_timeout_s:g} s)")
            return
        if waiting:
            if waiting != self.ex.message:
                self.ex.message = waiting
                self.changed = True
            return
        if not self.settings.autostart or self.pose is None:
            return
        header = self.goal_out.header("map")
        goal = self.ex.start(now, self.pose, goal_stamp_ns=header.stamp_ns)
        if not self.ex.finished:  # a continued frame may be done already
            self._publish_goal(goal, header)
        self.changed = True

    def publish(self) -> None:
        msg = _status(self.status_out, self.ex)
        self.status_out.put(msg)
        if self.changed:
            self.svc.log.info("%s %.0f%%: %s", msg.state.value, 100 * msg.progress, msg.message)
        self.changed = False


def _open(stack: contextlib.ExitStack, settings: MissionSettings
          ) -> tuple[MissionStore, Service]:
    """The mission's store (in ``state_dir``, else a temporary directory) and its service."""
    state_dir = settings.state_dir
    if state_dir is None:
        state_dir = Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix="bridgenav-mission-")))
    store = stack.enter_context(MissionStore(state_dir))
    svc = stack.enter_context(runner.service(settings))
    if settings.state_dir is None:
        svc.log.warning("no state_dir: the mission's state is kept in %s and removed at "
                        "exit, so a restarted mission starts afresh", state_dir)
    return store, svc


def run(settings: MissionSettings) -> None:
    """Serve until SIGTERM/SIGINT, continuing the mission stored in ``settings.state_dir``
    (a temporary directory when None: nothing then survives a restart). With ``mode =
    "bridge"``: the whole-bridge mission (:class:`_BridgeMission`), continued the same way
    from the stored pose record and id counters."""
    if settings.mode == "bridge":
        _run_bridge(settings)
        return
    with contextlib.ExitStack() as stack:
        store, svc = _open(stack, settings)
        mission = _Mission(svc, settings, store)
        svc.ready()
        period = 1.0 / settings.status_rate_hz
        last = -period
        last_phase = None
        for _ in svc.every(_TICK_S):
            now = svc.clock.monotonic()
            mission.tick(now)
            if mission.changed or now - last >= period or mission.ex.phase != last_phase:
                mission.publish()
                last, last_phase = now, mission.ex.phase
        mission.ex.stop("the mission service is stopping")
        mission.persist()
        with contextlib.suppress(zenoh.ZError):
            mission.publish()


# ---------------------------------------------------------------------------------------
# Whole-bridge mode (MissionSettings.mode = "bridge"): frame after frame over the steel map


class _BridgeMission:
    """Moves messages in and out of :class:`bridgenav.whole_bridge.WholeBridge`: executed
    poses and the localiser's ``map/steel`` in; the bridge graph (``mission/bridge``), the
    goal naming it and ``mission/status`` out; route, path, trajectory, progress and typed
    errors followed per goal. A map that contradicts the bridge graph is a
    ``MapContradictionError`` event.

    State (the store): every executed pose, the phase and goal in flight, the inspected
    intervals per cluster, the bridge graph as published (``bridge_graph``, a StructureMsg)
    and the goal, cluster and frame counters. A restarted process continues from them: the
    record of poses is the progress (the next map's bridge graph gets it back, whatever its
    ids), ids never repeat, and the plan the previous life left was aborted by the
    controller when the mission's token went."""

    def __init__(self, svc: Service, settings: MissionSettings, store: MissionStore) -> None:
        self.svc = svc
        self.settings = settings
        self.store = store
        rid = svc.robot_id
        ids = store.next_ids()
        self.wb = WholeBridge(settings.deadlines(), policy=settings.frontier_policy,
                              robot=settings.robot.model(),
                              margin_m=settings.bridge_margin_m,
                              tolerance_m=settings.bridge_tolerance_m,
                              max_replans=settings.bridge_max_replans,
                              settle_s=settings.bridge_settle_s,
                              stages=settings.stages.model(),
                              next_id=ids.get("cluster", 0), next_goal=ids.get("goal", 0),
                              frames=ids.get("frame", 0))
        self.poses = svc.subscriber(keys.pose(rid), RobotPoseMsg, capacity=256)
        self.map = Latest(svc, keys.steel_map(rid), SteelMapMsg)
        self.inputs = [
            (svc.subscriber(keys.route(rid), RouteMsg), RouteMsg,
             lambda m, now: self.wb.on_route(now, m.plan_id)),
            (svc.subscriber(keys.path(rid), PathMsg), PathMsg,
             lambda m, now: self.wb.on_path(now, m.plan_id, m.stops_short)),
            (svc.subscriber(keys.trajectory(rid), TrajectoryMsg), TrajectoryMsg,
             lambda m, now: self.wb.on_trajectory(now, m.plan_id, m.duration_s)),
            (svc.subscriber(keys.progress(rid), ControlProgressMsg), ControlProgressMsg,
             lambda m, now: self.wb.on_progress(now, m.plan_id, m.state,
                                                stamp_ns=m.header.stamp_ns,
                                                message=m.message)),
            (svc.subscriber(keys.events_all(rid), ErrorEventMsg), ErrorEventMsg, self._event),
        ]
        self.goal_out = svc.publisher(keys.goal(rid), MissionGoalMsg)
        self.bridge_out = svc.publisher(keys.bridge(rid), StructureMsg)
        self.status_out = svc.publisher(keys.status(rid), MissionStatusMsg)
        self.alive = _Alive(svc.session, rid)
        self.pose: np.ndarray | None = None
        self.started_s = svc.clock.monotonic()
        self.changed = True
        prior = store.poses()
        for p in prior:  # the record of earlier lives: their progress
            self.wb.on_pose(p)
        if len(prior):
            svc.log.info("continuing mission %s: %d poses, next goal %d, frame %d",
                         store.record().mission_id, len(prior), self.wb.next_goal,
                         self.wb.frames)
        self._new_poses: list[tuple[int, np.ndarray]] = []
        self._stored: tuple[object, ...] = ()
        self._stored_progress: object = None

    def persist(self) -> None:
        """Store what changed since the last call, in one transaction."""
        wb = self.wb
        goal = (None if wb.goal_id is None or wb.phase is Phase.DONE
                else GoalInFlight(wb.goal_id, wb.phase.value, max(wb.frames - 1, 0)))
        state = (wb.phase, wb.message, goal, wb.next_id, wb.frames)
        progress = wb.progress
        if not self._new_poses and state == self._stored and progress is self._stored_progress:
            return
        poses = self._new_poses
        used = {k: v - 1 for k, v in (("cluster", wb.next_id), ("frame", wb.frames)) if v > 0}
        self.store.update(
            poses=np.array([p for _, p in poses]).reshape(-1, 3) if poses else None,
            stamps_ns=[t for t, _ in poses] if poses else None,
            goal_id=None if goal is None else goal.goal_id, phase=wb.phase.value,
            message=wb.message[:2000], goal=goal, ids_used=used,
            intervals=(None if progress is None or progress is self._stored_progress
                       else {c.cluster_id: c.inspected_m or np.empty((0, 2))
                             for c in progress.clusters}),
        )
        self._new_poses = []
        self._stored, self._stored_progress = state, progress

    def _event(self, msg: ErrorEventMsg, now: float) -> bool:
        if msg.service == self.svc.name:
            return False
        before = self.wb.phase
        goal = self.wb.on_error(now, msg.service, msg.error_type, msg.message, self.pose)
        if goal is not None:
            self._publish(goal)
        return goal is not None or self.wb.phase is not before

    def tick(self, now: float) -> None:
        for pose in drain(self.svc, self.poses, RobotPoseMsg):
            self.pose = pose.pose.as_array()
            self.wb.on_pose(self.pose)
            self._new_poses.append((pose.header.stamp_ns, self.pose))
        for back, name in self.alive.changes():
            if name == self.svc.name:
                continue
            if back:
                self.changed |= self.wb.on_service_back(now, name, stamp_ns=self.svc.clock.now_ns())
            else:
                self.svc.log.warning("%s lost its liveliness token", name)
                self.changed |= self.wb.on_service_lost(now, name)
        for sub, kind, handle in self.inputs:
            key = str(sub.key_expr)
            for msg in drain(self.svc, sub, kind):
                with self.svc.guard(key, msg):
                    self.changed |= bool(handle(msg, now))
        if self.wb.phase is Phase.IDLE:
            self._maybe_start(now)
        steel_map = self.map.poll()
        if steel_map is not None and self.pose is not None \
                and self.wb.phase is Phase.WAITING_FOR_FRAME:
            with self.svc.guard(self.map.key, steel_map):
                self._take_map(now, steel_map)
        self.changed |= self.wb.tick(now)
        self.persist()

    def _take_map(self, now: float, msg: SteelMapMsg) -> None:
        assert self.pose is not None
        grid = StateGrid(msg.states(), (msg.origin_x_m, msg.origin_y_m), msg.resolution_m)
        steel_map = SteelMap.from_states(grid)
        xs, ys = grid.cell_centres()
        rows, cols = np.nonzero(grid.states == STEEL)
        goal = self.wb.on_map(now, msg.header.stamp_ns, np.column_stack([xs[cols], ys[rows]]),
                              steel_map.known_geometry(), self.pose,
                              steel=steel_map.steel_geometry())
        self.changed = True
        if self.wb.contradictions:
            self.svc.report(MapContradictionError(
                f"frame {self.wb.frames}: clusters {list(self.wb.contradictions)} of the bridge "
                "graph lie where the map now sees no steel"), input_key=self.map.key,
                input_seq=msg.header.seq)
        if goal is not None:
            self._publish(goal)

    def _publish(self, goal: BridgeGoal) -> None:
        header = self.bridge_out.header("map")
        clusters = tuple(ClusterMsg(id=cid, kind=goal.kinds[cid], polygon=ring)  # type: ignore[arg-type]
                         for cid, ring in sorted(goal.polygons.items()))
        bridge = StructureMsg(header=header, clusters=clusters,
                              **StructureMsg.graph_fields(goal.graph))
        # The id is stored before it is published: a restarted mission never reuses it.
        self.store.update(ids_used={"goal": goal.goal_id}, blobs={"bridge_graph": encode(bridge)},
                          goal=GoalInFlight(goal.goal_id, self.wb.phase.value,
                                            goal.frame_index))
        self.bridge_out.put(bridge)
        x, y, yaw = (float(v) for v in goal.start_pose)
        self.goal_out.put(MissionGoalMsg(
            header=self.goal_out.header("map"), goal_id=goal.goal_id, start=goal.start,
            end=goal.end, required_edges=goal.required, request_frame=False,
            frame_index=goal.frame_index, structure_stamp_ns=header.stamp_ns,
            face_xy=goal.face_xy,
        ))
        self.svc.log.info("goal %d: frame %d from (%.3f, %.3f, %.3f), %d edges required, %s",
                          goal.goal_id, goal.frame_index, x, y, yaw, len(goal.required),
                          self.wb.message)

    def _maybe_start(self, now: float) -> None:
        missing = self.alive.missing(self.settings.required_services)
        waiting = (f"waiting for services: {', '.join(missing)}" if missing
                   else "waiting for a robot pose" if self.pose is None else "")
        if waiting and now - self.started_s > self.settings.services_timeout_s:
            self.wb.phase, self.wb.message = Phase.FAILED, (
                f"{waiting} (none after {self.settings.services_timeout_s:g} s)")
            self.changed = True
            return
        if waiting:
            self.changed |= waiting != self.wb.message
            self.wb.message = waiting
            return
        if self.settings.autostart:
            self.wb.start(now, stamp_ns=self.goal_out.header("map").stamp_ns)
            self.changed = True

    def publish(self) -> None:
        wb = self.wb
        why = {u.cluster_id: u.reason for u in wb.unreachable}
        msg = MissionStatusMsg(
            header=self.status_out.header("map"), goal_id=wb.goal_id, state=wb.phase,
            progress=min(1.0, max(0.0, wb.fraction)),
            coverage=tuple(BarCoverageMsg(bar_id=b.bar_id, inspected=b.inspected,
                                          fraction=min(1.0, max(0.0, b.fraction)),
                                          unreachable=why.get(b.bar_id, "")[:500])
                           for b in wb.bars),
            message=wb.message[:2000],
        )
        self.status_out.put(msg)
        if self.changed:
            self.svc.log.info("%s %.0f%%: %s", msg.state.value, 100 * msg.progress, msg.message)
        self.changed = False


def _run_bridge(settings: MissionSettings) -> None:
    with contextlib.ExitStack() as stack:
        store, svc = _open(stack, settings)
        mission = _BridgeMission(svc, settings, store)
        svc.ready()
        period = 1.0 / settings.status_rate_hz
        last = -period
        last_phase = None
        for _ in svc.every(_TICK_S):
            now = svc.clock.monotonic()
            mission.tick(now)
            if mission.changed or now - last >= period or mission.wb.phase != last_phase:
                mission.publish()
                last, last_phase = now, mission.wb.phase
        mission.wb.stop("the mission service is stopping")
        mission.persist()
        with contextlib.suppress(zenoh.ZError):
            mission.publish()
