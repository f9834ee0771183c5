"""What the services share: the latest-value reader, message <-> library conversions.

Conversions only: the algorithms stay in ``bridgenav/``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, Generic, TypeVar

import numpy as np
import shapely
import zenoh
from numpy.typing import NDArray

from bridgenav.errors import BridgenavError, InvalidInputError
from bridgenav.msgs import BaseMsg, CodecError, StructureMsg, decode
from bridgenav.services.runner import Service

__all__ = [
    "Latest",
    "MissingInputError",
    "Waiting",
    "drain",
    "steel_of",
    "walk_xy",
]

M = TypeVar("M", bound=BaseMsg)


class MissingInputError(BridgenavError):
    """An input a message needs did not arrive in time (its structure, a fresh pose)."""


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
            self.received_s = self._svc.clock.monotonic()
        return newest

    def age_s(self) -> float:
        """Seconds (of the service's clock) since the newest message arrived (inf before the
        first)."""
        return (np.inf if self.received_s is None
                else self._svc.clock.monotonic() - self.received_s)


class Waiting(Generic[M]):
    """Messages held until what each one needs has arrived, for at most ``wait_s`` each.

    The route planner holds goals until their structure arrives, the path planner routes
    until their structure and a fresh pose have: :meth:`add` what was received, then
    :meth:`serve` every poll. ``handle(msg)`` either answers the message (returns None; it
    is dropped) or says what it still lacks (a string); a message that has waited longer
    than ``wait_s`` is then a :class:`MissingInputError` saying so. Every call runs under
    :meth:`Service.guard`, so a typed error (that one, or one ``handle`` raises) is an
    error event on ``key`` and drops the message.
    """

    def __init__(self, svc: Service, key: str, wait_s: float) -> None:
        self._svc = svc
        self.key = key
        self.wait_s = wait_s
        self._held: list[tuple[M, float]] = []

    def __len__(self) -> int:
        return len(self._held)

    def add(self, msgs: Iterable[M]) -> None:
        """Hold ``msgs``, received now."""
        now = self._svc.clock.monotonic()
        self._held.extend((m, now) for m in msgs)

    def serve(self, handle: Callable[[M], str | None]) -> None:
        """Offer every held message to ``handle``, oldest first (see the class docstring)."""
        now = self._svc.clock.monotonic()
        still: list[tuple[M, float]] = []
        for msg, since in self._held:
            with self._svc.guard(self.key, msg):
                lacking = handle(msg)
                if lacking is None:
                    continue
                if now - since > self.wait_s:
                    raise MissingInputError(f"{lacking} within {self.wait_s:g} s")
                still.append((msg, since))
        self._held = still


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
