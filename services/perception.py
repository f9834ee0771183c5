"""The perception process: the newest cloud -> the structure in ``map``.

Subscribes ``sensor/cloud`` (a ring channel of one: a frame that arrives while the previous is
being perceived replaces any older one waiting), brings the points into ``map`` with the
pose and extrinsic carried in the message, calls :func:`bridgenav.pipeline.perceive` (with the
message's view footprint, so bars leaving the view end in ``frontier`` vertices) and
publishes ``perception/structure``, stamped with the cloud's capture time (so a consumer can
tell which frame a structure answers). A cloud that cannot be perceived (empty, no plane, no
bar) is a typed error on ``events/perception``; the process goes on.
"""

from __future__ import annotations

import numpy as np
import shapely

from bridgenav.config import PerceptionSettings
from bridgenav.msgs import (
    ClusterMsg,
    Header,
    LocalizationStatusMsg,
    PointCloudMsg,
    Pose2DMsg,
    StructureDiagnosticsMsg,
    StructureMsg,
    keys,
)
from bridgenav.pipeline import Structure as Perceived
from bridgenav.pipeline import perceive
from bridgenav.services import runner
from bridgenav.services.common import Latest

__all__ = ["run", "structure_message", "view_in_map"]


def view_in_map(cloud: PointCloudMsg,
                map_from_odom: Pose2DMsg | None = None) -> shapely.Polygon | None:
    """The cloud's view footprint (``view_xy``, ``base_link``) placed with its robot pose and
    ``map_from_odom`` (as :meth:`PointCloudMsg.map_from_camera`); None when it carries none."""
    if cloud.view_xy is None:
        return None
    xy = np.asarray(cloud.view_xy, dtype=np.float64)
    poses = [cloud.robot_pose] + ([map_from_odom] if map_from_odom is not None else [])
    for p in poses:
        c, s = np.cos(p.yaw_rad), np.sin(p.yaw_rad)
        xy = xy @ np.array([[c, s], [-s, c]]) + np.array([p.x_m, p.y_m])
    return shapely.Polygon(xy)


def structure_message(perceived: Perceived, *, header: Header) -> StructureMsg:
    """The wire message of a perceived structure (polygons without holes: their outlines)."""
    clusters = tuple(
        ClusterMsg(id=c.id, kind=c.kind, polygon=np.asarray(c.polygon.exterior.coords)[:-1])
        for c in perceived.clusters
    )
    d = perceived.diagnostics
    values = {"chosen_count": float(d.chosen_count), "flange_width_m": float(d.flange_width_m),
              "spacing_m": float(d.spacing_m), "cell_m": float(d.cell_m)}
    values |= {f"r.k{k}": float(v) for k, v in sorted(d.scores.items()) if np.isfinite(v)}
    values |= {f"time_s.{k}": float(v) for k, v in d.timings_s.items()}
    holes = [c.id for c in perceived.clusters if c.polygon.interiors]
    warnings = d.warnings + ((f"holes dropped from cluster polygons {holes}",) if holes else ())
    if not d.plane_level:
        warnings += ("the steel plane is not level at z = 0 in map: x, y are plane coordinates",)
    return StructureMsg(
        header=header,
        clusters=clusters,
        **StructureMsg.graph_fields(perceived.graph),
        diagnostics=StructureDiagnosticsMsg(
            n_points=d.n_points_steel, duration_s=d.timings_s.get("total", 0.0),
            values=values, warnings=warnings,
        ),
    )


def run(settings: PerceptionSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    config = settings.config()
    with runner.service(settings) as svc:
        rid = svc.robot_id
        clouds = svc.subscriber(keys.cloud(rid), PointCloudMsg)
        # latched: a restarted motion controller or driver fetches the steel it checks against
        out = svc.publisher(keys.structure(rid), StructureMsg, latch=True)
        # The cloud's pose is odometry: the localizer's newest T_map_odom puts the frame in
        # map, where the robot's pose and the plans live (none yet: map = odom).
        localization = Latest(svc, keys.localization(rid), LocalizationStatusMsg)
        svc.ready()

        def handle(cloud: PointCloudMsg) -> None:
            localization.poll()
            m = None if localization.value is None else localization.value.map_from_odom
            perceived = perceive(cloud.points, config, transform=cloud.map_from_camera(m),
                                 view=view_in_map(cloud, m))
            msg = structure_message(perceived,
                                    header=out.header("map", stamp_ns=cloud.header.stamp_ns))
            out.put(msg)
            svc.log.info("structure of cloud %d: %d clusters, %d edges, %.0f ms",
                         cloud.header.seq, len(msg.clusters), len(msg.edges),
                         1e3 * msg.diagnostics.duration_s)

        svc.serve(clouds, PointCloudMsg, handle)
