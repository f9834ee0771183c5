"""Reading back what the in-namespace tool (:mod:`_nstool`) records, as the file grows.

``record`` and ``watch-status`` write one JSON line per sample or per query;
:class:`Recording` re-reads such a file and waits on its rows; :func:`gone_after_s` and
:func:`listed_again` measure a ``watch-status`` recording around a kill.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import pytest
from _procs import NsProc

from bridgenav.services.launcher import wait_until


class Recording:
    """The JSON lines a ``record`` process writes, re-read as the file grows."""

    def __init__(self, path: Path, proc: NsProc | None = None) -> None:
        self.path = path
        self.proc = proc
        self._rows: list[dict[str, Any]] = []
        self._offset = 0
        self._partial = b""

    def rows(self, topic: str | None = None) -> list[dict[str, Any]]:
        """All rows so far (of ``topic`` when given), in receive order."""
        if self.path.exists():
            with self.path.open("rb") as f:
                f.seek(self._offset)
                chunk = f.read()
            self._offset += len(chunk)
            data = self._partial + chunk
            *lines, self._partial = data.split(b"\n")
            self._rows.extend(json.loads(line) for line in lines if line.strip())
        return [r for r in self._rows if topic is None or r["topic"] == topic]

    def wait_for(self, predicate: Callable[[dict[str, Any]], bool], topic: str,
                 timeout_s: float, *, after_ns: int = 0,
                 alive: Iterable[NsProc] = ()) -> dict[str, Any] | None:
        """The first row of ``topic`` received after ``after_ns`` satisfying ``predicate``.

        None at the deadline. Fails at once, with its log, when one of the ``alive``
        processes exits meanwhile (no point waiting for a mission whose robot died).
        """
        watched = list(alive)

        def find() -> dict[str, Any] | None:
            for p in watched:
                if not p.alive():
                    pytest.fail(f"{p.side}/{p.name} exited with {p.popen.returncode} while "
                                f"waiting on {topic}\n--- stderr ---\n{p.stderr()[-3000:]}")
            for r in self.rows(topic):
                if r["recv_ns"] > after_ns and predicate(r):
                    return r
            return None

        return wait_until(find, timeout_s, 0.02)


def gone_after_s(rows: list[dict[str, Any]], name: str, kill_ns: int) -> float | None:
    """Seconds from the kill to the end of the first query, started after it, without ``name``.

    None when every query after the kill still lists it. A later query listing it again
    would be a resurrection: asserted separately.
    """
    for r in rows:
        if r["t0_ns"] > kill_ns and r["services"] is not None and name not in r["services"]:
            return (r["recv_ns"] - kill_ns) / 1e9
    return None


def listed_again(rows: list[dict[str, Any]], name: str, gone_ns: int) -> bool:
    """True when a query started after ``gone_ns`` lists ``name`` again."""
    return any(r["t0_ns"] > gone_ns and name in (r["services"] or []) for r in rows)
