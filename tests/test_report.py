"""The demo report's mission figures, from what an observer received: the mission time from
message stamps (simulated seconds on a simulated clock), the lower bound and its ratio, and
the bars the mission reported unreachable."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np
import pytest
import shapely

from bridgenav.msgs import (
    BarCoverageMsg,
    ErrorEventMsg,
    Header,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    RobotPoseMsg,
    SteelMapMsg,
)
from bridgenav.robot import RobotModel
from bridgenav.services.observer import Received
from bridgenav.services.report import build_report, summary, write_figure
from bridgenav.sim.mission import lower_bound_s
from bridgenav.sim.structures import make_structure


class _Seen:
    """What an observer received, given directly: the report reads only these."""

    def __init__(self) -> None:
        self.topics: dict[str, list[Received]] = defaultdict(list)

    def add(self, topic: str, t_s: float, msg: Any) -> None:
        self.topics[topic].append(Received(t_s, msg))

    def received(self, topic: str) -> list[Received]:
        return list(self.topics[topic])

    def arrival_times(self, topic: str) -> list[float]:
        return [r.t_s for r in self.topics[topic]]

    def error_events(self, service: str | None = None) -> list[ErrorEventMsg]:
        return []


def _header(stamp_s: float) -> Header:
    return Header(stamp_ns=int(1_000_000_000_000 + stamp_s * 1e9), frame_id="map")


def test_mission_time_lower_bound_ratio_and_unreachable_bars() -> None:
    structure = make_structure("T", seed=1)
    seen = _Seen()
    seen.add("mission/goal", 10.0, MissionGoalMsg(header=_header(0.0), goal_id=3, start=0))
    # arrivals 10 s apart on the observer's wall clock, stamps 40 s apart: a clock 4x faster
    seen.add("mission/status", 20.0, MissionStatusMsg(
        header=_header(40.0), goal_id=3, state=MissionState.DONE, progress=0.5,
        coverage=(BarCoverageMsg(bar_id=1, inspected=True, fraction=1.0),
                  BarCoverageMsg(bar_id=2, inspected=False, fraction=0.2,
                                 unreachable="TurnImpossibleError: no mobile-mode turn")),
        message="done"))
    view = structure.view_pose
    for k, t in enumerate(np.linspace(10.0, 20.0, 5)):
        seen.add("sim/truth_pose", float(t), RobotPoseMsg(
            header=_header(4 * k), x_m=view[0], y_m=view[1], yaw_rad=view[2]))
    report = build_report(seen, shape="T", seed=1, door="tcp/127.0.0.1:7447", t0_s=0.0,
                          timed_out=False, dead=[], robot=RobotModel())
    m = report["mission"]
    assert m["time_s"] == pytest.approx(40.0)  # the stamps', not the arrivals' 10 s
    assert m["lower_bound_s"] == pytest.approx(lower_bound_s(structure), abs=1e-3)
    assert m["ratio"] == pytest.approx(40.0 / m["lower_bound_s"], rel=1e-3)
    assert report["coverage"]["unreachable"] == [
        {"bar_id": 2, "reason": "TurnImpossibleError: no mobile-mode turn"}]
    assert report["success"] is False  # a perceived bar left uninspected
    text = summary(report)
    assert "unreachable: bar 2: TurnImpossibleError" in text
    assert f"{m['ratio']:.2f}x" in text


def test_no_final_status_gives_no_time_and_no_ratio() -> None:
    seen = _Seen()
    seen.add("mission/goal", 1.0, MissionGoalMsg(header=_header(0.0), goal_id=0, start=0))
    report = build_report(seen, shape="L", seed=1, door="tcp/127.0.0.1:7447", t0_s=0.0,
                          timed_out=True, dead=[], robot=RobotModel())
    assert report["mission"]["time_s"] is None and report["mission"]["ratio"] is None
    assert report["mission"]["lower_bound_s"] > 0
    assert report["coverage"]["unreachable"] == []
    assert "lower bound" in summary(report)


def test_the_figure_shows_the_final_map(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The report keeps the newest steel map's outline (holes too), and the figure draws it."""
    cells = np.full((30, 60), 2, dtype=np.uint8)        # x 0..1.2, y 0..0.6 at 2 cm
    cells[5:25, 5:55] = 1                                 # steel x 0.1..1.1, y 0.1..0.5
    cells[12:18, 25:35] = 0                               # an unseen hole in it
    seen = _Seen()
    seen.add("map/steel", 1.0, SteelMapMsg(
        header=_header(0.0), resolution_m=0.02, origin_x_m=0.0, origin_y_m=0.0, rows=30,
        cols=60, cells_zlib=SteelMapMsg.compress(cells), frames_fused=4))
    report = build_report(seen, shape="T", seed=1, door="tcp/127.0.0.1:7447", t0_s=0.0,
                          timed_out=True, dead=[], robot=RobotModel())
    rings = report["geometry"]["map_steel"]
    assert len(rings) == 2                                # the outline and the hole
    outer = shapely.Polygon(max(rings, key=lambda r: shapely.Polygon(r).area))
    assert outer.area == pytest.approx(1.0 * 0.4, rel=0.1)
    assert shapely.Polygon(min(rings, key=lambda r: shapely.Polygon(r).area)).area > 0.005
    write_figure(report, tmp_path / "demo.png")
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    assert build_report(_Seen(), shape="T", seed=1, door="tcp/127.0.0.1:7447", t0_s=0.0,
                        timed_out=True, dead=[], robot=RobotModel())["geometry"]["map_steel"] == []
