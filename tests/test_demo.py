"""The demo mission end to end (real processes over Zenoh on loopback), and its edges.

The full mission runs on two paper shapes: every bar inspected (the mission's perceived bars
and the ground truth's), the feet never off the steel (every received pose checked against
the true steel), the mission DONE, every process stopped cleanly and none left behind. The T
is the recorded demo (``recorded_demo``); the L is given as a layout file (``--layout``).
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import _demo_run
import pytest
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.layout import structure_to_layout
from bridgenav.services.demo import DemoError, run_demo
from bridgenav.services.launcher import door_is_free, free_door, toml_text
from bridgenav.sim.structures import make_structure


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.integration
@pytest.mark.mission
@pytest.mark.parametrize(("shape", "seed"), [("L", 1), ("T", 1)])
def test_full_mission(tmp_path: Path, request: pytest.FixtureRequest, shape: str,
                      seed: int) -> None:
    if (shape, seed) == (_demo_run.SHAPE, _demo_run.SEED):
        # the recorded demo is this mission too: one run serves test_demo_record as well
        run = request.getfixturevalue("recorded_demo")
        report, out, progress = run["report"], run["out"], run["progress"]
    else:
        # drawn as a layout file of one's own (`demo --layout`): the same structure, and the
        # report and the simulator name the layout
        layout = tmp_path / f"my-{shape}.geojson"
        layout.write_text(json.dumps(
            structure_to_layout(make_structure(shape, seed=seed)) | {"name": f"my-{shape}"}))
        out = tmp_path / "out"
        with (tmp_path / "progress.txt").open("w") as log:
            report = run_demo(layout=layout, seed=seed, door=free_door(), timeout_s=110.0,
                              json_path=out / "demo.json", figure_path=out / "demo.png",
                              workdir=tmp_path / "run", progress=log)
        progress = (tmp_path / "progress.txt").read_text()
        assert report["shape"] == f"my-{shape}"
        assert f"my-{shape} (seed 0) from pose" in (tmp_path / "run" / "sim_robot.log").read_text()
    assert report["mission"]["state"] == "done", progress
    c = report["coverage"]
    n_bars = {"L": 2, "T": 3}[shape]
    assert c["truth_bars_total"] == c["truth_bars_inspected"] == n_bars, c
    assert c["perceived_bars_total"] == c["perceived_bars_inspected"] == n_bars, c
    assert report["off_steel_poses"] == 0
    # with the odometry drifting (2 %, 0.5 deg/m), the localised pose stays near the truth
    loc = report["localisation"]
    assert loc["poses_compared"] > 50 * report["trajectory_duration_s"] * 0.5, loc
    assert loc["max_position_error_m"] < 0.05 and loc["max_yaw_error_deg"] < 3.0, loc
    assert report["poses_checked"] > 50 * report["trajectory_duration_s"] * 0.5  # ~50 Hz
    assert report["success"] is True
    # the figures of the report are measured, and consistent with each other
    assert report["route"]["length_m"] > 0 and report["path"]["length_m"] > 0
    assert report["executed_length_m"] == pytest.approx(report["path"]["length_m"], abs=0.15)
    lat = report["latency_s"]
    assert all(v is not None for v in lat.values()), lat
    # arrival times at the observer: a small message on one key can overtake a large one on
    # another (seen in CI: the route 4 ms before the structure it was planned on)
    assert all(v >= -0.05 for v in lat.values()), lat
    assert lat["perception_compute_s"] >= 0 and lat["goal_to_cloud_s"] >= 0, lat
    assert lat["cloud_to_first_cmd_vel_s"] >= lat["perception_s"] + lat["path_s"]
    assert report["tracking"]["state"] == "done"
    # the files, and every process stopped by SIGTERM with exit code 0, none left
    on_disk = json.loads((out / "demo.json").read_text())
    assert on_disk["coverage"] == c
    assert (out / "demo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(report["exit_codes"]) == {"hub", "sim_robot", "localizer", "perception",
                                         "route_planner", "path_planner", "motion_controller",
                                         "mission", *(["recorder"] if "recording" in report
                                                      else [])}
    assert all(code == 0 for code in report["exit_codes"].values()), report["exit_codes"]
    assert all(_gone(pid) for pid in report["pids"].values())
    assert "executing" in progress and "done" in progress
    assert "did not finish" not in progress


@pytest.mark.integration
@pytest.mark.mission
def test_a_failed_mission_prints_how_each_process_log_ends(tmp_path: Path) -> None:
    """A mission that cannot finish (perception refuses every cloud: no strip is 5 m wide)
    says why in what it prints, its only trace in a CI run: the end of each log."""
    progress = io.StringIO()
    report = run_demo(shape="T", door=free_door(), timeout_s=60.0, workdir=tmp_path / "run",
                      progress=progress, overrides={"perception": {"segmentation": {
                          "min_width_m": 5.0, "max_width_m": 10.0}}})
    text = progress.getvalue()
    assert report["mission"]["state"] == "failed", text
    tails = text.split("the mission did not finish; the processes' logs end:\n", 1)[1]
    for name in report["exit_codes"]:
        assert f"\n  {name}:\n" in f"\n{tails}", (name, tails)
    perception = re.search(r"^  perception:\n((?:    .*\n?)+)", tails, re.MULTILINE)
    assert perception is not None, tails
    assert "SegmentationError" in perception[1], tails


class TestDoor:
    def test_a_taken_port_is_reported_clearly(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            s.listen()
            door = f"tcp/127.0.0.1:{s.getsockname()[1]}"
            assert not door_is_free(door)
            with pytest.raises(DemoError, match=r"is taken .* --free-port"):
                run_demo(door=door)
            result = CliRunner().invoke(app, ["demo", "--door", door])
        assert result.exit_code == 1
        assert "is taken" in result.output

    def test_unknown_shape(self) -> None:
        result = CliRunner().invoke(app, ["demo", "--shape", "Z", "--door", free_door()])
        assert result.exit_code == 1 and "unknown shape 'Z'" in result.output

    def test_only_tcp_doors(self) -> None:
        with pytest.raises(DemoError, match="tcp/HOST:PORT"):
            run_demo(door="udp/127.0.0.1:7447")

    def test_free_door_is_free(self) -> None:
        assert door_is_free(free_door())

    def test_a_door_whose_last_connection_lingers_is_free_a_listened_one_is_not(self) -> None:
        """Right after a demo its door's connections sit in TIME_WAIT for a minute: the
        next demo may listen there (as the hub's listener binds, with SO_REUSEADDR)."""
        door = free_door()
        host, port = door.removeprefix("tcp/").rsplit(":", 1)
        with socket.socket() as server:
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            server.bind((host, int(port)))
            server.listen()
            with socket.create_connection((host, int(port))) as client:
                conn, _ = server.accept()
                with conn:
                    assert not door_is_free(door)    # listened on
                # the server's side closed first: its port lingers in TIME_WAIT
                client.recv(1)
        assert door_is_free(door)

    def test_unknown_mode(self) -> None:
        result = CliRunner().invoke(app, ["demo", "--mode", "both", "--door", free_door()])
        assert result.exit_code == 1 and "unknown mode 'both'" in result.output

    @pytest.mark.parametrize("pose", ["1,2", "a,b,c", "1,2,nan", ""])
    def test_bad_start_pose(self, pose: str) -> None:
        result = CliRunner().invoke(app, ["demo", "--start-pose", pose, "--door", free_door()])
        assert result.exit_code == 1 and "--start-pose must be three" in result.output


class TestModes:
    def test_the_command_line_passes_mode_and_start_pose(self, monkeypatch) -> None:
        from bridgenav.services import demo as demo_mod

        seen: dict = {}

        def fake_run_demo(**kwargs):
            seen.update(kwargs)
            raise DemoError("stop here")

        monkeypatch.setattr(demo_mod, "run_demo", fake_run_demo)
        result = CliRunner().invoke(app, ["demo", "--shape", "I", "--mode", "bridge",
                                          "--start-pose", "1,-0.5,3.0", "--clock-scale",
                                          "4"])
        assert result.exit_code == 1 and "stop here" in result.output
        assert seen["mode"] == "bridge" and seen["timeout_s"] is None
        assert seen["overrides"] == {"sim_robot": {"start_pose": [1.0, -0.5, 3.0]}}
        assert seen["clock_scale"] == 4.0

    @pytest.mark.parametrize("scale", ["0.5", "11"])
    def test_a_clock_scale_out_of_range_is_refused(self, scale: str) -> None:
        result = CliRunner().invoke(app, ["demo", "--clock-scale", scale, "--door",
                                          free_door()])
        assert result.exit_code == 2 and "--clock-scale" in result.output

    def test_run_demo_refuses_a_clock_scale_out_of_range(self) -> None:
        with pytest.raises(DemoError, match="clock scale"):
            run_demo(shape="T", door=free_door(), clock_scale=20.0)

    def test_whole_bridge_shapes_default_to_bridge_mode(self) -> None:
        from bridgenav.services.demo import default_mode

        assert [default_mode(s) for s in ("T", "I", "truss", "grid", "girders")] == [
            "frame", "frame", "bridge", "bridge", "bridge"]
        assert default_mode("my deck", layout=True) == "frame"

    def test_bridge_mode_has_no_perception_and_the_bridge_margin(self) -> None:
        from bridgenav.services.demo import BRIDGE_MARGIN_M, demo_services, demo_settings

        frame, bridge = demo_settings("I", 1), demo_settings("I", 1, "bridge")
        assert "perception" in frame and "perception" not in bridge
        assert set(bridge) == set(demo_services("bridge"))
        assert bridge["mission"]["mode"] == "bridge"
        assert bridge["mission"]["services"] == [n for n in demo_services("bridge")
                                                 if n != "hub"]
        assert bridge["mission"]["bridge_margin_m"] == BRIDGE_MARGIN_M
        assert bridge["path_planner"]["planner"] == {"margin_m": BRIDGE_MARGIN_M}
        assert "mode" not in frame["mission"] and "planner" not in frame["path_planner"]


class TestSettingsFiles:
    def test_toml_round_trip(self) -> None:
        values = {"robot_id": "ara1", "start_pose": (0.5, -0.25, 3.0), "autostart": False,
                  "instance": None, "zenoh": {"connect": ["tcp/127.0.0.1:7447"], "lease_ms": 900},
                  "limits": {"max_speed_mps": 0.1}}
        back = tomllib.loads(toml_text(values))
        assert back == {"robot_id": "ara1", "start_pose": [0.5, -0.25, 3.0], "autostart": False,
                        "zenoh": {"connect": ["tcp/127.0.0.1:7447"], "lease_ms": 900},
                        "limits": {"max_speed_mps": 0.1}}

    def test_the_generated_files_load_as_each_service_settings(self, tmp_path: Path) -> None:
        from bridgenav.config import load_settings
        from bridgenav.services import SERVICES
        from bridgenav.services.demo import DEMO_SERVICES, demo_settings
        from bridgenav.services.launcher import Stack
        from bridgenav.services.runner import _resolve

        stack = Stack(tmp_path, door="tcp/127.0.0.1:7999")
        for name, extra in demo_settings("K", 3).items():
            path = tmp_path / f"{name}.toml"
            path.write_text(toml_text(stack.settings_for(name, **extra)))
            s = load_settings(_resolve(SERVICES[name].settings), path)
            assert s.name == name
            assert ("tcp/127.0.0.1:7999" in s.zenoh.listen if name == "hub"
                    else s.zenoh.connect == ("tcp/127.0.0.1:7999",))
        assert set(demo_settings("K", 3)) == set(DEMO_SERVICES)

    def test_unknown_service(self, tmp_path: Path) -> None:
        from bridgenav.errors import InvalidInputError
        from bridgenav.services.launcher import Stack

        with pytest.raises(InvalidInputError, match="unknown service 'nope'"):
            Stack(tmp_path).start("nope")


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


@pytest.mark.integration
def test_an_interrupt_lost_before_python_saw_it_still_stops_the_demo(tmp_path: Path) -> None:
    """The signal handler's flag alone (no KeyboardInterrupt raised: as when native code
    swallowed it) stops the demo at its next poll, with every process stopped."""
    interrupted = threading.Event()
    started: list[int] = []

    def interrupt_once_started() -> None:
        deadline = time.monotonic() + 60
        while len(kids := _children(os.getpid())) < 4 and time.monotonic() < deadline:
            time.sleep(0.05)
        started.extend(kids)
        interrupted.set()

    t = threading.Thread(target=interrupt_once_started, daemon=True)
    t.start()
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_demo(door=free_door(), timeout_s=60.0, workdir=tmp_path / "run",
                 progress=io.StringIO(), interrupted=interrupted)
    t.join(5)
    assert interrupted.is_set() and len(started) >= 4, started
    assert time.monotonic() - t0 < 60
    gone = time.monotonic() + 10
    while not all(_gone(c) for c in started) and time.monotonic() < gone:
        time.sleep(0.05)
    assert all(_gone(c) for c in started), [c for c in started if not _gone(c)]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[-120:]
    except OSError:
        return "?"


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_demo_leaves_no_process(tmp_path: Path, sig: int) -> None:
    """Ctrl-C stops every process and exits 130; even SIGKILL of the demo leaves none
    (the children get SIGTERM when their parent dies)."""
    err = (tmp_path / "stderr").open("wb")
    demo = subprocess.Popen(
        [sys.executable, "-c", "from bridgenav.cli import main; main()", "demo",
         "--door", free_door(), "--timeout-s", "60"],
        stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        # signal it while the stack is still starting: the hardest moment to clean up
        deadline = time.monotonic() + 30
        while len(children := _children(demo.pid)) < 7:
            assert demo.poll() is None and time.monotonic() < deadline, \
                (tmp_path / "stderr").read_text()
            time.sleep(0.05)
        time.sleep(1.0)
        os.kill(demo.pid, sig)
        t_sig = time.monotonic()
        try:
            # the stack's stop is bounded by 30 s: three groups (services, recorder, hub),
            # each SIGTERM, 5 s of grace, then SIGKILL and up to 5 s more
            code = demo.wait(timeout=45)
        except subprocess.TimeoutExpired:
            alive = {c: _cmdline(c) for c in children if not _gone(c)}
            pytest.fail(f"the demo still ran {time.monotonic() - t_sig:.0f} s after signal "
                        f"{sig}; children alive: {alive}; its stderr:\n"
                        f"{(tmp_path / 'stderr').read_text()[-4000:]}")
        assert code == (130 if sig == signal.SIGINT else -signal.SIGKILL)
        gone = time.monotonic() + 10
        while not all(_gone(c) for c in children) and time.monotonic() < gone:
            time.sleep(0.05)
        assert all(_gone(c) for c in children), [c for c in children if not _gone(c)]
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
