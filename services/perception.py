"""The perception process: the newest cloud -> the structure in ``map``.

Subscribes ``sensor/cloud`` (a ring channel of one: a frame that arrives while the previous is
being perceived replaces any older one waiting), brings the points into ``map`` with the
pose and extrinsic carried in the message, calls :func:`bridgenav.pipeline.perceive` and
publishes ``perception/structure``, stamped with the cloud's capture time (so a consumer can
tell which frame a structure answers). A cloud that cannot be perceived (empty, no plane, no
bar) is a typed error on ``events/perception``; the process goes on.
"""

from __future__ import annotations

import numpy as np

from bridgenav.config import PerceptionSettings
from bridgenav.msgs import (
    ClusterMsg,
    Header,
    PointCloudMsg,
    StructureDiagnosticsMsg,
    StructureMsg,
    keys,
)
from bridgenav.pipeline import PerceptionConfig, perceive
from bridgenav.pipeline import Structure as Perceived
from bridgenav.services import runner

__all__ = ["run", "structure_message"]


def structure_message(perceived: Perceived, *, header: Header) -> StructureMsg:
    """The wire message of a perceived structure (polygons without holes: their outlines)."""
    clusters = tuple(
        ClusterMsg(id=c.id, kind=c.kind, polygon=np.asarray(c.polygon.exterior.coords)[:-1])
        for c in perceived.clusters
    )
    d = perceived.diagnostics
    values = {"chosen_count": float(d.chosen_count), "flange_width_m": float(d.flange_width_m)}
    values |= {f"r.k{k}": float(v) for k, v in sorted(d.scores.items()) if np.isfinite(v)}
    values |= {f"time_s.{k}": float(v) for k, v in d.timings_s.items()}
    holes = [c.id for c in perceived.clusters if c.polygon.interiors]
    warnings = (f"holes dropped from cluster polygons {holes}",) if holes else ()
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
    config = PerceptionConfig()
    with runner.service(settings) as svc:
        rid = svc.robot_id
        clouds = svc.subscriber(keys.cloud(rid), PointCloudMsg)
        out = svc.publisher(keys.structure(rid), StructureMsg)
        svc.ready()

        def handle(cloud: PointCloudMsg) -> None:
            perceived = perceive(cloud.points, config, transform=cloud.map_from_camera())
            msg = structure_message(perceived,
                                    header=out.header("map", stamp_ns=cloud.header.stamp_ns))
            out.put(msg)
            svc.log.info("structure of cloud %d: %d clusters, %d edges, %.0f ms",
                         cloud.header.seq, len(msg.clusters), len(msg.edges),
                         1e3 * msg.diagnostics.duration_s)

        svc.serve(clouds, PointCloudMsg, handle)
