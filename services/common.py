"""What the six services share: the latest-value reader, message <-> library conversions.

Conversions only: the algorithms stay in ``bridgenav/``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any, Generic, TypeVar

import numpy as np
import shapely
import zenoh
from numpy.typing import NDArray

from bridgenav.config import Feet, Limits
from bridgenav.errors import BridgenavError, InvalidInputError
from bridgenav.msgs import CodecError, StructureMsg, decode
from bridgenav.msgs.models import _Message
from bridgenav.robot import RobotModel
from bridgenav.services.runner import Service

__all__ = [
    "Latest",
    "MissingInputError",
    "drain",
    "robot_model",
    "steel_of",
    "walk_xy",
]

M = TypeVar("M", bound=_Message)


class MissingInputError(BridgenavError):
    """An input a message needs did not arrive in time (its structure, a fresh pose)."""


def robot_model(feet: Feet, limits: Limits | None = None) -> RobotModel:
    """The library's :class:`RobotModel` from the settings groups."""
    lim = limits if limits is not None else Limits()
    return RobotModel(
        foot_spacing_m=feet.foot_spacing_m, foot_length_m=feet.foot_length_m,
        foot_width_m=feet.foot_width_m, max_speed_mps=lim.max_speed_mps,
        max_yaw_rate_radps=lim.max_yaw_rate_radps, max_accel_mps2=lim.max_accel_mps2,
        max_jerk_mps3=lim.max_jerk_mps3,
    )


def drain(svc: Service, subscriber: zenoh.Subscriber[Any], kind: type[M]) -> Iterator[M]:
    """Every message waiting on ``subscriber`` now, decoded, without blocking.

    Bytes that do not decode are reported as an error event and skipped.
    """
    key = str(subscriber.key_expr)
    while True:
        sample = subscriber.try_recv()
        if sample is None:
            return
        if sample.kind != zenoh.SampleKind.PUT:
            continue
        try:
            yield decode(sample.payload.to_bytes(), kind)
        except CodecError as err:
            svc.report(err, input_key=str(sample.key_expr) or key)


class Latest(Generic[M]):
    """The newest message of one kind on one key, read without blocking.

    The subscriber is a ``RingChannel(1)``: Zenoh keeps only the newest sample, so a slow
    reader never queues stale poses. :meth:`poll` decodes what arrived since the last call.
    """

    def __init__(self, svc: Service, key: str, kind: type[M]) -> None:
        self._svc = svc
        self.kind = kind
        self.key = key
        self._sub = svc.subscriber(key, kind, capacity=1)
        self.value: M | None = None
        self.received_s: float | None = None

    def poll(self) -> M | None:
        """The message received since the last call (also kept in :attr:`value`), or None."""
        newest = None
        for msg in drain(self._svc, self._sub, self.kind):
            newest = msg
        if newest is not None:
            self.value = newest
            self.received_s = time.monotonic()
        return newest

    def age_s(self) -> float:
        """Seconds since the newest message arrived (inf before the first)."""
        return np.inf if self.received_s is None else time.monotonic() - self.received_s


def steel_of(structure: StructureMsg) -> shapely.Geometry:
    """The perceived steel (``map``): the union of the structure's cluster polygons.

    Raises
    ------
    InvalidInputError
        The structure has no cluster, or a polygon is not valid.
    """
    if not structure.clusters:
        raise InvalidInputError("the structure has no clusters: no steel to stand on")
    polys = np.array([shapely.Polygon(c.polygon) for c in structure.clusters], dtype=object)
    bad = [c.id for c, ok in zip(structure.clusters, shapely.is_valid(polys), strict=True)
           if not ok]
    if bad:
        raise InvalidInputError(f"cluster polygons {bad} are not valid polygons")
    steel = shapely.union_all(polys)
    shapely.prepare(steel)
    return steel


def walk_xy(structure: StructureMsg, walk: tuple[int, ...]) -> NDArray[np.float64]:
    """(K, 2) positions of the route's vertex ids, from the structure it was planned on.

    Raises
    ------
    InvalidInputError
        A vertex id of the walk is not in the structure.
    """
    xy = {v.id: (v.x_m, v.y_m) for v in structure.vertices}
    missing = sorted({v for v in walk if v not in xy})
    if missing:
        raise InvalidInputError(f"route vertices {missing} are not in the structure")
    return np.array([xy[v] for v in walk], dtype=np.float64)
