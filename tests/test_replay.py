"""Replay (services/replay.py, ``bridgenav replay``): a recorded frame's cloud, goal and poses,
fed through freshly started perception and route planners, give the recorded structure and
route again (deterministic), and a different route when the route method is changed."""

from __future__ import annotations

import itertools
import signal
from pathlib import Path

import pytest

from bridgenav.msgs import (
    Header,
    MissionGoalMsg,
    Pose2DMsg,
    RouteMsg,
    StructureMsg,
    decode,
    encode,
    keys,
)
from bridgenav.postman import inspection_route
from bridgenav.services.launcher import Stack, free_door
from bridgenav.services.recorder import RAW_ENCODING, iter_recording
from bridgenav.sim.structures import make_structure

RID = "ara1"
SHAPE, SEED = "T", 1


def _goal(goal_id: int, start, end, *, request_frame: bool) -> MissionGoalMsg:
    return MissionGoalMsg(header=Header.now("map"), goal_id=goal_id, start=start, end=end,
                          request_frame=request_frame)


def _routes(obs, plan_id: int) -> dict[str, RouteMsg]:
    return {r.msg.method: r.msg for r in obs.received("plan/route") if r.msg.plan_id == plan_id}


def _differing_pair(structure: StructureMsg) -> tuple[int, int]:
    """Route endpoints on which the paper's rule and the exact postman walk differently."""
    graph = structure.to_graph()
    for u, v in itertools.product([x.id for x in structure.vertices], repeat=2):
        if inspection_route(graph, u, v, method="exact").walk != \
                inspection_route(graph, u, v, method="paper").walk:
            return u, v
    pytest.fail("no endpoints on this structure where the two methods differ")


def _same_structure(a: StructureMsg, b: StructureMsg) -> bool:
    return (a.header.stamp_ns, a.clusters, a.vertices, a.edges) == \
        (b.header.stamp_ns, b.clusters, b.vertices, b.edges)


@pytest.mark.integration
def test_replay_reproduces_the_structure_and_route(tmp_path: Path) -> None:
    recording = tmp_path / "frame.mcap"
    view = make_structure(SHAPE, seed=SEED).view_pose
    start = Pose2DMsg(x_m=float(view[0]), y_m=float(view[1]), yaw_rad=float(view[2]))

    # -- record one frame: goal -> cloud -> structure -> route ---------------------------
    with Stack(tmp_path / "live", door=free_door()) as live:
        live.start("hub")
        live.start("recorder", out=str(recording))
        live.wait_live(["hub", "recorder"], timeout_s=60)
        live.start("sim_robot", shape=SHAPE, structure_seed=SEED, seed=SEED, cloud_rate_hz=0.0)
        live.start("perception")
        live.start("route_planner")
        live.wait_live(["sim_robot", "perception", "route_planner"], timeout_s=60)
        obs = live.observer()
        obs.session.put(keys.goal(RID), encode(_goal(1, start, "farthest", request_frame=True)))
        assert obs.wait_for(lambda o: _routes(o, 1), 90), \
            live.procs["route_planner"].log_tail()
        rec = live.procs["recorder"]
        rec.signal(signal.SIGTERM)
        assert rec.popen.wait(30) == 0, rec.log_tail()
    raw = [r for r in iter_recording(recording) if r.channel.message_encoding == RAW_ENCODING]
    (recorded_structure,) = [decode(r.message.data) for r in raw
                             if r.channel.topic == keys.structure(RID)]
    (recorded_route,) = [decode(r.message.data) for r in raw
                         if r.channel.topic == keys.route(RID)]
    assert [r.channel.topic for r in raw].count(keys.cloud(RID)) == 1
    u, v = _differing_pair(recorded_structure)

    # -- replay the cloud and the goal into fresh planners: exact and paper -------------
    with Stack(tmp_path / "replay", door=free_door()) as again:
        again.start("hub")
        again.start("perception")
        again.start("route_planner", method="exact")
        again.start("route_planner", instance="route_planner_paper", method="paper")
        names = ["hub", "perception", "route_planner", "route_planner_paper"]
        again.wait_live(names, timeout_s=60)
        obs = again.observer()
        replayed = [keys.cloud(RID), keys.goal(RID), keys.pose(RID), keys.odom(RID)]
        again.start("replay", input=str(recording), rate=2.0, keys=replayed,
                    wait_for=names[1:])
        assert obs.wait_for(lambda o: len(_routes(o, 1)) == 2, 90), \
            again.procs["replay"].log_tail()
        (structure,) = [r.msg for r in obs.received("perception/structure")]
        assert _same_structure(structure, recorded_structure)
        routes = _routes(obs, 1)
        assert routes["exact"] == recorded_route.model_copy(
            update={"header": routes["exact"].header})
        assert routes["paper"].structure_stamp_ns == recorded_structure.header.stamp_ns
        # the same frame, endpoints where the methods differ: a different route
        obs.session.put(keys.goal(RID), encode(_goal(2, u, v, request_frame=False)))
        assert obs.wait_for(lambda o: len(_routes(o, 2)) == 2, 60)
        second = _routes(obs, 2)
        assert second["exact"].walk != second["paper"].walk
        assert second["exact"].length_m <= second["paper"].length_m + 1e-9
        assert again.procs["replay"].popen.wait(30) == 0
    n = sum(r.channel.topic in replayed for r in raw)
    assert n > 2  # the cloud, the goal and the poses of the recorded frame
    log = Path(again.procs["replay"].log_path).read_text()
    assert f"replayed {n} messages on " in log, log[-2000:]
