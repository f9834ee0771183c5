"""The ``bridgenav`` command line.

Exit codes: 0 success, 1 invalid input, 2 usage error (click), 3 infeasible.
Results go to stdout or files; logs go to stderr. Commands that start processes import the
services lazily so ``import bridgenav`` stays transport-free.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from bridgenav.errors import InfeasibleError, InvalidInputError

app = typer.Typer(no_args_is_help=True, add_completion=False, help=__doc__)
log = logging.getLogger("bridgenav.cli")

F = TypeVar("F", bound=Callable[..., Any])

# Options for real clouds, shared by perceive, plan and show.
TransformOpt = Annotated[Path | None, typer.Option(
    "--transform", help="a 4 x 4 matrix (text rows or JSON) taking the cloud (camera or "
    "sensor frame, after --units) to map; map z is up")]
ZRangeOpt = Annotated[tuple[float, float] | None, typer.Option(
    "--z-range", help="keep only points with LO <= z <= HI (map metres)")]
CropOpt = Annotated[tuple[float, float, float, float] | None, typer.Option(
    "--crop", help="keep only points with XMIN <= x <= XMAX, YMIN <= y <= YMAX (map metres)")]
UnitsOpt = Annotated[str, typer.Option(help="units of the cloud's coordinates: m | cm | mm")]
CellOpt = Annotated[float | None, typer.Option(
    "--cell", help="occupancy-grid cell (m); default: chosen from the point spacing")]
MinWidthOpt = Annotated[float | None, typer.Option(
    "--min-width", help="narrowest flange (m) that is a bar (default 0.2)")]
MaxWidthOpt = Annotated[float | None, typer.Option(
    "--max-width", help="widest flange (m) that is a bar (default 1.0)")]
AnyPlaneOpt = Annotated[bool, typer.Option(
    "--any-plane", help="segment the dominant plane even when it is not level in map")]
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def _exit_codes(fn: F) -> F:
    """Map bridgenav errors to the documented exit codes with a one-line message."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except InvalidInputError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(1) from err
        except InfeasibleError as err:
            typer.echo(f"infeasible: {err}", err=True)
            raise typer.Exit(3) from err

    return wrapper  # type: ignore[return-value]


@app.command()
@_exit_codes
def route(
    structure: Annotated[
        Path, typer.Argument(help="perception JSON (its 'graph' object) or a bare graph JSON")
    ],
    start: Annotated[int, typer.Option(help="vertex id where the walk begins")],
    end: Annotated[int, typer.Option(help="vertex id where the walk ends")],
    method: Annotated[str, typer.Option(help="exact | paper (Bui & La Algorithm 3)")] = "exact",
    json_out: Annotated[
        Path | None, typer.Option("--json", help="write the route JSON here")
    ] = None,
) -> None:
    """Write the shortest walk over every bar of the graph from START to END."""
    from bridgenav.postman import inspection_route
    from bridgenav.structure_graph import StructureGraph

    try:
        data = json.loads(structure.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InvalidInputError(f"cannot read graph JSON {structure}: {err}") from err
    if not isinstance(data, dict):
        raise InvalidInputError(f"{structure}: expected a JSON object with a graph")
    graph = StructureGraph.from_dict(data.get("graph", data))
    result = inspection_route(graph, start, end, method=method)  # type: ignore[arg-type]
    if json_out is None:
        typer.echo(
            f"{result.method} route {start} -> {end}: {len(result.edge_walk)} edges, "
            f"{result.length_m:.3f} m ({result.deadhead_m:.3f} m deadhead, "
            f"backend {result.backend})"
        )
    else:
        try:
            json_out.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        except OSError as err:
            raise InvalidInputError(f"cannot write route JSON {json_out}: {err}") from err


@app.command("run")
@_exit_codes
def run_cmd(
    service: Annotated[str, typer.Argument(help="service name: hub, or any registered one")],
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML settings file (must exist)")
    ] = None,
) -> None:
    """Run one bridgenav service until SIGTERM/SIGINT (under systemd: Type=notify)."""
    from bridgenav.services import runner  # lazy: keeps `import bridgenav` transport-free

    raise typer.Exit(runner.run_service(service, config))


@app.command()
@_exit_codes
def status(
    connect: Annotated[
        str, typer.Option("--connect", help="the door: a Zenoh endpoint such as tcp/H:P")
    ] = "tcp/127.0.0.1:7447",
    timeout_s: Annotated[
        float, typer.Option("--timeout-s", min=0.01, help="connect and query timeout [s]")
    ] = 2.0,
    robot: Annotated[str | None, typer.Option(help="only this robot id")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON to stdout")] = False,
) -> None:
    """List the live bridgenav services seen through the door (liveliness tokens)."""
    from bridgenav.services import hub, runner

    try:
        report = hub.live_services(connect, robot_id=robot, timeout_s=timeout_s)
    except runner.TransportError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from err
    if as_json:
        typer.echo(json.dumps({
            "door": report.door,
            "services": [{"robot_id": s.robot_id, "name": s.name} for s in report.services],
            "errors": list(report.errors),
        }))
    else:
        for s in report.services:
            typer.echo(f"{s.robot_id}\t{s.name}")
    if not report.services:
        typer.echo(f"no live services seen through {report.door}", err=True)
    if report.errors:
        typer.echo(f"query incomplete: {'; '.join(report.errors)}", err=True)
        raise typer.Exit(1)


def _connect_override(connect: str | None) -> dict[str, Any]:
    return {} if connect is None else {"zenoh": {"connect": [connect]}}


def _given(**options: Any) -> dict[str, Any]:
    """The options the user gave: an option left out must not override the settings file or
    the environment (keyword arguments are the settings' highest source)."""
    return {k: v for k, v in options.items() if v is not None}


@app.command()
@_exit_codes
def record(
    out: Annotated[Path, typer.Argument(help="the MCAP file to write")],
    connect: Annotated[
        str | None, typer.Option(help="the door, a Zenoh endpoint (default: the settings')")
    ] = None,
    keys: Annotated[
        str | None, typer.Option(help="key expression to record (default: bridgenav/**)")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(min=0.001, help="stop after this many seconds")
    ] = None,
    foxglove: Annotated[
        bool | None,
        typer.Option(help="also write the Foxglove-schema channels for viewing (default: yes)"),
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML settings file (must exist)")
    ] = None,
) -> None:
    """Record every bridgenav message (and liveliness change) seen through the door into an
    MCAP file, until Ctrl-C/SIGTERM or --duration; the file is then finished (summary and
    indexes). A file cut short by a hard kill is readable and `bridgenav recover` finishes it."""
    from bridgenav.config import RecorderSettings, load_settings
    from bridgenav.services import recorder, runner

    settings = load_settings(RecorderSettings, config, out=out,
                             **_given(keys=keys, duration_s=duration, foxglove=foxglove),
                             **_connect_override(connect))
    raise typer.Exit(runner.run_function(recorder.run, settings))


@app.command()
@_exit_codes
def recover(
    src: Annotated[Path, typer.Argument(help="a recording whose recorder was killed")],
    dst: Annotated[Path, typer.Argument(help="the finished copy to write")],
) -> None:
    """Rewrite the readable part of a recording (every complete chunk) as a finished file."""
    from bridgenav.services.recorder import recover as recover_file

    n, truncated = recover_file(src, dst)
    typer.echo(f"{dst}: {n} messages{' (the source was cut short)' if truncated else ''}")


@app.command()
@_exit_codes
def replay(
    src: Annotated[Path, typer.Argument(metavar="IN", help="an MCAP recording")],
    rate: Annotated[float, typer.Option(min=0.001, help="speed: 2 is twice as fast")] = 1.0,
    keys: Annotated[
        list[str] | None, typer.Option("--keys", help="key expression to replay (repeatable)")
    ] = None,
    connect: Annotated[
        str | None, typer.Option(help="the door, a Zenoh endpoint (default: the settings')")
    ] = None,
    wait_for: Annotated[
        list[str] | None,
        typer.Option("--wait-for", help="wait for this process's liveliness token first"),
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML settings file (must exist)")
    ] = None,
) -> None:
    """Republish a recording's bridgenav messages with their original timing (scaled by
    --rate), e.g. a mission's clouds and goals through a new perception or planner."""
    from bridgenav.config import ReplaySettings, load_settings
    from bridgenav.services import replay as replay_mod
    from bridgenav.services import runner

    extra: dict[str, Any] = {"keys": tuple(keys)} if keys else {}
    if wait_for:
        extra["wait_for"] = tuple(wait_for)
    settings = load_settings(ReplaySettings, config, input=src, rate=rate, **extra,
                             **_connect_override(connect))
    raise typer.Exit(runner.run_function(replay_mod.run, settings))


@app.command()
@_exit_codes
def view(
    connect: Annotated[
        str | None, typer.Option(help="the door, a Zenoh endpoint (default: the settings')")
    ] = None,
    port: Annotated[
        int | None, typer.Option(min=0, max=65535, help="WebSocket port (default: 8765)")
    ] = None,
    host: Annotated[
        str | None, typer.Option(help="address to bind (default: loopback, 127.0.0.1)")
    ] = None,
    robot: Annotated[str | None, typer.Option(help="robot id to show")] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML settings file (must exist)")
    ] = None,
    write_layout: Annotated[
        Path | None,
        typer.Option("--write-layout", help="write the Foxglove layout of --robot here, exit"),
    ] = None,
) -> None:
    """Watch the robot live in Foxglove: a Zenoh -> Foxglove WebSocket bridge. Open Foxglove,
    connect to ws://HOST:PORT (Foxglove WebSocket), import deploy/foxglove/bridgenav-layout.json."""
    from bridgenav.config import ViewSettings, load_settings
    from bridgenav.services import runner
    from bridgenav.services import view as view_mod

    if write_layout is not None:
        text = json.dumps(json.loads(view_mod.layout(robot or "ara1").to_json()), indent=2)
        try:
            write_layout.write_text(text + "\n")
        except OSError as err:
            raise InvalidInputError(f"cannot write {write_layout}: {err}") from err
        typer.echo(f"wrote {write_layout}")
        return
    extra: dict[str, Any] = {} if robot is None else {"robot_id": robot}
    settings = load_settings(ViewSettings, config, **_given(port=port, host=host), **extra,
                             **_connect_override(connect))
    raise typer.Exit(runner.run_function(view_mod.run, settings))


@app.command()
@_exit_codes
def demo(
    shape: Annotated[str, typer.Option(
        help="L | T | cross | K | I | truss | grid | girders")] = "T",
    json_out: Annotated[
        Path | None, typer.Option("--json", help="write the report JSON here")
    ] = None,
    figure: Annotated[
        Path | None, typer.Option(help="draw the executed path over the structure (.png)")
    ] = None,
    seed: Annotated[int, typer.Option(min=0, help="structure seed (0 = nominal shape)")] = 1,
    timeout_s: Annotated[float | None, typer.Option(
        "--timeout-s", min=1.0,
        help="deadline of the whole mission [s] (default 110 in frame mode, 3600 in bridge)")
    ] = None,
    door: Annotated[
        str, typer.Option(help="the hub's endpoint, tcp/HOST:PORT")
    ] = "tcp/127.0.0.1:7447",
    free_port: Annotated[
        bool, typer.Option(help="if the door's port is taken, use a free one instead")
    ] = False,
    chaos: Annotated[int, typer.Option(
        min=0, help="SIGKILL a random process this many times during the mission, each "
        "restarted ~1 s later; the report lists the kills")] = 0,
    chaos_seed: Annotated[int, typer.Option(min=0, help="seed of the chaos")] = 0,
    record: Annotated[
        Path | None, typer.Option(help="record the mission into this MCAP file")
    ] = None,
    layout: Annotated[Path | None, typer.Option(
        help="a structure of your own instead of --shape: GeoJSON member centrelines with "
        "width_m (see `bridgenav synth --layout`)")] = None,
    mode: Annotated[str | None, typer.Option(
        help="frame: plan one perceived frame; bridge: frame after frame over the "
        "localizer's steel map, no perception (default: bridge for truss, grid and girders, "
        "frame for the paper shapes and layouts)")] = None,
    start_pose: Annotated[str | None, typer.Option(
        help="the robot's start 'x,y,yaw' in map [m, m, rad] (default the structure's view "
        "pose)")] = None,
    clock_scale: Annotated[float, typer.Option(
        min=1.0, max=10.0, help="run every process on a simulated clock this many times "
        "faster than real time (the report's mission times are simulated seconds)")] = 1.0,
) -> None:
    """Run one inspection mission: hub + seven services as processes on loopback, a simulated
    robot on a built-in structure; progress on stderr, report JSON and figure.

    Exit code 0 only when the mission is DONE with every bar inspected and no off-steel
    pose; 3 when it is not; 1 when it cannot run (the door's port taken, a bad option).
    """
    import signal
    import threading

    from bridgenav.services import demo as demo_mod  # lazy: starts processes, imports zenoh

    interrupted = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        interrupted.set()  # the demo's polls raise again if this one is lost in native code
        raise KeyboardInterrupt

    overrides = None
    if start_pose is not None:
        try:
            pose = [float(v) for v in start_pose.split(",")]
        except ValueError:
            pose = []
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise InvalidInputError(
                f"--start-pose must be three finite numbers 'x,y,yaw', got {start_pose!r}")
        overrides = {"sim_robot": {"start_pose": pose}}
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = demo_mod.run_demo(shape=shape, seed=seed, door=door, free_port=free_port,
                                   timeout_s=timeout_s, json_path=json_out,
                                   figure_path=figure, chaos=chaos, chaos_seed=chaos_seed,
                                   record_path=record, layout=layout, mode=mode,
                                   overrides=overrides, clock_scale=clock_scale,
                                   interrupted=interrupted)
    except KeyboardInterrupt:
        typer.echo("demo interrupted; every process stopped", err=True)
        raise typer.Exit(130) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    typer.echo(json.dumps({k: result[k] for k in ("success", "mission", "off_steel_poses")}
                          | {"coverage": {k: v for k, v in result["coverage"].items()
                                          if k.endswith(("_inspected", "_total"))}}))
    if not result["success"]:
        raise typer.Exit(3)


@app.command()
@_exit_codes
def synth(
    out: Annotated[
        Path, typer.Option(help="point cloud to write (.pcd, .ply or .npy), camera frame")
    ],
    shape: Annotated[
        str | None,
        typer.Argument(help="L | T | cross | K | I | truss | grid | girders (or --layout)"),
    ] = None,
    layout: Annotated[
        Path | None,
        typer.Option(help="a structure of your own: GeoJSON member centrelines with width_m"),
    ] = None,
    seed: Annotated[int, typer.Option(help="structure and frame seed (0 = nominal shape)")] = 0,
    truth: Annotated[
        Path | None, typer.Option(help="write the ground truth, pose and extrinsic (JSON)")
    ] = None,
    pose: Annotated[
        str | None,
        typer.Option(help="robot pose X,Y,YAW in map (m, m, rad); default: the view pose"),
    ] = None,
    camera_mount: Annotated[str, typer.Option("--mount", help="mast | paper")] = "mast",
) -> None:
    """Simulate one depth-camera frame of a steel structure: the cloud and its ground truth."""
    from bridgenav.cloud import write as write_cloud
    from bridgenav.sim.camera import CameraConfig, DepthCamera, mount
    from bridgenav.sim.structures import make_structure

    if (shape is None) == (layout is None):
        raise InvalidInputError("give either a SHAPE or --layout FILE")
    if layout is not None:
        from bridgenav.layout import load_layout

        structure = load_layout(layout)
    else:
        structure = make_structure(shape, seed=seed)
    if pose is None:
        xyyaw = [float(v) for v in structure.view_pose]
    else:
        try:
            xyyaw = [float(v) for v in pose.split(",")]
        except ValueError as err:
            raise InvalidInputError(f"--pose {pose!r}: expected X,Y,YAW numbers") from err
        if len(xyyaw) != 3:
            raise InvalidInputError(f"--pose {pose!r}: expected three numbers X,Y,YAW")
    camera = DepthCamera(CameraConfig(extrinsic=mount(camera_mount)))
    frame = camera.capture(structure, xyyaw, seed=seed)
    write_cloud(out, frame.points)
    if truth is not None:
        record = structure.to_truth_dict()
        record["frame"] = {
            **frame.to_dict(), "cloud": str(out), "seed": seed, "mount": camera_mount,
            "camera": camera.config.to_dict(),
        }
        try:
            truth.write_text(json.dumps(record, indent=1) + "\n")
        except OSError as err:
            raise InvalidInputError(f"cannot write truth JSON {truth}: {err}") from err
    x, y, yaw = xyyaw
    typer.echo(
        f"{structure.name} seed {seed}: {len(frame.points)} points from pose ({x:.3f}, {y:.3f}, "
        f"{yaw:.3f}) -> {out}"
    )


@app.command()
@_exit_codes
def show(
    cloud_path: Annotated[
        Path, typer.Argument(metavar="CLOUD", help="a .pcd, .ply or .npy point cloud")
    ],
    out: Annotated[Path, typer.Option("--out", help="picture to write (.png, .pdf, .svg)")],
    max_points: Annotated[
        int, typer.Option(min=1, help="draw at most this many points, evenly spaced")
    ] = 200_000,
    transform_file: TransformOpt = None,
    z_range: ZRangeOpt = None,
    crop: CropOpt = None,
    units: UnitsOpt = "m",
) -> None:
    """Draw CLOUD from above: x, y in metres (its own frame, or map with --transform),
    points coloured by height z; --z-range and --crop keep what perceive would see."""
    import numpy as np
    from matplotlib.figure import Figure  # a bare Figure renders with Agg: no GUI, no pyplot

    pts, transform, _ = _cloud_in(cloud_path, units=units, transform_file=transform_file,
                                  truth=None)
    pts = np.asarray(pts, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if transform is not None:
        pts = transform.apply(pts)
    lo, hi = _crop_box(z_range, crop)
    pts = pts[((pts >= np.asarray(lo)) & (pts <= np.asarray(hi))).all(axis=1)]
    total = len(pts)
    if total == 0:
        raise InvalidInputError(f"{cloud_path} holds no finite points to draw"
                                + (" inside the crop" if z_range or crop else ""))
    if total > max_points:
        pts = pts[np.linspace(0, total - 1, max_points).astype(np.intp)]
    pts = pts[np.argsort(pts[:, 2], kind="stable")]  # the highest points are drawn on top
    z_lo, z_hi = np.percentile(pts[:, 2], [1.0, 99.0])  # stray returns must not flatten it
    fig = Figure(figsize=(8.0, 7.0), layout="constrained")
    ax = fig.subplots()
    dots = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=1.0, linewidths=0, rasterized=True,
                      vmin=z_lo, vmax=max(z_hi, z_lo + 1e-3))  # fmt: skip
    fig.colorbar(dots, ax=ax, label="z [m]", extend="both")
    ax.set_aspect("equal")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{cloud_path.name}: {len(pts)} of {total} points")
    try:
        fig.savefig(out, dpi=150)
    except (OSError, ValueError) as err:  # ValueError: a suffix matplotlib cannot write
        raise InvalidInputError(f"cannot write {out}: {err}") from err
    typer.echo(f"wrote {out}: {len(pts)} of {total} finite points")


@app.command()
@_exit_codes
def perceive(
    cloud_path: Annotated[
        Path, typer.Argument(metavar="CLOUD", help="a .pcd, .ply or .npy point cloud")
    ],
    json_out: Annotated[
        Path | None, typer.Option("--json", help="write the perception JSON here")
    ] = None,
    figure: Annotated[
        Path | None, typer.Option(help="picture: cloud, segmentation, polygons and graph")
    ] = None,
    truth: Annotated[
        Path | None,
        typer.Option(help="truth JSON of `bridgenav synth`: its pose and extrinsic bring the "
                     "cloud into map (else the cloud's own frame is used)"),
    ] = None,
    selection: Annotated[
        str, typer.Option(help="segmentation rule: geometric | paper | paper-sqrt")
    ] = "geometric",
    seed: Annotated[int, typer.Option(help="seed of the EM-GMM (paper rules)")] = 0,
    transform_file: TransformOpt = None,
    z_range: ZRangeOpt = None,
    crop: CropOpt = None,
    units: UnitsOpt = "m",
    cell: CellOpt = None,
    min_width: MinWidthOpt = None,
    max_width: MaxWidthOpt = None,
    any_plane: AnyPlaneOpt = False,
) -> None:
    """Perceive the steel structure in CLOUD: bars, junctions, their polygons and the graph.

    The steel must be the dominant plane of the cloud (crop it with --z-range and --crop).
    Coordinates are those of the plane (the target frame's x, y when the plane is level at
    z = 0: the map frame with --truth or --transform). Doubts about a result (a graph in
    pieces, most points unlabelled, ...) are warnings on stderr and in the JSON.
    """
    from bridgenav.pipeline import perceive as run_perception

    pts, transform, _ = _cloud_in(cloud_path, units=units, transform_file=transform_file,
                                  truth=truth)
    config = _perception_config(selection=selection, seed=seed, cell=cell, min_width=min_width,
                                max_width=max_width, any_plane=any_plane, z_range=z_range,
                                crop=crop)
    structure = run_perception(pts, config, transform=transform)
    _echo_warnings(structure)
    record = structure.to_dict()
    record["frame_id"] = "map" if transform is not None else "input"
    text = json.dumps(record, indent=1) + "\n"
    try:
        if json_out is not None:
            json_out.write_text(text)
        if figure is not None:
            _perception_figure(structure, pts, transform).savefig(figure, dpi=120)
    except (OSError, ValueError) as err:  # ValueError: a suffix matplotlib cannot write
        raise InvalidInputError(f"cannot write output: {err}") from err
    kinds = [c.kind for c in structure.clusters]
    d = structure.diagnostics
    typer.echo(
        f"{cloud_path.name}: {kinds.count('bar')} bars, {kinds.count('junction')} junctions, "
        f"{len(structure.graph.vertices)} vertices, {len(structure.graph.edges)} edges "
        f"({d.selection}, {1e3 * d.timings_s['total']:.0f} ms)"
    )
    if json_out is None and figure is None:
        typer.echo(text, nl=False)


def _perception_figure(structure: Any, raw: Any, transform: Any) -> Any:
    """Three panels as the paper's figure rows: the cloud from above, the segmentation
    (points coloured by cluster), the polygons with the numbered graph."""
    import numpy as np
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    pts = np.asarray(raw, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if transform is not None:
        pts = transform.apply(pts)
    pts = pts[np.linspace(0, len(pts) - 1, min(len(pts), 100_000)).astype(np.intp)]
    cmap = colormaps["tab20"]
    fig = Figure(figsize=(18.0, 6.5), layout="constrained")
    ax_cloud, ax_seg, ax_graph = fig.subplots(1, 3, sharex=True, sharey=True)
    ax_cloud.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.3, linewidths=0, rasterized=True)
    ax_cloud.set_title(f"cloud ({len(raw)} points), coloured by z")
    xy, lab = structure.points_xy, structure.labels
    ax_seg.scatter(xy[:, 0], xy[:, 1], c=[cmap(k % 20) if k >= 0 else (0.7, 0.7, 0.7, 1.0)
                                         for k in lab], s=1.0, linewidths=0, rasterized=True)
    ax_seg.set_title(f"segmentation: {structure.diagnostics.chosen_count} clusters "
                     f"({structure.diagnostics.selection})")
    for c in structure.clusters:
        ring = np.asarray(c.polygon.exterior.coords)
        ax_graph.fill(ring[:, 0], ring[:, 1], color=cmap(c.id % 20), alpha=0.35,
                      hatch="//" if c.kind == "junction" else None)
        ax_graph.plot(ring[:, 0], ring[:, 1], color="k", lw=0.6)
    g = structure.graph
    for e in g.edges:
        u, v = g.vertex(e.u), g.vertex(e.v)
        ax_graph.plot([u.x_m, v.x_m], [u.y_m, v.y_m], color="tab:red", lw=1.5)
    marker = {"centre": "o", "border": "s", "end": "^", "junction": "D", "frontier": "*"}
    for v in g.vertices:
        ax_graph.plot(v.x_m, v.y_m, marker[v.kind], color="k", ms=4)
        ax_graph.annotate(str(v.id), (v.x_m, v.y_m), xytext=(3, 3), textcoords="offset points",
                          fontsize=7)
    ax_graph.set_title("polygons (junctions hatched) and graph (o centre, s border, ^ end)")
    for ax in (ax_cloud, ax_seg, ax_graph):
        ax.set_aspect("equal")
        ax.set(xlabel="x [m]", ylabel="y [m]")
    return fig


def _read_transform(path: Path) -> Any:
    """A rigid 4 x 4 matrix from a text file (four rows of four numbers, spaces or commas)
    or JSON (a list of rows, or an object with a "matrix" list)."""
    import numpy as np

    from bridgenav.transform import Transform

    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise InvalidInputError(f"--transform {path}: cannot read it ({err})") from err
    try:
        data = json.loads(text)
        rows = data["matrix"] if isinstance(data, dict) else data
        matrix = np.asarray(rows, dtype=np.float64)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        try:
            matrix = np.loadtxt(text.replace(",", " ").splitlines(), dtype=np.float64, ndmin=2)
        except ValueError as err:
            raise InvalidInputError(f"--transform {path}: not a 4 x 4 matrix ({err})") from err
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise InvalidInputError(f"--transform {path}: expected a 4 x 4 matrix of numbers, got "
                                f"shape {matrix.shape}")
    rot = matrix[:3, :3]
    if (not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6)
            or not np.allclose(rot.T @ rot, np.eye(3), atol=1e-4)
            or np.linalg.det(rot) < 0):
        raise InvalidInputError(f"--transform {path}: not a rigid transform (rotation "
                                "orthonormal with determinant +1, last row 0 0 0 1)")
    return Transform(rot, matrix[:3, 3])


def _cloud_in(
    cloud_path: Path, *, units: str, transform_file: Path | None, truth: Path | None
) -> tuple[Any, Any, Any]:
    """The cloud in metres, the transform into map (or None) and the truth pose (or None)."""
    from bridgenav import cloud

    if units not in _UNITS:
        raise InvalidInputError(f"--units {units!r}: expected one of {sorted(_UNITS)}")
    if transform_file is not None and truth is not None:
        raise InvalidInputError("give --truth or --transform, not both")
    pts = cloud.read(cloud_path)
    if units != "m":
        pts = pts * _UNITS[units]
    if truth is not None:
        transform, pose = _truth_frame(truth)
        return pts, transform, pose
    return pts, None if transform_file is None else _read_transform(transform_file), None


def _crop_box(z_range: Any, crop: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    inf = float("inf")
    lo, hi = [-inf, -inf, -inf], [inf, inf, inf]
    if crop is not None:
        lo[0], lo[1], hi[0], hi[1] = crop
    if z_range is not None:
        lo[2], hi[2] = z_range
    return tuple(lo), tuple(hi)


def _perception_config(*, selection: str = "geometric", seed: int = 0, cell: float | None,
                       min_width: float | None, max_width: float | None, any_plane: bool,
                       z_range: Any, crop: Any) -> Any:
    """The PerceptionConfig of the real-cloud options (unset ones keep their defaults)."""
    import dataclasses

    from bridgenav.pipeline import PerceptionConfig
    from bridgenav.segmentation import SegmentationConfig

    widths = {k: v for k, v in (("min_width_m", min_width), ("max_width_m", max_width))
              if v is not None}
    lo, hi = _crop_box(z_range, crop)
    base = PerceptionConfig()
    return dataclasses.replace(
        base,
        preprocess=dataclasses.replace(base.preprocess, crop_min_m=lo, crop_max_m=hi),
        segmentation=SegmentationConfig(selection=selection, seed=seed, cell_m=cell, **widths),
        any_plane=any_plane,
    )


def _echo_warnings(structure: Any) -> None:
    for text in structure.diagnostics.warnings:
        typer.echo(f"warning: {text}", err=True)


def _truth_frame(truth: Path) -> tuple[Any, Any]:
    """The ``map <- cloud`` transform and the robot pose stored by ``bridgenav synth``."""
    import numpy as np

    from bridgenav.transform import Transform

    try:
        frame = json.loads(truth.read_text())["frame"]
        matrix = np.asarray(frame["extrinsic"]["matrix"], dtype=np.float64)
        pose = np.asarray(frame["pose"], dtype=np.float64).reshape(3)
        extrinsic = Transform(matrix[:3, :3], matrix[:3, 3])
        to_map = Transform.from_pose2d(*pose, z_m=float(frame.get("top_z_m", 0.0)))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InvalidInputError(f"--truth {truth}: no usable frame pose/extrinsic ({err})") \
            from err
    return to_map @ extrinsic, pose


@app.command()
@_exit_codes
def plan(
    cloud_path: Annotated[
        Path, typer.Argument(metavar="CLOUD", help="a .pcd, .ply or .npy point cloud")
    ],
    start: Annotated[
        int | None, typer.Option(help="route start vertex (default: nearest the robot)")
    ] = None,
    end: Annotated[
        int | None, typer.Option(help="route end vertex (default: farthest along the steel)")
    ] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the plan JSON")] = None,
    figure: Annotated[Path | None, typer.Option(help="picture of the plan")] = None,
    truth: Annotated[
        Path | None,
        typer.Option(help="truth JSON of `bridgenav synth`: pose and extrinsic bring the cloud "
                     "into map and give the robot's pose (else: cloud in base_link, robot at 0)"),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="the path planner's TOML settings (robot, planner, "
                     "seed): plan as that stack would; default its defaults"),
    ] = None,
    margin_m: Annotated[
        float | None, typer.Option(help="foot corner clearance from the edge (m); default "
                                   "the path planner's planner.margin_m")
    ] = None,
    seed: Annotated[
        int | None, typer.Option(help="seed of the path search; default the path planner's")
    ] = None,
    pose: Annotated[tuple[float, float, float] | None, typer.Option(
        "--pose", help="the robot's pose X Y YAW in map (m, m, rad), instead of --truth's")
    ] = None,
    transform_file: TransformOpt = None,
    z_range: ZRangeOpt = None,
    crop: CropOpt = None,
    units: UnitsOpt = "m",
    cell: CellOpt = None,
    min_width: MinWidthOpt = None,
    max_width: MaxWidthOpt = None,
    any_plane: AnyPlaneOpt = False,
) -> None:
    """Plan one frame: perceive CLOUD, route over every bar, footprint-safe path, trajectory.

    The robot and the planner options are the ``path_planner`` service's settings (defaults,
    ``BRIDGENAV_*`` variables, ``--config``), so the CLI plans the path the stack plans."""
    import dataclasses

    import numpy as np

    from bridgenav.config import PathPlannerSettings, load_settings
    from bridgenav.pipeline import perceive as run_perception
    from bridgenav.planning import plan_frame

    settings = load_settings(PathPlannerSettings, config)
    options = settings.planner.options()
    if margin_m is not None:
        options = dataclasses.replace(options, margin_m=margin_m)
    pts, transform, truth_pose = _cloud_in(cloud_path, units=units,
                                           transform_file=transform_file, truth=truth)
    robot_pose = np.asarray(pose if pose is not None else
                            truth_pose if truth_pose is not None else np.zeros(3), dtype=float)
    config = _perception_config(cell=cell, min_width=min_width, max_width=max_width,
                                any_plane=any_plane, z_range=z_range, crop=crop)
    structure = run_perception(pts, config, transform=transform)
    _echo_warnings(structure)
    result = plan_frame(structure, robot_pose, start=start, end=end, robot=settings.robot.model(),
                        options=options, seed=settings.seed if seed is None else seed)
    try:
        if json_out is not None:
            json_out.write_text(json.dumps(result.to_dict(), indent=1) + "\n")
        if figure is not None:
            _plan_figure(result).savefig(figure, dpi=120)
    except (OSError, ValueError) as err:
        raise InvalidInputError(f"cannot write output: {err}") from err
    typer.echo(
        f"{cloud_path.name}: route {result.route.walk[0]} -> {result.route.walk[-1]} "
        f"{result.route.length_m:.2f} m over {len(structure.graph.edges)} edges, path "
        f"{result.path.length_m:.2f} m in {len(result.path.legs)} legs, trajectory "
        f"{result.trajectory.duration_s:.1f} s"
    )


def _plan_figure(result: Any) -> Any:
    import numpy as np
    import shapely
    from matplotlib.figure import Figure  # a bare Figure renders with Agg: no GUI, no pyplot

    fig = Figure(figsize=(7, 7))
    ax = fig.subplots()
    for poly in getattr(result.structure.steel, "geoms", [result.structure.steel]):
        ax.fill(*np.asarray(shapely.get_exterior_ring(poly).coords).T, color="0.85", lw=0)
    xy = result.structure.graph.xy
    ax.plot(xy[:, 0], xy[:, 1], "k.", ms=4)
    poses = result.path.poses
    ax.plot(poses[:, 0], poses[:, 1], "-", color="tab:blue", lw=1.5, label="path")
    ax.plot(*result.start_pose[:2], "o", color="tab:green", label="start")
    ax.plot(*poses[-1, :2], "s", color="tab:red", label="end")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map)")
    ax.set_ylabel("y (m, map)")
    ax.legend(loc="best")
    return fig

mission_app = typer.Typer(no_args_is_help=True, help="The mission's stored state "
                          "(the state directory of the mission service).")
app.add_typer(mission_app, name="mission")

_STATE_DIR_OPTION = typer.Option(
    "--state-dir", help="the mission's state directory (default: the mission settings' "
    "state_dir, $STATE_DIRECTORY under systemd)")
_CONFIG_OPTION = typer.Option("--config", help="TOML settings file of the mission service")


def _state_dir(state_dir: Path | None, config: Path | None) -> Path:
    if state_dir is not None:
        return state_dir
    from bridgenav.config import MissionSettings, load_settings

    configured = load_settings(MissionSettings, config).state_dir
    if configured is None:
        raise InvalidInputError("no state directory: give --state-dir, or set the mission's "
                                "state_dir (BRIDGENAV_STATE_DIR, or STATE_DIRECTORY as systemd "
                                "does)")
    return Path(configured)


@mission_app.command("status")
@_exit_codes
def mission_status(
    state_dir: Annotated[Path | None, _STATE_DIR_OPTION] = None,
    config: Annotated[Path | None, _CONFIG_OPTION] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON to stdout")] = False,
) -> None:
    """Show the stored mission: phase, goal in flight, ids, poses and inspected spans."""
    from bridgenav.mission_store import MissionStore

    with MissionStore(_state_dir(state_dir, config), readonly=True) as store:
        record = store.record()
    if as_json:
        typer.echo(json.dumps(record.to_dict(), indent=1))
        return
    goal = record.goal
    covered = sum(float((v[:, 1] - v[:, 0]).sum()) for v in record.intervals.values())
    lines = [
        f"mission {record.mission_id} in {record.state_dir}",
        f"phase: {record.phase or 'none yet'}" + (f" ({record.message})" if record.message
                                                  else ""),
        "goal in flight: " + ("none" if goal is None else
                              f"{goal.goal_id} ({goal.phase}, frame {goal.frame_index})"),
        "next ids: " + (", ".join(f"{k} {v}" for k, v in sorted(record.next_ids.items()))
                        or "none handed out"),
        f"executed poses: {record.n_poses}",
        f"inspected: {covered:.2f} m over {len(record.intervals)} segments",
        "blobs: " + (", ".join(f"{k} ({v} B)" for k, v in sorted(record.blobs.items()))
                     or "none"),
    ]
    typer.echo("\n".join(lines))


@mission_app.command("reset")
@_exit_codes
def mission_reset(
    state_dir: Annotated[Path | None, _STATE_DIR_OPTION] = None,
    config: Annotated[Path | None, _CONFIG_OPTION] = None,
) -> None:
    """Forget the stored mission (poses, progress, phase, map, graph); ids never repeat.

    Refused (exit 1) while a mission service holds the state directory.
    """
    from bridgenav.mission_store import DB_NAME, MissionStore

    directory = _state_dir(state_dir, config)
    if not (directory / DB_NAME).is_file():
        typer.echo(f"no mission state in {directory}: nothing to reset", err=True)
        return
    with MissionStore(directory) as store:
        old = store.record()
        store.reset()
        new = store.record()
    typer.echo(f"mission {old.mission_id} ({old.n_poses} poses, phase {old.phase or 'none'}) "
               f"forgotten; new mission {new.mission_id} in {directory}")


@app.command()
@_exit_codes
def certs(
    directory: Annotated[Path, typer.Argument(help="where to write; created if missing")],
    robot_host: Annotated[str, typer.Option(
        help="the robot's address or host name, as the base hub connects to it")],
    days: Annotated[int, typer.Option(help="validity of every certificate")] = 365,
) -> None:
    """Write a CA, the robot's (CN bridgenav-robot) and the base station's (CN bridgenav-base)
    certificates and keys, both users files with fresh passwords and passwords.json, for the
    *.secure.json5 configs (keys and passwords mode 0600; see deploy/README.md)."""
    from bridgenav.certs import write_certificates

    made = write_certificates(directory, robot_host, days=days)
    for name in made.files:
        typer.echo(str(made.directory / name))


map_app = typer.Typer(no_args_is_help=True, add_completion=False,
                      help="Build steel maps from recorded frames and draw them.")
app.add_typer(map_app, name="map")


def _truth_camera(truth: Path) -> tuple[Any, Any, Any]:
    """(pose, ``base_link <- camera`` extrinsic, view footprint in base_link) of a frame
    recorded by ``bridgenav synth``."""
    import numpy as np

    from bridgenav.sim.camera import CameraConfig, DepthCamera
    from bridgenav.transform import Transform

    try:
        frame = json.loads(truth.read_text())["frame"]
        matrix = np.asarray(frame["extrinsic"]["matrix"], dtype=np.float64)
        pose = np.asarray(frame["pose"], dtype=np.float64).reshape(3)
        extrinsic = Transform(matrix[:3, :3], matrix[:3, 3])
        cam = frame["camera"]
        config = CameraConfig(
            width_px=int(cam["width_px"]), height_px=int(cam["height_px"]),
            hfov_deg=float(cam["hfov_deg"]), vfov_deg=float(cam["vfov_deg"]),
            min_depth_m=float(cam["min_depth_m"]), max_depth_m=float(cam["max_depth_m"]),
            extrinsic=extrinsic)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InvalidInputError(f"--truth {truth}: no usable frame pose, extrinsic and camera "
                                f"({err})") from err
    return pose, extrinsic, DepthCamera(config).view_xy()


@map_app.command("build")
@_exit_codes
def map_build(
    clouds: Annotated[list[Path], typer.Argument(metavar="CLOUDS...",
                                                 help="frames (.pcd, .ply, .npy), camera frame")],
    truth: Annotated[list[Path], typer.Option(
        help="per cloud, in the same order: the JSON of `bridgenav synth` with its pose "
        "(taken as the odometry pose), extrinsic and camera")],
    out: Annotated[Path, typer.Option(help="the steel map to write (.npz format)")],
    register: Annotated[bool, typer.Option(
        help="register each frame to the map so far (--no-register: fuse at the given "
        "poses)")] = True,
    trajectory: Annotated[Path | None, typer.Option(
        help="write each frame's map pose and mode (JSON)")] = None,
    resolution_m: Annotated[float, typer.Option(min=0.005, max=0.2, help="cell size")] = 0.02,
) -> None:
    """Build a steel map offline from recorded frames and their odometry poses."""
    from bridgenav import cloud
    from bridgenav.errors import BridgenavError
    from bridgenav.localization import Localizer, LocalizerConfig, plane_frame

    if len(clouds) != len(truth):
        raise InvalidInputError(f"{len(clouds)} clouds but {len(truth)} --truth files; give "
                                "one --truth per cloud")
    loc = Localizer(LocalizerConfig(resolution_m=resolution_m))
    rows = []
    for path, t in zip(clouds, truth, strict=True):
        pose, extrinsic, view = _truth_camera(t)
        try:
            frame: Any = plane_frame(cloud.read(path), extrinsic)
        except BridgenavError as err:
            frame = err
        if register:
            outcome = loc.process(frame, view, pose)
            used, mode, error = outcome.pose, outcome.mode, outcome.error
        else:
            used, mode = pose, "given"
            error = frame if isinstance(frame, BridgenavError) else None
            if error is None:
                loc.map.fuse(frame.xy, view, pose=pose, min_points=loc.config.min_points,
                             min_fraction=loc.config.min_fraction)
        rows.append({"cloud": str(path), "pose": [float(v) for v in used],
                     "odometry_pose": [float(v) for v in pose], "mode": mode,
                     "error": None if error is None else f"{type(error).__name__}: {error}"})
        if error is not None:
            typer.echo(f"{path}: {type(error).__name__}: {error}", err=True)
    try:
        loc.map.save(out)
        if trajectory is not None:
            trajectory.write_text(json.dumps({"frame_id": "map", "frames": rows}, indent=1)
                                  + "\n")
    except OSError as err:
        raise InvalidInputError(f"cannot write {err.filename}: {err}") from err
    good = sum(r["error"] is None for r in rows)
    typer.echo(f"{good} of {len(rows)} frames {'registered' if register else 'fused'}; "
               f"{loc.map.n_tiles} tiles, {loc.map.memory_bytes / 1e6:.2f} MB -> {out}")


@map_app.command("show")
@_exit_codes
def map_show(
    map_path: Annotated[Path, typer.Argument(metavar="MAP", help="a steel map (map build)")],
    out: Annotated[Path, typer.Option("--out", help="picture to write (.png, .pdf, .svg)")],
    trajectory: Annotated[Path | None, typer.Option(
        help="frames' poses to draw (the JSON of `map build --trajectory`)")] = None,
) -> None:
    """Draw a steel map: steel, not steel and unknown in three colours, and the trajectory."""
    import numpy as np
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure  # a bare Figure renders with Agg: no GUI, no pyplot
    from matplotlib.patches import Patch

    from bridgenav.steel_map import NOT_STEEL, STEEL, UNKNOWN, SteelMap

    m = SteelMap.load(map_path)
    grid = m.states()
    if grid.states.size == 0:
        raise InvalidInputError(f"{map_path} is an empty map: nothing to draw")
    colours = {UNKNOWN: "#d9d9d9", STEEL: "#2f5d8a", NOT_STEEL: "#f4efe1"}
    names = {UNKNOWN: "unknown", STEEL: "steel", NOT_STEEL: "not steel"}
    x0, y0 = grid.origin_xy_m
    rows, cols = grid.states.shape
    fig = Figure(figsize=(9.0, 6.0), layout="constrained")
    ax = fig.subplots()
    ax.imshow(grid.states, origin="lower", interpolation="nearest", vmin=0, vmax=2,
              cmap=ListedColormap([colours[k] for k in (0, 1, 2)]),
              extent=(x0, x0 + cols * grid.resolution_m, y0, y0 + rows * grid.resolution_m))
    handles = [Patch(color=colours[k], label=names[k]) for k in (STEEL, NOT_STEEL, UNKNOWN)]
    if trajectory is not None:
        try:
            frames = json.loads(trajectory.read_text())["frames"]
            xy = np.array([f["pose"][:2] for f in frames], dtype=np.float64).reshape(-1, 2)
        except (OSError, ValueError, KeyError, TypeError, IndexError) as err:
            raise InvalidInputError(f"--trajectory {trajectory}: no frame poses ({err})") \
                from err
        (line,) = ax.plot(xy[:, 0], xy[:, 1], ".-", color="tab:red", lw=1.0, ms=3,
                          label="trajectory")
        handles.append(line)
    ax.legend(handles=handles, loc="best")
    ax.set(xlabel="x (m, map)", ylabel="y (m, map)",
           title=f"{map_path.name}: {m.frames_fused} frames, {grid.resolution_m * 100:g} cm cells")
    try:
        fig.savefig(out, dpi=150)
    except (OSError, ValueError) as err:
        raise InvalidInputError(f"cannot write {out}: {err}") from err
    counts = {names[k]: int((grid.states == k).sum()) for k in (STEEL, NOT_STEEL, UNKNOWN)}
    typer.echo(f"wrote {out}: {counts}")


@app.command()
@_exit_codes
def stack(
    role: Annotated[str, typer.Argument(help="robot | base | all")],
    secure: Annotated[Path | None, typer.Option(
        help="a directory from `bridgenav certs`: use the deployed *.secure.json5 configs "
        "with its certificates and passwords")] = None,
    door: Annotated[str, typer.Option(help="this machine's hub endpoint (loopback)")
                    ] = "tcp/127.0.0.1:7447",
    link: Annotated[str | None, typer.Option(
        help="robot: the endpoint the base station joins (tls/HOST:7448 with --secure); "
        "base: the robot's endpoint to join")] = None,
    insecure: Annotated[bool, typer.Option(
        help="let the robot's hub listen on --link with neither TLS nor a login")] = False,
) -> None:
    """Run one machine's hub and services in the foreground, as its systemd target would
    (each restarted 1 s after a failure), until SIGTERM; no mission is started."""
    from bridgenav.services.stack import run_stack  # lazy: starts processes

    raise typer.Exit(run_stack(role, door=door, link=link, secure_dir=secure,  # type: ignore[arg-type]
                               insecure=insecure,
                               say=lambda text: typer.echo(text, err=True)))


def main() -> None:
    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    app()
