"""Footprint-safe paths along a route: rotate-translate motions, RRT-Connect and shortcuts.

The robot is a differential drive in mobile mode, so a path is a polyline of positions joined
by straight moves along the heading (forwards or in reverse) with turns in place at the
vertices. :func:`plan_path` plans one leg per pair of consecutive route waypoints, each from the
pose where the previous leg ended:

1. the straight move (the graph edge), with the best turn in place at the start. The leg may
   stop up to ``via_radius_m`` short of its waypoint when that is where the turn towards the
   next waypoint can be made (an L corner narrower than the 0.58 m body has no safe heading
   on its vertex at all); a free bar end, where the body would overhang, is approached to the
   nearest safe position;
2. if no straight move is safe, RRT-Connect in (x, y, yaw) whose edges are such
   rotate-translate(-rotate) motions, with samples biased to the leg's ends and to *turning
   spots* (positions where a turn in place through >= 100 degrees is safe, found by one
   vectorised PIBC call), and a slide along the heading where no turn is possible;
3. shortcut smoothing of the found polyline (vertex to vertex, then between random points
   along it, then vertex to vertex again).

A start on the steel but inside the margin (a tracking error, a corrected pose) is not
refused: the legs that start there may use the steel within :data:`WAY_BACK_M` of the feet
without the margin, to drive back inside it.

Every candidate path is checked by PIBC (:mod:`bridgenav.pibc`) along its whole motion, sampled
at <= 1 cm and <= 2 degrees, and the headings along a polyline are chosen by a small dynamic
programme (forwards or reverse per segment, clockwise or counter-clockwise per turn, least total
turning) so that a dead-end bar is left in reverse and a turn goes round the side that is on
steel. Where two trees meet, the same programme decides whether their branches join safely.

Why RRT-Connect rather than RRT*: legs are short and mostly straight, so what matters is
finding a feasible turn quickly and then straightening it; two trees growing from both ends
with greedy connection find the narrow turning spots at junctions in milliseconds, and
shortcutting brings the length to the optimum on the bars, where RRT* would spend about a
second per leg converging (PAPER-NOTES.md) for the same result. The search also finds
multi-point turns (several small turns with short moves between them): on a 0.40 m L corner,
narrower than the 0.50 m a single turn in place needs, it still finds a way round.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError, NoPathError, TurnImpossibleError
from bridgenav.pibc import (
    MAX_STEP_M,
    MAX_STEP_RAD,
    SteelRegion,
    all_safe,
    as_steel_region,
    merged_steel,
    motion_safe,
    poses_safe,
    prepare_steel,
)
from bridgenav.robot import RobotModel, as_poses

__all__ = ["Leg", "PartialPath", "Path", "PlannerOptions", "path_length_m", "plan_leg", "plan_path"]

LegMethod = Literal["none", "straight", "rrt-connect"]
_TWO_PI = 2.0 * math.pi
_FREE = math.nan  # heading of a goal-tree root: any heading will do on arrival
_TURN_COST_M_PER_RAD = 0.3
_GOAL_SLACK_M = 0.02


@dataclass(frozen=True, slots=True)
class PlannerOptions:
    """How :func:`plan_path` searches: one frozen set, shared by ``bridgenav plan`` and the
    ``path_planner`` service (whose settings take their defaults from here), so the CLI and
    the stack plan the same path for the same input.

    Attributes
    ----------
    margin_m : float
        Every foot corner keeps this distance from the steel's edge, for perception and
        tracking errors (m, >= 0; raw steel polygons are shrunk by it).
    time_budget_s : float
        Wall-time budget per leg for the search (s, > 0; the smoother gets what is left,
        at least 0.2 s).
    max_iterations : int
        Upper bound on RRT-Connect iterations per leg (>= 1), so results repeat for a seed
        whenever this bound, not the clock, ends a search.
    step_m : float
        Longest RRT-Connect extension (m, > 0).
    shortcut_rounds : int
        Random-point shortcut attempts per searched leg (>= 0).
    goal_tolerance_m : float
        When no heading is safe on a waypoint (a free bar end: the body overhangs), the leg
        stops at the nearest safe position within this distance (m, > 0).
    via_radius_m : float
        A leg may stop up to this far from its waypoint when that lets it arrive straight
        and turn towards the next waypoint in place (an L corner narrower than the body,
        where no turn is safe on the vertex itself). Keep it under the inspection tolerance
        (0.1 m); >= 0.

    Raises
    ------
    InvalidInputError
        A value out of the ranges above.
    """

    margin_m: float = 0.02
    time_budget_s: float = 2.0
    max_iterations: int = 20_000
    step_m: float = 0.3
    shortcut_rounds: int = 60
    goal_tolerance_m: float = 0.35
    via_radius_m: float = 0.09

    def __post_init__(self) -> None:
        for label in ("time_budget_s", "step_m", "goal_tolerance_m"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"{label} = {value!r}; expected a finite value > 0")
        for label in ("margin_m", "via_radius_m"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInputError(f"{label} = {value!r}; expected a finite value >= 0")
        if self.max_iterations < 1 or self.shortcut_rounds < 0:
            raise InvalidInputError(
                f"max_iterations = {self.max_iterations}, shortcut_rounds = "
                f"{self.shortcut_rounds}; expected >= 1 and >= 0"
            )


@dataclass(frozen=True, slots=True)
class Leg:
    """One leg of a :class:`Path`.

    Attributes
    ----------
    index : leg number, in order (see :func:`plan_path` for which waypoints a leg joins).
    waypoint_xy : (2,) the route vertex this leg goes to (``map``, metres).
    goal_xy : (2,) where the reference point stops: the waypoint; or up to ``via_radius_m``
        from it where that lets the robot arrive straight and turn towards the next waypoint;
        or, when no heading is safe on the waypoint itself (a free bar end), the nearest safe
        position, 2 cm further in.
    poses : (P, 3) the leg's rotate-translate poses, first = the leg's start pose.
    first_pose : index of ``poses[0]`` in :attr:`Path.poses`.
    length_m : travelled (x, y) length.
    turning_rad : total |yaw| turned in place.
    method : ``"none"`` (already there), ``"straight"`` or ``"rrt-connect"``.
    iterations : RRT-Connect iterations (0 for a straight leg).
    planning_time_s : wall time spent on the leg.
    """

    index: int
    waypoint_xy: NDArray[np.float64]
    goal_xy: NDArray[np.float64]
    poses: NDArray[np.float64]
    first_pose: int
    length_m: float
    turning_rad: float
    method: LegMethod
    iterations: int
    planning_time_s: float

    def __post_init__(self) -> None:
        for a in (self.waypoint_xy, self.goal_xy, self.poses):
            a.flags.writeable = False

    @property
    def goal_offset_m(self) -> float:
        """Distance between the waypoint and where the leg stops."""
        return float(np.hypot(*(self.goal_xy - self.waypoint_xy)))


@dataclass(frozen=True, slots=True)
class Path:
    """A footprint-safe rotate-translate path along a route.

    Attributes
    ----------
    poses : (M, 3) float64 ``[x_m, y_m, yaw_rad]`` in ``map``, read-only. Consecutive poses
        differ either in yaw only (a turn in place) or in position only, moving along the
        heading (forwards or reverse). Yaw is unwrapped: its differences are the turns made.
    legs : one :class:`Leg` per pair of consecutive waypoints.
    length_m : travelled (x, y) length of the whole path.
    turning_rad : total |yaw| turned in place.
    margin_m : the safety margin the path was planned with.
    """

    poses: NDArray[np.float64]
    legs: tuple[Leg, ...]
    length_m: float
    turning_rad: float
    margin_m: float

    def __post_init__(self) -> None:
        self.poses.flags.writeable = False


def path_length_m(poses: ArrayLike) -> float:
    """Travelled (x, y) length of a pose sequence.

    >>> path_length_m([[0, 0, 0], [3, 4, 0], [3, 4, 1]])
    5.0
    """
    p = as_poses(poses)
    return float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum()) if len(p) > 1 else 0.0


# --------------------------------------------------------------------------- motion checks


class _Checker:
    """PIBC checks of single rotate and translate motions, memoised (the smoother and the
    heading programme ask for the same motions again and again)."""

    def __init__(self, region: SteelRegion, robot: RobotModel) -> None:
        self.region = region
        self.robot = robot
        self.offsets = robot.corner_offsets
        self._memo: dict[tuple[float, ...], bool] = {}
        self.n_poses = 0

    def _safe(self, x: NDArray[np.float64], y: NDArray[np.float64],
              yaw: NDArray[np.float64]) -> bool:
        self.n_poses += len(x)
        return all_safe(self.region, self.offsets, x, y, yaw)

    def pose_ok(self, xy: NDArray[np.float64], h: float) -> bool:
        return self._safe(np.array([xy[0]]), np.array([xy[1]]), np.array([h]))

    def rotation_ok(self, xy: NDArray[np.float64], h_from: float, h_to: float) -> bool:
        """Turn in place at ``xy`` from ``h_from`` through to ``h_to`` (unwrapped)."""
        delta = h_to - h_from
        if abs(delta) < 1e-12:
            return True
        base = h_from % _TWO_PI
        key = (0.0, float(xy[0]), float(xy[1]), base, delta)
        hit = self._memo.get(key)
        if hit is None:
            n = max(1, math.ceil(abs(delta) / MAX_STEP_RAD))
            yaw = base + np.linspace(0.0, delta, n + 1)
            hit = self._safe(np.full(n + 1, xy[0]), np.full(n + 1, xy[1]), yaw)
            self._memo[key] = hit
        return hit

    def translation_ok(self, a: NDArray[np.float64], b: NDArray[np.float64], h: float) -> bool:
        """Straight move from ``a`` to ``b`` holding heading ``h``."""
        key = (1.0, float(a[0]), float(a[1]), float(b[0]), float(b[1]), h % _TWO_PI)
        hit = self._memo.get(key)
        if hit is None:
            # the far end first: most failed moves fail there, at the cost of one pose
            hit = self._safe(np.array([b[0]]), np.array([b[1]]), np.array([h]))
            if hit:
                n = max(1, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / MAX_STEP_M))
                f = np.linspace(0.0, 1.0, n + 1)
                hit = self._safe(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]),
                                 np.full(n + 1, h))
            self._memo[key] = hit
        return hit

    def turn(self, xy: NDArray[np.float64], h_from: float, target: float) -> float | None:
        """The smallest feasible turn (unwrapped delta) at ``xy`` from ``h_from`` to a heading
        congruent to ``target``; None when neither way round is safe."""
        d = (target - h_from + math.pi) % _TWO_PI - math.pi
        options = [d] if abs(d) < 1e-12 else [d, d - math.copysign(_TWO_PI, d)]
        for delta in options:
            if self.rotation_ok(xy, h_from, h_from + delta):
                return delta
        return None


# ------------------------------------------------------------------- headings of a polyline


def _assign_headings(
    chk: _Checker, pts: NDArray[np.float64], h0: float
) -> tuple[NDArray[np.float64], float] | None:
    """Choose forwards/reverse per segment and the turn direction per vertex (least total
    turning, forwards on ties) so the whole rotate-translate motion is safe.

    Returns the (P, 3) poses and the total turning, or None when no assignment is safe.
    O(segments) motion checks (4 per segment at most).
    """
    n = len(pts) - 1
    if n == 0:
        return np.array([[pts[0, 0], pts[0, 1], h0]]), 0.0
    d = np.diff(pts, axis=0)
    dirs = np.arctan2(d[:, 1], d[:, 0])
    # states[s] = (cost, unwrapped heading, back-pointer chain)
    states: list[tuple[float, float, tuple[float, ...]] | None] = [(0.0, h0, ())]
    for k in range(n):
        nxt: list[tuple[float, float, tuple[float, ...]] | None] = [None, None]
        for s in (0, 1):
            target = dirs[k] + s * math.pi
            if not chk.translation_ok(pts[k], pts[k + 1], target):
                continue
            for prev in states:
                if prev is None:
                    continue
                cost, hp, chain = prev
                delta = chk.turn(pts[k], hp, target)
                if delta is None:
                    continue
                c = cost + abs(delta) + 1e-6 * s
                if nxt[s] is None or c < nxt[s][0]:  # type: ignore[index]
                    nxt[s] = (c, hp + delta, (*chain, hp + delta))
        if nxt[0] is None and nxt[1] is None:
            return None
        states = nxt
    best = min((st for st in states if st is not None), key=lambda st: st[0])
    headings = best[2]
    out = [(pts[0, 0], pts[0, 1], h0)]
    for k, h in enumerate(headings):
        if abs(h - out[-1][2]) > 1e-12:
            out.append((pts[k, 0], pts[k, 1], h))
        out.append((pts[k + 1, 0], pts[k + 1, 1], h))
    return np.array(out), float(sum(abs(b[2] - a[2]) for a, b in itertools.pairwise(out)))


def _polyline_length(pts: NDArray[np.float64]) -> float:
    return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0


# ---------------------------------------------------------------------------- RRT-Connect


class _Tree:
    def __init__(self, xy: NDArray[np.float64], h: float) -> None:
        self.xy = np.empty((256, 2))
        self.h = np.empty(256)
        self.parent = np.empty(256, dtype=np.intp)
        self.n = 0
        self.add(xy, h, -1)

    def add(self, xy: NDArray[np.float64], h: float, parent: int) -> int:
        if self.n == len(self.h):
            self.xy = np.vstack([self.xy, np.empty_like(self.xy)])
            self.h = np.concatenate([self.h, np.empty_like(self.h)])
            self.parent = np.concatenate([self.parent, np.empty_like(self.parent)])
        self.xy[self.n], self.h[self.n], self.parent[self.n] = xy, h, parent
        self.n += 1
        return self.n - 1

    def nearest(self, q: NDArray[np.float64], k: int) -> NDArray[np.intp]:
        """Up to ``k`` node indices, best first, by distance plus 0.3 m per radian of the
        turn needed to face ``q`` (a free heading needs none)."""
        d = q - self.xy[: self.n]
        dist = np.hypot(d[:, 0], d[:, 1])
        face = np.arctan2(d[:, 1], d[:, 0]) - self.h[: self.n]
        turn = np.abs((face + np.pi / 2) % np.pi - np.pi / 2)  # forwards or reverse
        turn = np.where(dist > 1e-9, np.nan_to_num(turn, nan=0.0), 0.0)
        cost = dist + _TURN_COST_M_PER_RAD * turn
        if self.n <= k:
            return np.argsort(cost)
        idx = np.argpartition(cost, k)[:k]
        return idx[np.argsort(cost[idx])]

    def branch(self, i: int) -> list[int]:
        """Node indices from the root to ``i``."""
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parent[i])
        return out[::-1]


_TRAPPED, _ADVANCED, _REACHED = 0, 1, 2


def _extend(
    chk: _Checker, tree: _Tree, q: NDArray[np.float64], step_m: float, *, tries: int = 3
) -> tuple[int, int]:
    """One rotate-translate-rotate step of at most ``step_m`` towards the pose ``q`` from the
    nearest node, nearness counting the turn needed to face ``q`` (forwards or reverse) at
    0.3 m per radian; when that node is trapped the next nearest are tried. The new node takes
    the heading of ``q`` when the turn to it is safe, else the heading it travelled with."""
    qxy = q[:2]
    for i in tree.nearest(qxy, tries):
        p = tree.xy[i]
        d = qxy - p
        dist = math.hypot(d[0], d[1])
        if dist < 1e-9:
            return _REACHED, i
        status = _REACHED
        target_xy = qxy
        if dist > step_m + 1e-9:
            target_xy = p + d * (step_m / dist)
            status = _ADVANCED
        a = math.atan2(d[1], d[0])
        hp = float(tree.h[i])
        cands = []
        for target in (a, a + math.pi):
            r = 0.0 if math.isnan(hp) else abs((target - hp + math.pi) % _TWO_PI - math.pi)
            cands.append((r, target))
        for _, target in sorted(cands):
            if not chk.translation_ok(p, target_xy, target):
                continue
            if math.isnan(hp):
                h_new = target
            else:
                delta = chk.turn(p, hp, target)
                if delta is None:
                    continue
                h_new = hp + delta
            if not math.isnan(q[2]):
                delta = chk.turn(target_xy, h_new, float(q[2]))
                if delta is not None:
                    h_new += delta
            return status, tree.add(target_xy, h_new, i)
        if tries > 1 and not math.isnan(hp):
            # No turn is safe here (a foot flush with an edge): slide along the heading to
            # the point nearest q instead, where a turn may be possible.
            u = np.array([math.cos(hp), math.sin(hp)])
            along = float(np.clip(d @ u, -step_m, step_m))
            if abs(along) > 0.01:
                b = p + along * u
                if chk.translation_ok(p, b, hp):
                    return _ADVANCED, tree.add(b, hp, i)
    return _TRAPPED, -1


def _connect(
    chk: _Checker, tree: _Tree, q: NDArray[np.float64], step_m: float, *, deadline: float
) -> tuple[int, int]:
    # Greedy, one node at a time. "Nearest" charges for turning, so successive steps may
    # start from different nodes and need not close in on q: bound the chain by the
    # straight-line step count (with slack) and by the leg's deadline.
    d = tree.xy[: tree.n] - q[:2]
    max_steps = 2 * math.ceil(float(np.hypot(d[:, 0], d[:, 1]).min()) / step_m) + 4
    status, i = _TRAPPED, -1
    for _ in range(max_steps):
        status, i = _extend(chk, tree, q, step_m, tries=1)
        if status != _ADVANCED or time.perf_counter() > deadline:
            return status, i
    return status, i


def _rrt_connect(
    chk: _Checker,
    start_xy: NDArray[np.float64],
    h0: float,
    goal_xy: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    deadline: float,
    max_iterations: int,
    step_m: float,
    bounds: tuple[float, float, float, float],
) -> tuple[NDArray[np.float64] | None, int, NDArray[np.float64] | None]:
    """RRT-Connect over positions; returns the polyline from start to goal (or None), the
    number of iterations used, and when it failed, the start tree's branch to its node
    nearest the goal (else None)."""
    ta, tb = _Tree(start_xy, h0), _Tree(goal_xy, _FREE)
    a_is_start = True
    minx, miny, maxx, maxy = bounds
    centres = np.vstack([start_xy, goal_xy])
    spots = _turn_spots(chk, centres)
    batch: list[NDArray[np.float64]] = []
    for it in range(1, max_iterations + 1):
        if time.perf_counter() > deadline:
            return None, it - 1, _nearest_branch(ta if a_is_start else tb, goal_xy)
        if not batch:
            batch = list(_samples(chk.region, rng, bounds=(minx, miny, maxx, maxy),
                                  centres=centres, spots=spots, robot=chk.robot))
            if not batch:  # no safe pose drawn (very narrow steel): try again
                continue
        q = batch.pop()
        status, ia = _extend(chk, ta, q, step_m)
        if status != _TRAPPED:
            qa = np.array([ta.xy[ia, 0], ta.xy[ia, 1], ta.h[ia]])
            status_b, ib = _connect(chk, tb, qa, step_m, deadline=deadline)
            if status_b == _REACHED:
                start_tree, goal_tree = (ta, tb) if a_is_start else (tb, ta)
                i_s, i_g = (ia, ib) if a_is_start else (ib, ia)
                s_branch = start_tree.branch(i_s)
                g_branch = goal_tree.branch(i_g)[::-1][1:]
                pts = np.vstack([start_tree.xy[s_branch], goal_tree.xy[g_branch]])
                # The trees fixed one heading per node; the heading programme may still find
                # a safe assignment (other turn directions, reverse instead of forwards)
                # where the stored headings meet badly.
                if _assign_headings(chk, pts, h0) is not None:
                    return pts, it, None
        ta, tb = tb, ta
        a_is_start = not a_is_start
    return None, max_iterations, _nearest_branch(ta if a_is_start else tb, goal_xy)


def _nearest_branch(tree: _Tree, goal_xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """The positions from ``tree``'s root to its node nearest ``goal_xy``. O(nodes)."""
    i = int(np.argmin(np.hypot(*(tree.xy[:tree.n] - goal_xy).T)))
    return tree.xy[tree.branch(i)]


def _turn_spots(
    chk: _Checker, centres: NDArray[np.float64], *, radius_m: float = 0.45,
    spacing_m: float = 0.02, min_arc_rad: float = math.radians(100.0),
) -> NDArray[np.float64]:
    """Positions near ``centres`` where the robot can turn in place through at least
    ``min_arc_rad`` (the narrow places an RRT rarely samples by chance: an L corner narrower
    than the body has them only in a few square centimetres). One vectorised PIBC call over a
    grid of positions x 72 headings."""
    g = np.arange(-radius_m, radius_m + 1e-9, spacing_m)
    grid = (centres[:, None, None, :] + np.stack(np.meshgrid(g, g), axis=-1)[None]).reshape(-1, 2)
    grid = grid[chk.region.points_on_steel(grid)]
    if len(grid) == 0:
        return grid
    n_h = 72
    yaw = np.linspace(0.0, _TWO_PI, n_h, endpoint=False)
    safe = poses_safe(
        chk.region,
        np.column_stack([np.repeat(grid, n_h, axis=0), np.tile(yaw, len(grid))]),
        chk.robot,
    ).reshape(len(grid), n_h)
    # longest run of safe headings, circularly: scan the table laid twice end to end
    run = np.zeros(len(grid), dtype=np.intp)
    best = np.zeros(len(grid), dtype=np.intp)
    for col in np.concatenate([safe, safe], axis=1).T:
        run = np.where(col, run + 1, 0)
        best = np.maximum(best, run)
    arc = np.minimum(best, n_h) * (_TWO_PI / n_h)
    return grid[arc >= min_arc_rad]


def _samples(
    region: SteelRegion,
    rng: np.random.Generator,
    *,
    bounds: tuple[float, float, float, float],
    centres: NDArray[np.float64],
    spots: NDArray[np.float64],
    robot: RobotModel,
    n: int = 256,
) -> NDArray[np.float64]:
    """A batch of (N, 3) sample poses, each safe: positions half uniform over the leg's box, a
    quarter around the leg's ends and a quarter on turning spots (jittered by 1 cm)."""
    minx, miny, maxx, maxy = bounds
    n_uni, n_near = n // 2, n // 4
    n_spot = n - n_uni - n_near if len(spots) else 0
    n_near = n - n_uni - n_spot
    uni = rng.uniform((minx, miny), (maxx, maxy), size=(n_uni, 2))
    near = centres[rng.integers(len(centres), size=n_near)] + rng.normal(
        0.0, 0.15, size=(n_near, 2)
    )
    parts = [uni, near]
    if n_spot:
        parts.append(spots[rng.integers(len(spots), size=n_spot)]
                     + rng.normal(0.0, 0.01, size=(n_spot, 2)))
    q = np.vstack(parts)
    q = q[rng.permutation(len(q))]
    q = q[region.points_on_steel(q)]
    # a heading for each: the first safe one of a few random draws (positions with none
    # found are dropped: no pose there)
    k = 6
    yaw = rng.uniform(0.0, _TWO_PI, size=(len(q), k))
    poses = np.column_stack([np.repeat(q, k, axis=0), yaw.ravel()])
    safe = poses_safe(region, poses, robot).reshape(len(q), k)
    has = safe.any(axis=1)
    return np.column_stack([q[has], yaw[has, np.argmax(safe[has], axis=1)]])


# ------------------------------------------------------------------------------ smoothing


def _greedy_shortcut(pts: NDArray[np.float64], feasible, deadline: float) -> NDArray[np.float64]:
    """From each vertex in turn, jump to the farthest later vertex that keeps the polyline
    feasible."""
    i = 0
    while i < len(pts) - 2 and time.perf_counter() < deadline:
        for j in range(len(pts) - 1, i + 1, -1):
            cand = np.vstack([pts[: i + 1], pts[j:]])
            if feasible(cand):
                pts = cand
                break
        i += 1
    return pts


def _shortcut(
    chk: _Checker,
    pts: NDArray[np.float64],
    h0: float,
    rng: np.random.Generator,
    *,
    rounds: int,
    deadline: float,
) -> NDArray[np.float64]:
    """Shorten a feasible polyline: greedy vertex-to-vertex shortcuts, then shortcuts between
    random points along it, each accepted only when the heading programme still finds a safe
    assignment."""

    def feasible(p: NDArray[np.float64]) -> bool:
        return _assign_headings(chk, p, h0) is not None

    pts = _greedy_shortcut(pts, feasible, deadline)
    for _ in range(rounds):
        if time.perf_counter() > deadline or len(pts) < 3:
            break
        seg = np.hypot(*np.diff(pts, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        u, v = np.sort(rng.uniform(0.0, cum[-1], size=2))
        ku = int(np.searchsorted(cum, u, side="right")) - 1
        kv = int(np.searchsorted(cum, v, side="right")) - 1
        if kv <= ku or kv >= len(seg):
            continue
        pu = pts[ku] + (u - cum[ku]) / seg[ku] * (pts[ku + 1] - pts[ku])
        pv = pts[kv] + (v - cum[kv]) / seg[kv] * (pts[kv + 1] - pts[kv])
        cand = np.vstack([pts[: ku + 1], pu, pv, pts[kv + 1 :]])
        if _polyline_length(cand) < _polyline_length(pts) - 1e-6 and feasible(cand):
            pts = cand
    # the random shortcuts leave points on straight runs: drop those that are not needed
    pts = _greedy_shortcut(pts, feasible, deadline)
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
    return pts[keep]


# ---------------------------------------------------------------------------------- goals


def _goal_position(
    chk: _Checker,
    waypoint: NDArray[np.float64],
    towards: Sequence[NDArray[np.float64]],
    tolerance_m: float,
) -> NDArray[np.float64] | None:
    """The waypoint when some heading is safe on it; otherwise the nearest position with a
    safe heading: first along the line back to each of ``towards`` in turn (heading along the
    line: the free end of a bar, approached along the bar from its other vertex; then 2 cm
    further, so that arrivals a few degrees off the line are safe too); failing
    that, on rings of growing radius (1 cm apart, headings every 5 degrees)."""
    headings = np.linspace(0.0, _TWO_PI, 72, endpoint=False)

    def any_safe(xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        m = len(xy)
        poses = np.column_stack(
            [np.repeat(xy, len(headings), axis=0), np.tile(headings, m)]
        )
        return poses_safe(chk.region, poses, chk.robot).reshape(m, len(headings)).any(axis=1)

    if any_safe(waypoint[None])[0]:
        return waypoint
    for target in towards:
        back = target - waypoint
        dist = math.hypot(back[0], back[1])
        if dist < 1e-9:
            continue
        r = np.arange(0.005, min(tolerance_m, dist) + 1e-12, 0.005)
        xy = waypoint + r[:, None] * (back / dist)
        a = math.atan2(back[1], back[0])
        poses = np.column_stack([np.repeat(xy, 2, axis=0), np.tile([a, a + math.pi], len(r))])
        ok = np.flatnonzero(poses_safe(chk.region, poses, chk.robot).reshape(-1, 2).any(axis=1))
        if ok.size:
            # back off a little more, so that arrivals a few degrees off the line are safe
            # too (the first safe point has a foot exactly on the edge)
            r_safe = min(r[ok[0]] + _GOAL_SLACK_M, dist)
            return waypoint + r_safe * (back / dist)
    for radius in np.arange(0.01, tolerance_m + 1e-9, 0.01):
        n = max(8, math.ceil(_TWO_PI * radius / 0.01))
        ang = np.linspace(0.0, _TWO_PI, n, endpoint=False)
        ring = waypoint + radius * np.column_stack([np.cos(ang), np.sin(ang)])
        on = ring[chk.region.points_on_steel(ring)]
        if len(on):
            ok = any_safe(on)
            if ok.any():
                return on[np.flatnonzero(ok)[0]]
    return None


# ---------------------------------------------------------------------------------- public


def _leg_name(index: int, a: NDArray[np.float64], b: NDArray[np.float64]) -> str:
    return (
        f"leg {index} (waypoint {index} -> {index + 1}: ({a[0]:.3f}, {a[1]:.3f}) -> "
        f"({b[0]:.3f}, {b[1]:.3f}))"
    )


@dataclass(frozen=True, slots=True)
class PartialPath:
    """How far a plan that failed got (:attr:`bridgenav.errors.NoPathError.partial`).

    Attributes
    ----------
    planned : (K, 3) the poses from the start through the legs planned before the failed one.
    reached : (K', 3) ``planned`` and then the failed leg's safe poses to the one its search
        reached nearest its waypoint (``planned`` itself when it reached nothing).
    waypoint_xy : (2,) the failed leg's waypoint.
    """

    planned: NDArray[np.float64]
    reached: NDArray[np.float64]
    waypoint_xy: NDArray[np.float64]


def plan_leg(
    region: SteelRegion,
    start_pose: ArrayLike,
    waypoint_xy: ArrayLike,
    *,
    next_xy: ArrayLike | None = None,
    robot: RobotModel | None = None,
    index: int = 0,
    previous_xy: ArrayLike | None = None,
    seed: int | np.random.Generator = 0,
    options: PlannerOptions | None = None,
) -> Leg:
    """Plan one leg: from ``start_pose`` to ``waypoint_xy`` through safe poses only.

    See :func:`plan_path` for the parameters (``region`` is already prepared, so
    ``options.margin_m`` is not applied again); ``next_xy`` is the waypoint after this one
    (the leg then stops where the turn towards it can be made), ``previous_xy`` the route
    vertex the leg starts from (for the error message; defaults to the start position) and
    ``index`` the leg number. Returns the :class:`Leg` (``first_pose`` = 0).
    """
    t0 = time.perf_counter()
    robot = RobotModel() if robot is None else robot
    opt = PlannerOptions() if options is None else options
    rng = np.random.default_rng(seed)
    start = as_poses(start_pose, name="start_pose")[0]
    wp = np.asarray(waypoint_xy, dtype=np.float64).reshape(2)
    nxt = None if next_xy is None else np.asarray(next_xy, dtype=np.float64).reshape(2)
    prev = start[:2] if previous_xy is None else np.asarray(previous_xy, float).reshape(2)
    name = _leg_name(index, prev, wp)
    chk = _Checker(region, robot)
    h0 = float(start[2])
    if not chk.pose_ok(start[:2], h0):
        raise NoPathError(f"{name}: the start pose ({start[0]:.3f}, {start[1]:.3f}, "
                          f"{start[2]:.3f}) does not have both feet on steel")
    deadline = t0 + opt.time_budget_s
    via = _straight_via(chk, start, wp, nxt, opt.via_radius_m)
    if via is not None:
        goal, poses = via
        method: LegMethod = "straight" if len(poses) > 1 else "none"
        return _leg(index, wp, goal, poses, method, 0, t0)
    towards = [q for q in (None if previous_xy is None else prev, nxt) if q is not None]
    goal = _goal_position(chk, wp, [*towards, start[:2]], opt.goal_tolerance_m)
    if goal is None:
        raise NoPathError(
            f"{name}: no pose within {opt.goal_tolerance_m} m of the waypoint has both feet on "
            "steel (is the bar narrower than a foot?)",
            partial=PartialPath(start[None], _straight_towards(chk, start, wp), wp),
        )
    if math.hypot(*(goal - start[:2])) < 1e-9:
        return _leg(index, wp, goal, start[None], "none", 0, t0)
    fit = _assign_headings(chk, np.vstack([start[:2], goal]), h0)
    if fit is not None:
        return _leg(index, wp, goal, fit[0], "straight", 0, t0)
    margin = max(1.0, 0.5 * math.hypot(*(goal - start[:2])))
    minx, miny, maxx, maxy = region.geometry.bounds
    lo = np.maximum(np.minimum(start[:2], goal) - margin, (minx, miny))
    hi = np.minimum(np.maximum(start[:2], goal) + margin, (maxx, maxy))
    pts, iterations, nearest = _rrt_connect(
        chk, start[:2], h0, goal, rng, deadline=deadline, max_iterations=opt.max_iterations,
        step_m=opt.step_m, bounds=(lo[0], lo[1], hi[0], hi[1]),
    )
    if pts is None:
        fit = _assign_headings(chk, nearest, h0) if nearest is not None and len(nearest) > 1 \
            else None
        reached = start[None] if fit is None else fit[0]
        _raise_infeasible(region, robot, start, goal, name, iterations, time.perf_counter() - t0,
                          PartialPath(start[None], reached, wp))
    smooth_deadline = time.perf_counter() + max(0.2, deadline - time.perf_counter())
    pts = _shortcut(chk, pts, h0, rng, rounds=opt.shortcut_rounds, deadline=smooth_deadline)
    fit = _assign_headings(chk, pts, h0)
    if fit is None:  # pragma: no cover - the smoother only accepts feasible polylines
        raise NoPathError(f"{name}: internal error, smoothed path lost feasibility")
    return _leg(index, wp, goal, fit[0], "rrt-connect", iterations, t0)


#: How far around its feet a robot standing inside the margin may use the steel without it
#: (m): enough to turn and drive back inside.
WAY_BACK_M = 0.15
#: A boxed-in start cannot move this far, and a leg starts where it stands within it (m).
_BOXED_IN_M = 0.02


def _with_way_back(region: SteelRegion, steel: shapely.Geometry, start: NDArray[np.float64],
                   robot: RobotModel) -> SteelRegion:
    """``region`` plus the raw ``steel`` within :data:`WAY_BACK_M` of the feet at ``start``,
    when the start is on the raw steel: a robot that tracking or a corrected pose left inside
    the margin (on steel, closer than the margin to an edge), or boxed in by it, drives out,
    where refusing every path from there would strand it. ``region`` itself otherwise."""
    feet = robot.footprint(start)
    near = shapely.intersection(merged_steel(steel), feet.buffer(WAY_BACK_M))
    if not shapely.covers(near, feet):
        return region
    return prepare_steel(shapely.union(region.geometry, near))


def _boxed_in(region: SteelRegion, start: NDArray[np.float64], margin_m: float,
              robot: RobotModel) -> bool:
    """Whether a start that keeps the margin is boxed in by it: no move of
    :data:`_BOXED_IN_M` forwards or back and no turn of 10 degrees either way keeps it (as
    where a newer map drew an edge closer: a truss mission stood stranded in a junction,
    every leg from there failing, its feet 4 cm inside the map's steel). Such a start drives
    out on the steel near its feet, as one inside the margin does. O(1) motion checks."""
    if margin_m <= 0:
        return False
    c, s = math.cos(start[2]), math.sin(start[2])
    moves = (np.array([c, s, 0.0]) * _BOXED_IN_M, np.array([0.0, 0.0, math.radians(10.0)]))
    return not any(motion_safe(region, [start, start + sign * move], robot)
                   for move in moves for sign in (1.0, -1.0))


def _straight_towards(chk: _Checker, start: NDArray[np.float64], wp: NDArray[np.float64],
                      *, tol_m: float = 0.01) -> NDArray[np.float64]:
    """The poses of the longest safe straight move from ``start`` towards ``wp`` (a turn in
    place to face it, forwards or reverse, then the move): how far a leg whose waypoint has
    no safe pose gets. Bisection to ``tol_m``: O(log(L / tol) x L / 1 cm) PIBC poses."""
    h0 = float(start[2])
    length = math.hypot(*(wp - start[:2]))
    best = start[None]
    if length < 1e-9:
        return best
    lo, hi = 0.0, length
    while hi - lo > tol_m:
        mid = (lo + hi) / 2
        fit = _assign_headings(chk, np.vstack([start[:2], start[:2] + (wp - start[:2])
                                               * (mid / length)]), h0)
        if fit is None:
            hi = mid
        else:
            lo, best = mid, fit[0]
    return best


def _straight_via(
    chk: _Checker,
    start: NDArray[np.float64],
    wp: NDArray[np.float64],
    nxt: NDArray[np.float64] | None,
    radius_m: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The position nearest ``wp`` (``wp`` itself first, then a 1 cm grid out to
    ``radius_m``) that a straight move from ``start`` reaches and, when there is a next
    waypoint, where the turn towards it and the first 0.25 m towards it are safe; with the
    leg's poses. None when there is no such position."""
    offsets = np.mgrid[-radius_m:radius_m + 1e-9:0.01, -radius_m:radius_m + 1e-9:0.01]
    offsets = offsets.reshape(2, -1).T
    dist = np.hypot(offsets[:, 0], offsets[:, 1])
    keep = (dist <= radius_m + 1e-12) & (dist > 1e-9)
    order = np.argsort(dist[keep], kind="stable")
    cands = np.vstack([wp, wp + offsets[keep][order]])
    cands = cands[chk.region.points_on_steel(cands)]
    # one vectorised PIBC call keeps only candidates where the robot can stand after driving
    # straight there (forwards or reverse); a free end's candidates all go here at once
    d = cands - start[:2]
    a = np.arctan2(d[:, 1], d[:, 0])
    arrive = np.column_stack([np.repeat(cands, 2, axis=0), np.column_stack([a, a + np.pi]).ravel()])
    standing = poses_safe(chk.region, arrive, chk.robot).reshape(-1, 2).any(axis=1)
    standing |= np.hypot(d[:, 0], d[:, 1]) < 1e-9
    cands = cands[standing]
    h0 = float(start[2])
    for p in cands:
        pts = [start[:2], p]
        if math.hypot(*(p - start[:2])) < 1e-9:
            pts = [p]
        if nxt is not None:
            d = nxt - p
            dn = math.hypot(d[0], d[1])
            if dn > 1e-9:
                pts.append(p + d * (min(0.25, dn) / dn))
        fit = _assign_headings(chk, np.array(pts), h0)
        if fit is None:
            continue
        poses = fit[0]
        at_p = np.flatnonzero(np.hypot(*(poses[:, :2] - p).T) < 1e-12)
        return p, poses[: at_p[0] + 1]
    return None


def _leg(
    index: int,
    wp: NDArray[np.float64],
    goal: NDArray[np.float64],
    poses: NDArray[np.float64],
    method: LegMethod,
    iterations: int,
    t0: float,
) -> Leg:
    turning = float(np.abs(np.diff(poses[:, 2])).sum()) if len(poses) > 1 else 0.0
    return Leg(
        index, wp.copy(), np.asarray(goal, float).copy(), np.array(poses, dtype=np.float64), 0,
        path_length_m(poses), turning, method, iterations, time.perf_counter() - t0,
    )


def _raise_infeasible(
    region: SteelRegion,
    robot: RobotModel,
    start: NDArray[np.float64],
    goal: NDArray[np.float64],
    name: str,
    iterations: int,
    elapsed_s: float,
    partial: PartialPath | None = None,
) -> None:
    """Tell a turn that cannot be made apart from steel that cannot be driven at all: when
    start and goal lie in one piece of the steel shrunk by half a foot width, the bars are wide
    enough to drive along and what fails is turning in place. ``partial``: the error's
    :attr:`~bridgenav.errors.NoPathError.partial`."""
    shrunk = shapely.buffer(region.geometry, -robot.foot_width_m / 2, join_style="mitre")
    parts = shapely.get_parts(shrunk)
    tol = 1e-3
    ds = shapely.distance(parts, shapely.points(start[:2]))
    dg = shapely.distance(parts, shapely.points(goal))
    same = bool(np.any((ds <= tol) & (dg <= tol)))
    budget = f"{iterations} RRT-Connect iterations in {elapsed_s:.2f} s"
    if same:
        raise TurnImpossibleError(
            f"{name}: the steel is wide enough to drive along, but no mobile-mode turn keeps "
            f"both feet on steel ({budget}); this needs inch-worm mode", partial=partial
        )
    raise NoPathError(
        f"{name}: no footprint-safe path ({budget}); the steel between the two is narrower "
        f"than a foot ({robot.foot_width_m} m) or not connected", partial=partial
    )


def plan_path(
    steel: SteelRegion | shapely.Geometry,
    waypoints_xy: ArrayLike,
    start_pose: ArrayLike,
    *,
    robot: RobotModel | None = None,
    seed: int | np.random.Generator = 0,
    options: PlannerOptions | None = None,
) -> Path:
    """Plan a footprint-safe path through the route waypoints, leg by leg.

    Parameters
    ----------
    steel : SteelRegion or shapely geometry
        The steel (``map``); raw polygons are shrunk by ``options.margin_m`` and prepared
        once; a prepared region must have been shrunk by that margin.
    waypoints_xy : (K, 2) array_like, K >= 1
        The route's vertex positions in order. Leg k goes from the pose where leg k-1 ended
        (for k = 0: ``start_pose``) to ``waypoints_xy[k + 1]``; ``waypoints_xy[0]`` is where
        the route begins and the first leg first goes there from the start pose when the two
        differ, so there are K - 1 legs plus one when the start pose is off ``waypoints_xy[0]``.
    start_pose : (3,) array_like
        The robot's pose ``[x_m, y_m, yaw_rad]``; it may need a turn in place first. With
        raw polygons, a start on the steel but inside the margin may use the steel within
        :data:`WAY_BACK_M` of its feet without the margin, to drive back inside it; so may
        the legs from a start the margin boxes in (no move of 2 cm along the heading and no
        turn of 10 degrees keeps it).
    robot : RobotModel, optional
        Feet geometry (DESIGN.md defaults).
    seed : int or numpy Generator
        Randomness of RRT-Connect and of the smoother (each leg gets its own stream).
    options : PlannerOptions, optional
        The margin and the search's budget and parameters (default :class:`PlannerOptions`).

    Returns
    -------
    Path

    Raises
    ------
    InvalidInputError
        Malformed waypoints, start pose or steel; a prepared region whose margin is not
        ``options.margin_m``.
    NoPathError
        A leg has no footprint-safe path: the start pose is unsafe, no safe pose exists near a
        waypoint (a bar narrower than a foot), or the steel between is too narrow. The message
        names the leg (index and waypoints); ``partial`` (:class:`PartialPath`) says how far
        the plan got, when the start pose is safe.
    TurnImpossibleError
        The steel is wide enough to drive along, but no mobile-mode turn is safe within the
        budget (a junction too small to turn in); a subclass of NoPathError.

    Notes
    -----
    Per leg: PIBC of the straight move (O(L / 1 cm)); otherwise RRT-Connect, each iteration
    O(nodes) for the nearest node plus O(step / 1 cm + turn / 2 deg) PIBC poses; the smoother
    runs the heading programme, O(vertices) motion checks, per attempt.

    Examples
    --------
    >>> cross = shapely.union_all([shapely.box(-1.5, -0.3, 1.5, 0.3),
    ...                            shapely.box(-0.3, -1.5, 0.3, 1.5)])
    >>> path = plan_path(cross, [[-1.0, 0.0], [0.0, 0.0], [0.0, 1.0]], [-1.0, 0.0, 0.0])
    >>> [leg.method for leg in path.legs], round(path.length_m, 3)
    (['straight', 'straight'], 2.0)
    >>> np.round(path.poses[-1], 3).tolist()
    [0.0, 1.0, 1.571]
    """
    opt = PlannerOptions() if options is None else options
    region = as_steel_region(steel, opt.margin_m)
    robot = RobotModel() if robot is None else robot
    try:
        wps = np.asarray(waypoints_xy, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"waypoints_xy must be a numeric (K, 2) array: {err}") from err
    if wps.ndim != 2 or wps.shape[1] != 2 or len(wps) < 1 or not np.isfinite(wps).all():
        raise InvalidInputError(
            f"waypoints_xy must be a finite (K, 2) array with K >= 1, got shape {wps.shape}"
        )
    pose = as_poses(start_pose, name="start_pose")
    if len(pose) != 1:
        raise InvalidInputError(f"start_pose must be one (3,) pose, got {len(pose)}")
    # (route vertex the leg starts from, or None for the approach from the start pose; goal)
    targets: Sequence[tuple[NDArray[np.float64] | None, NDArray[np.float64]]] = [
        (wps[k], wps[k + 1]) for k in range(len(wps) - 1)
    ]
    if math.hypot(*(wps[0] - pose[0, :2])) > 1e-9:
        targets = [(None, wps[0]), *targets]
    streams = (
        [seed] * len(targets) if isinstance(seed, np.random.Generator)
        else [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(targets))]
    )
    back = region
    inside = not poses_safe(region, pose, robot)[0]
    boxed = not inside and _boxed_in(region, pose[0], opt.margin_m, robot)
    if (inside or boxed) and not isinstance(steel, SteelRegion):
        back = _with_way_back(region, steel, pose[0], robot)
    if not poses_safe(back, pose, robot)[0]:
        first_goal = targets[0][1] if targets else wps[0]
        raise NoPathError(
            f"{_leg_name(0, pose[0, :2], first_goal)}: the start pose ({pose[0, 0]:.3f}, "
            f"{pose[0, 1]:.3f}, {pose[0, 2]:.3f}) does not have both feet on steel"
        )
    current = pose[0]
    legs: list[Leg] = []
    chunks = [pose]
    first = 0
    for k, ((prev, wp), rng) in enumerate(zip(targets, streams, strict=True)):
        nxt = targets[k + 1][1] if k + 1 < len(targets) else None
        # only the legs that start inside the margin, or where a boxed-in robot stands (as
        # after a route's approach of a few mm), may use the way back
        at_start = boxed and math.hypot(*(current[:2] - pose[0, :2])) <= _BOXED_IN_M
        here = back if back is not region and (
            at_start or not poses_safe(region, current[None], robot)[0]) else region
        try:
            leg = plan_leg(
                here, current, wp, next_xy=nxt, robot=robot, index=k, previous_xy=prev,
                seed=rng, options=opt,
            )
        except NoPathError as err:
            done = np.vstack(chunks)
            got = err.partial.reached[1:] if isinstance(err.partial, PartialPath) else done[:0]
            err.partial = PartialPath(done, np.vstack([done, got]), wp)
            raise
        legs.append(dataclasses.replace(leg, first_pose=first))
        chunks.append(leg.poses[1:])
        first += len(leg.poses) - 1
        current = leg.poses[-1]
    poses = np.vstack(chunks)
    turning = float(np.abs(np.diff(poses[:, 2])).sum()) if len(poses) > 1 else 0.0
    return Path(poses, tuple(legs), path_length_m(poses), turning, region.margin_m)
