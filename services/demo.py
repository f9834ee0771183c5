"""The demo mission: ``bridgenav demo`` (:func:`run_demo`).

It starts the hub (the door) and the seven services as separate OS processes on loopback, each
from a generated TOML settings file (:class:`bridgenav.services.launcher.Stack`), watches
the mission through the door with an :class:`~bridgenav.services.observer.Observer`, prints
progress on stderr, stops every process (SIGTERM, then SIGKILL after a grace period;
children also get SIGTERM if the demo itself dies), and writes the report JSON and the
figure (:mod:`bridgenav.services.report`).

Two modes, as the mission has (:class:`~bridgenav.config.MissionSettings`): ``frame`` plans
one perceived frame; ``bridge`` inspects the structure frame after frame over the localizer's
steel map, without perception. The localizer and the mission keep their state in the
workdir, so a process the chaos kills continues where it was.
"""

from __future__ import annotations

import json
import sys
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TextIO

from bridgenav.config import DOOR, Robot
from bridgenav.msgs import MissionState, MissionStatusMsg
from bridgenav.services import report as reporting
from bridgenav.services.launcher import LaunchError, Stack, door_is_free, free_door, host_port
from bridgenav.services.observer import Observer

__all__ = [
    "BRIDGE_MARGIN_M",
    "DEFAULT_SEED",
    "DEFAULT_SHAPE",
    "DEMO_SERVICES",
    "DemoError",
    "default_mode",
    "demo_services",
    "demo_settings",
    "run_demo",
]

#: The processes of the demo, in start order (the hub first: it is the door).
DEMO_SERVICES: tuple[str, ...] = (
    "hub", "sim_robot", "localizer", "perception", "route_planner", "path_planner",
    "motion_controller", "mission",
)
#: The demo's default structure: a T drawn with seed 1 (flanges 0.50-0.70 m, rotated). Among
#: the paper shapes it is one that plans, tracks and covers every true bar reliably in about
#: a minute; the nominal cross (seed 0) covers its perceived bars but misses the last
#: centimetres of one true bar end (perception sees that arm ~6 cm short), and the K's
#: trajectory takes ~105 s (many turns in place).
DEFAULT_SHAPE, DEFAULT_SEED = "T", 1


class DemoError(LaunchError):
    """The demo cannot run as asked (an unknown shape, the door's port is taken, a process
    died on start)."""


# ---------------------------------------------------------------------------------------
# The demo
# ---------------------------------------------------------------------------------------


#: Bridge mode's margin: the feet keep this far inside the map's steel. On the I of seed 1,
#: started on one flange with drift on, the map's edges were up to 2.6 cm off the true ones
#: and the pose up to 2.0 cm off (three runs); at 3 cm a foot once left the true steel by
#: 1 cm. At 5 cm ``simulate_mission`` no longer completes that I, and at 4 cm a turn on it
#: once found no path in the stack; wider flanges (seed 9) leave room to spare.
BRIDGE_MARGIN_M = 0.04

Mode = Literal["frame", "bridge"]


def default_mode(shape: str, *, layout: bool = False) -> Mode:
    """``bridge`` for the whole-bridge shapes (truss, grid, girders: larger than a view),
    ``frame`` for the paper shapes and layouts."""
    from bridgenav.sim.structures import PAPER_SHAPES

    return "frame" if layout or shape in PAPER_SHAPES else "bridge"


def demo_services(mode: Mode = "frame") -> tuple[str, ...]:
    """The processes of a demo of ``mode``, in start order: bridge mode has no perception
    (the mission grows the bridge graph from the localizer's map)."""
    return tuple(n for n in DEMO_SERVICES if mode == "frame" or n != "perception")


def demo_settings(shape: str, seed: int, mode: Mode = "frame") -> dict[str, dict[str, Any]]:
    """The settings of each service of a demo of ``mode`` (beyond robot id, door and
    logging)."""
    if mode == "bridge":
        bridge = demo_settings(shape, seed)
        del bridge["perception"]
        bridge["path_planner"]["planner"] = {"margin_m": BRIDGE_MARGIN_M}
        bridge["mission"] |= {"mode": "bridge", "services": list(demo_services(mode)[1:]),
                              "bridge_margin_m": BRIDGE_MARGIN_M}
        return bridge
    return {
        "hub": {},
        # Frames at 1 Hz while the robot drives: the localizer registers them against its map
        # to correct the odometry's drift (2 %, 0.5 deg/m by default).
        "sim_robot": {"shape": shape, "structure_seed": seed, "seed": seed,
                      "cloud_rate_hz": 1.0},
        "localizer": {},
        "perception": {},
        "route_planner": {},
        "path_planner": {"seed": seed},
        "motion_controller": {},
        "mission": {"services_timeout_s": 60.0},
    }


_FINAL = {MissionState.DONE, MissionState.FAILED, MissionState.STOPPED}
#: Lines of each process's log printed when a mission does not finish (of a dead one's).
_TAIL_LINES = 8
_DEAD_TAIL_LINES = 20

#: Settings that bound computation, disk writes or a process's start, which take wall time
#: whatever the clock: on a clock k times faster they are made k times longer, so that they
#: bound the same wall time as on the wall clock.
_WALL_BOUNDS = {
    "localizer": ("map_period_s", "map_refresh_s", "save_period_s"),
    "route_planner": ("structure_wait_s",),
    "path_planner": ("structure_wait_s",),
    "motion_controller": ("trajectory_budget_s",),
    "mission": ("services_timeout_s", "frame_timeout_s", "route_timeout_s", "path_timeout_s",
                "trajectory_timeout_s", "services_back_timeout_s", "adopt_timeout_s"),
}

#: Rates of the costly loops (per simulated second) and the least each may drop to on a
#: simulated clock: a rate r becomes max(r / k, least) on a clock k times faster, so the
#: machine does about the work per wall second it does on the wall clock. The least rates
#: keep the safety checks meaningful: a command at least every 50 ms against its 0.2 s
#: expiry, a pose every 50 ms against the controller's 0.5 s timeout, and a frame (the
#: localizer's correction of the odometry) every 2 s.
_WALL_RATES = {
    "sim_robot": {"cloud_rate_hz": 0.5, "pose_rate_hz": 20.0, "step_rate_hz": 100.0},
    "motion_controller": {"control_rate_hz": 20.0},
}

#: The fastest simulated clock the demo runs (``clock_scale``; the CLI's ``--clock-scale``
#: limit): the wall bounds above stay within their settings' limits up to it.
MAX_CLOCK_SCALE = 10.0


def on_clock(settings: Mapping[str, Mapping[str, Any]], scale: float,
             epoch_ns: int) -> dict[str, dict[str, Any]]:
    """``settings`` (per service) for a stack on a simulated clock ``scale`` times faster
    than the wall clock from ``epoch_ns``: every service gets the clock, the bounds of
    computation (:data:`_WALL_BOUNDS`) are scaled up and the rates of the costly loops
    (:data:`_WALL_RATES`) down. O(services).

    Raises
    ------
    DemoError
        A scaled value is outside its setting's limits (an override too large for the
        scale).
    """
    from bridgenav.services import SERVICES
    from bridgenav.services.runner import _resolve

    out = {}
    for name, given in settings.items():
        kind = _resolve(SERVICES[name].settings)
        values = {**given, "clock": {"scale": scale, "epoch_ns": epoch_ns}}
        base = {f: float(values.get(f, kind.model_fields[f].default))
                for f in (*_WALL_BOUNDS.get(name, ()), *_WALL_RATES.get(name, {}))}
        for field in _WALL_BOUNDS.get(name, ()):
            values[field] = base[field] * scale
        for field, least in _WALL_RATES.get(name, {}).items():
            values[field] = max(base[field] / scale, min(least, base[field]))
        try:
            kind.model_validate(values)
        except ValueError as err:
            raise DemoError(f"{name}'s settings on a clock x{scale:g}: {err}") from err
        out[name] = values
    return out


def run_demo(
    *,
    shape: str = DEFAULT_SHAPE,
    seed: int = DEFAULT_SEED,
    door: str = DOOR,
    free_port: bool = False,
    timeout_s: float | None = None,
    json_path: Path | None = None,
    figure_path: Path | None = None,
    workdir: Path | None = None,
    progress: TextIO | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    chaos: int = 0,
    chaos_seed: int = 0,
    record_path: Path | None = None,
    layout: Path | None = None,
    mode: Mode | None = None,
    clock_scale: float = 1.0,
    interrupted: threading.Event | None = None,
) -> dict[str, Any]:
    """Run one demo mission end to end; the report (see :mod:`bridgenav.services.report`).

    Parameters
    ----------
    shape, seed : the simulated structure (``make_structure(shape, seed=seed)``).
    layout : a structure of the user's own instead (a GeoJSON layout,
        :func:`bridgenav.layout.load_layout`); ``shape`` is then ignored.
    mode : ``frame`` (one perceived frame) or ``bridge`` (frame after frame over the map);
        default ``bridge`` for the whole-bridge shapes (truss, grid, girders), else ``frame``.
    door : the hub's endpoint (``tcp/HOST:PORT``).
    free_port : when the door's port is taken, use a free port on the same host instead of
        failing.
    timeout_s : the whole mission's deadline, from the start of the processes (default
        110 s in frame mode, 3600 s in bridge mode: in real time the truss took 14 minutes
        and the grid 25 and 28, as measured).
    json_path, figure_path : where to write the report JSON and the figure (optional).
    workdir : where settings files and logs go (default: a new temporary directory, kept).
    progress : where progress lines go (default stderr).
    overrides : per service, settings that replace the demo's (e.g. faster limits in tests).
    chaos : SIGKILL a random process this many times during the mission, each restarted
        about a second later (:class:`bridgenav.services.chaos.Chaos`); the report lists
        the kills under ``chaos``.
    chaos_seed : the seed of the victims and times.
    record_path : record the mission into this MCAP file (the recorder starts before the
        services and stops after them; the report says where, under ``recording``).
    clock_scale : run every process on a simulated clock this many times faster than the
        wall clock (1 to :data:`MAX_CLOCK_SCALE`; :class:`bridgenav.config.SimClock`): the
        mission's times in the report are simulated seconds, ``timeout_s`` stays wall time.
    interrupted : set by the caller's signal handler: the demo stops every process and
        raises KeyboardInterrupt at its next poll (as on Ctrl-C, and also when the handler's
        own KeyboardInterrupt was lost).

    Raises
    ------
    DemoError
        An unknown shape, the door's port is taken (and not ``free_port``), or a process
        could not start.
    """
    from bridgenav.sim.structures import SHAPES

    truth = None
    if layout is not None:
        from bridgenav.layout import load_layout

        truth = load_layout(layout)  # LayoutError names the feature, before any process
        shape = truth.name
    elif shape not in SHAPES:
        raise DemoError(f"unknown shape {shape!r}; expected one of {list(SHAPES)}")
    if mode is None:
        mode = default_mode(shape, layout=layout is not None)
    if mode not in ("frame", "bridge"):
        raise DemoError(f"unknown mode {mode!r}; expected 'frame' or 'bridge'")
    if not 1.0 <= clock_scale <= MAX_CLOCK_SCALE:
        raise DemoError(f"the clock scale must be in [1, {MAX_CLOCK_SCALE:g}], got "
                        f"{clock_scale!r}")
    if timeout_s is None:
        timeout_s = 110.0 if mode == "frame" else 3600.0
    services = demo_services(mode)
    out = progress if progress is not None else sys.stderr
    try:
        host, _ = host_port(door)
    except LaunchError as err:
        raise DemoError(f"the demo's door must be tcp/HOST:PORT, got {door!r}") from err
    if not door_is_free(door):
        if not free_port:
            raise DemoError(f"the door {door} is taken (another bridgenav hub or demo "
                            "running?); stop it, pass --door tcp/127.0.0.1:PORT, or "
                            "--free-port to pick a free port")
        door = free_door(host)
    wd = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="bridgenav-demo-"))
    t0 = time.monotonic()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {text}", file=out, flush=True)

    say(f"demo: shape {shape}, seed {seed}, {mode} mode, door {door}, logs in {wd}"
        + (f", simulated clock x{clock_scale:g}" if clock_scale != 1.0 else ""))
    settings = demo_settings(shape, seed, mode)
    if layout is not None:
        settings["sim_robot"] = {**settings["sim_robot"], "layout": str(Path(layout).resolve())}
        del settings["sim_robot"]["shape"]
    # the mission's store in the workdir: a restarted mission continues the same mission
    settings["mission"] = {"state_dir": str(wd / "mission-state"), **settings["mission"]}
    settings["localizer"] = {"state_dir": str(wd / "localizer-state"), **settings["localizer"]}
    if mode == "bridge" and layout is None:
        # from the structure's end, not its view pose (which may not be drivable from)
        from bridgenav.sim.mission import entry_pose
        from bridgenav.sim.structures import make_structure

        start = entry_pose(make_structure(shape, seed=seed), Robot().model())
        settings["sim_robot"]["start_pose"] = [round(float(v), 4) for v in start]
    for name, values in (overrides or {}).items():
        settings[name] = {**settings[name], **values}
    clock: dict[str, Any] = {}  # the recorder's too: its receipt times are on the stack's clock
    if clock_scale != 1.0:
        settings = on_clock(settings, clock_scale, time.time_ns())
        clock = {"clock": settings["mission"]["clock"]}
    status: MissionStatusMsg | None = None
    monkey = None
    with Stack(wd, door=door, interrupted=interrupted) as stack:
        stack.start("hub")
        obs = stack.observer()
        if record_path is not None:
            record_path.parent.mkdir(parents=True, exist_ok=True)
            stack.start("recorder", out=str(record_path), **clock)
            stack.wait_live(["hub", "recorder"], timeout_s=min(60.0, timeout_s))
            say(f"recording into {record_path}")
        for name in services[1:]:
            stack.start(name, **settings[name])
        stack.wait_live(services, timeout_s=min(60.0, timeout_s))
        say(f"all {len(services)} processes live")
        if chaos > 0:
            from bridgenav.services.chaos import Chaos

            # every process but the simulator, which is the robot itself (see Chaos)
            monkey = Chaos(stack, obs, settings, n=chaos, seed=chaos_seed,
                           targets=tuple(n for n in services if n != "sim_robot"),
                           t0_s=t0, say=say).start()
        last_line, last_print = "", 0.0
        deadline = t0 + timeout_s
        while time.monotonic() < deadline:
            stack.check_interrupted()
            dead = [p for p in stack.dead() if monkey is None or not monkey.is_down(p.name)]
            if dead:
                p = dead[0]
                say(f"{p.name} exited with code {p.popen.returncode}")
                break
            got = obs.last("mission/status")
            status = got.msg if got is not None else None
            line, where = _progress_line(status, obs)
            now = time.monotonic()
            if line != last_line or now - last_print > 5.0:
                say(f"{line}{where}")
                last_line, last_print = line, now
            if status is not None and status.state in _FINAL:
                break
            seen = len(obs.received("mission/status"))
            obs.wait_for(lambda o, n=seen: len(o.received("mission/status")) > n, 0.5)
        else:
            say(f"timed out after {timeout_s:g} s")
        if monkey is not None:
            monkey.stop()
        if status is None or status.state != MissionState.DONE:
            # what each process was doing when the mission did not finish (more of a dead
            # one's: its traceback): the logs stay in the workdir, but a failed run in CI
            # leaves only what it printed
            say("the mission did not finish; the processes' logs end:\n" + "\n".join(
                f"  {p.name}:\n" + "\n".join(
                    f"    {line}" for line in
                    p.log_tail(_TAIL_LINES if p.alive() else _DEAD_TAIL_LINES).splitlines())
                for p in stack.procs.values()))
        result = reporting.build_report(
            obs, shape=shape, seed=seed, door=door, t0_s=t0, timed_out=time.monotonic()
            >= deadline, dead=[p.name for p in stack.dead()],
            robot=Robot(**settings["sim_robot"].get("robot", {})).model(), truth=truth,
        )
        codes = stack.stop(last=("recorder",))
        pids = {n: p.pid for n, p in stack.procs.items()}
    if record_path is not None:
        result["recording"] = {"path": str(record_path), "exit_code": codes.get("recorder")}
    result["exit_codes"] = codes
    result["pids"] = pids
    if monkey is not None:
        result["chaos"] = {"requested": chaos, "seed": chaos_seed,
                           "kills": [k.as_dict() for k in monkey.kills]}
    result["workdir"] = str(wd)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2) + "\n")
    if figure_path is not None:
        figure_path.parent.mkdir(parents=True, exist_ok=True)
        reporting.write_figure(result, figure_path)
    say(reporting.summary(result))
    for k in result.get("chaos", {}).get("kills", []):
        say(f"chaos: {k['service']} SIGKILLed at {k['killed_s']:.1f} s (pid {k['pid']}, "
            f"while {k['mission_state']}), restarted at {k['restarted_s']:.1f} s")
    return result


def _progress_line(status: MissionStatusMsg | None, obs: Observer) -> tuple[str, str]:
    """The status line (printed when it changes) and where the robot is (appended)."""
    if status is None:
        return "waiting for the mission's first status", ""
    done = sum(b.inspected for b in status.coverage)
    bars = f"bars {done}/{len(status.coverage)}" if status.coverage else "bars -"
    pose = obs.last("state/pose")
    where = ""
    if pose is not None and status.state == MissionState.EXECUTING:
        p = pose.msg
        where = f"; robot at ({p.x_m:+.2f}, {p.y_m:+.2f}, {p.yaw_rad:+.2f})"
    return (f"{status.state.value:<17} {bars} ({100 * status.progress:3.0f}%)  "
            f"{status.message}"), where
