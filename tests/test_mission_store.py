"""The mission's persistent state (bridgenav.mission_store), including writers killed by SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.errors import InvalidInputError
from bridgenav.mission_store import (
    DB_NAME,
    SCHEMA_VERSION,
    GoalInFlight,
    MissionStore,
    StoreBusyError,
    StoreError,
)


@pytest.fixture
def store(tmp_path: Path):
    with MissionStore(tmp_path / "state") as s:
        yield s


class TestUpdates:
    def test_everything_round_trips_through_a_reopen(self, tmp_path: Path) -> None:
        d = tmp_path / "state"
        poses = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.01], [0.2, 0.05, -0.02]])
        with MissionStore(d) as s:
            assert s.next_id("goal") == 0
            s.update(poses=poses, stamps_ns=[1, 2, 3], goal_id=0, phase="executing",
                     message="goal 0: executing", goal=GoalInFlight(0, "executing", 2),
                     intervals={4: [[0.0, 1.5], [2.0, 2.5]], 7: np.empty((0, 2))},
                     blobs={"steel_map": b"\x00\x01map", "bridge_graph": b"{}"})
            mission = s.record().mission_id
        with MissionStore(d, readonly=True) as r:
            rec = r.record()
            assert rec.mission_id == mission and len(mission) == 32
            assert rec.phase == "executing" and rec.message == "goal 0: executing"
            assert rec.goal == GoalInFlight(0, "executing", 2)
            assert rec.next_ids == {"goal": 1}
            assert rec.n_poses == 3
            assert rec.intervals[4].tolist() == [[0.0, 1.5], [2.0, 2.5]]
            assert rec.intervals[7].shape == (0, 2)
            assert rec.blobs == {"steel_map": 5, "bridge_graph": 2}
            assert r.blob("steel_map") == b"\x00\x01map" and r.blob("nothing") is None
            np.testing.assert_array_equal(r.poses(), poses)
            np.testing.assert_array_equal(r.poses(since=2), poses[2:])
            assert rec.to_dict()["intervals"] == {"4": [[0.0, 1.5], [2.0, 2.5]], "7": []}

    def test_poses_are_appended(self, store: MissionStore) -> None:
        store.update(poses=[[0.0, 0.0, 0.0]])
        store.update(poses=[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
        assert store.poses()[:, 0].tolist() == [0.0, 1.0, 2.0]

    def test_intervals_replace_the_previous_ones(self, store: MissionStore) -> None:
        store.update(intervals={1: [[0, 1]], 2: [[0, 2]]})
        store.update(intervals={2: [[0, 3]]})
        assert {b: v.tolist() for b, v in store.intervals().items()} == {2: [[0.0, 3.0]]}

    def test_goal_is_unchanged_unless_given(self, store: MissionStore) -> None:
        store.update(goal=GoalInFlight(5, "planning_route"))
        store.update(phase="planning_path")
        assert store.goal() == GoalInFlight(5, "planning_route")
        store.update(goal=None)
        assert store.goal() is None

    def test_ids_never_repeat(self, store: MissionStore) -> None:
        assert [store.next_id("goal") for _ in range(3)] == [0, 1, 2]
        assert store.next_id("plan") == 0
        store.update(ids_used={"goal": 10, "frame": 4})
        assert store.next_id("goal") == 11
        store.update(ids_used={"goal": 3})  # never goes back
        assert store.next_ids() == {"goal": 12, "plan": 1, "frame": 5}

    @pytest.mark.parametrize("bad", [
        {"poses": [[0.0, 0.0]]}, {"poses": [[0.0, np.nan, 0.0]]},
        {"poses": [[0.0, 0.0, 0.0]], "stamps_ns": [1, 2]},
        {"intervals": {1: [[2.0, 1.0]]}}, {"intervals": {1: [[0.0, np.inf]]}},
        {"blobs": {"steel_map": "text"}},
    ])
    def test_a_bad_update_stores_nothing(self, store: MissionStore, bad: dict) -> None:
        before = store.record()
        with pytest.raises(InvalidInputError):
            store.update(phase="done", ids_used={"goal": 100}, **bad)
        after = store.record()
        assert (after.phase, after.next_ids, after.n_poses) == (None, {}, 0)
        assert after.updated_ns == before.updated_ns

    def test_reset_forgets_the_mission_but_not_the_ids(self, store: MissionStore) -> None:
        store.next_id("goal")
        store.update(poses=[[0.0, 0.0, 0.0]], phase="failed", goal=GoalInFlight(0, "executing"),
                     intervals={1: [[0, 1]]}, blobs={"frame": b"x"})
        old = store.record().mission_id
        store.reset()
        rec = store.record()
        assert rec.mission_id != old
        assert (rec.phase, rec.goal, rec.n_poses, dict(rec.intervals), dict(rec.blobs)) == \
            (None, None, 0, {}, {})
        assert store.next_id("goal") == 1


class TestOpening:
    def test_readonly_refuses_changes(self, tmp_path: Path) -> None:
        MissionStore(tmp_path).close()
        with MissionStore(tmp_path, readonly=True) as r, \
                pytest.raises(StoreError, match="read-only"):
            r.update(phase="done")

    def test_readonly_needs_an_existing_database(self, tmp_path: Path) -> None:
        with pytest.raises(StoreError, match=r"no mission state in .*mission\.sqlite3 missing"):
            MissionStore(tmp_path / "nothing", readonly=True)

    def test_one_writer_at_a_time_across_processes(self, tmp_path: Path) -> None:
        holder = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(f"""
                import sys
                from bridgenav.mission_store import MissionStore
                s = MissionStore({str(tmp_path)!r})
                print("open", flush=True)
                sys.stdin.read()
            """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert holder.stdout is not None and holder.stdout.readline() == "open\n"
            with pytest.raises(StoreBusyError, match=f"in use by process {holder.pid}"):
                MissionStore(tmp_path)
            with MissionStore(tmp_path, readonly=True) as r:  # readers need no lock
                assert r.record().n_poses == 0
        finally:
            holder.kill()
            holder.wait(timeout=30)
        MissionStore(tmp_path).close()  # the kernel released the dead holder's lock

    def test_not_a_mission_database(self, tmp_path: Path) -> None:
        (tmp_path / DB_NAME).write_bytes(b"this is not sqlite" * 100)
        with pytest.raises(StoreError, match="not a usable mission database"):
            MissionStore(tmp_path)

    def test_newer_schema(self, tmp_path: Path) -> None:
        db = sqlite3.connect(tmp_path / DB_NAME)
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
        db.close()
        with pytest.raises(StoreError, match="newer than this bridgenav"):
            MissionStore(tmp_path)

    def test_state_dir_is_a_file(self, tmp_path: Path) -> None:
        (tmp_path / "f").write_text("")
        with pytest.raises(StoreError, match="state directory"):
            MissionStore(tmp_path / "f")

    def test_wal_mode(self, tmp_path: Path) -> None:
        with MissionStore(tmp_path, durable=True) as s:
            assert s._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
            assert s._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL


# A writer that streams updates as fast as it can and says which ones are committed.
_WRITER = textwrap.dedent("""
    import sys
    from bridgenav.mission_store import MissionStore
    store = MissionStore(sys.argv[1])
    i = len(store.poses()) // 2
    while True:
        gid = store.next_id("goal")
        store.update(poses=[[float(i), 0.0, 0.0], [float(i) + 0.5, 0.0, 0.0]], goal_id=gid,
                     intervals={b: [[0.0, float(i)]] for b in range(8)},
                     phase="executing", message=f"update {i}", ids_used={"plan": i},
                     blobs={"steel_map": bytes(range(256)) * (1 + i % 64)})
        print(i, gid, flush=True)
        i += 1
""")


@pytest.mark.parametrize("kill_after", [5, 40, 150])
def test_a_writer_killed_mid_stream_loses_at_most_the_update_in_flight(
        tmp_path: Path, kill_after: int) -> None:
    state = tmp_path / "state"
    printed: list[tuple[int, ...]] = []
    for life in range(2):  # kill it, restart it on the same state, kill it again
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(state)],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        deadline = time.monotonic() + 60.0
        seen = 0
        while seen < kill_after + life and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            i, gid = (int(v) for v in line.split())
            printed.append((i, gid))
            seen += 1
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        assert seen == kill_after + life, f"the writer printed {seen} updates"
        # Lines it printed before it died and not yet read: each one was committed.
        printed += [tuple(int(v) for v in line.split()) for line in proc.stdout.readlines()
                    if line.endswith("\n")]
        with MissionStore(state) as s:  # the lock died with the writer
            rec = s.record()
            poses = s.poses()
            committed = len(poses) // 2
            # Everything printed is stored; at most one more (committed, not yet printed).
            assert len(printed) <= committed <= len(printed) + 1
            assert len(poses) == 2 * committed  # no half update
            np.testing.assert_array_equal(poses[:, 0], np.arange(2 * committed) * 0.5)
            last = int(poses[-1, 0] - 0.5)
            assert rec.message == f"update {last}" and rec.phase == "executing"
            assert all(v.tolist() == [[0.0, float(last)]] for v in rec.intervals.values())
            assert s.blob("steel_map") == bytes(range(256)) * (1 + last % 64)
            assert rec.next_ids["plan"] == last + 1
            # Goal ids: unique across lives, and the next one is above all handed out.
            gids = [g for _, g in printed]
            assert len(set(gids)) == len(gids)
            assert rec.next_ids["goal"] > max(gids)
            assert s._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


class TestMissionCommands:
    def _populated(self, d: Path) -> str:
        with MissionStore(d) as s:
            s.next_id("goal")
            s.update(poses=[[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], phase="executing",
                     message="goal 0: executing", goal=GoalInFlight(0, "executing"),
                     intervals={3: [[0.0, 0.5]]}, blobs={"frame": b"abc"})
            return s.record().mission_id

    def test_status(self, tmp_path: Path) -> None:
        mission = self._populated(tmp_path)
        out = CliRunner().invoke(app, ["mission", "status", "--state-dir", str(tmp_path)])
        assert out.exit_code == 0, out.output
        assert f"mission {mission}" in out.output
        assert "phase: executing (goal 0: executing)" in out.output
        assert "goal in flight: 0 (executing, frame 0)" in out.output
        assert "next ids: goal 1" in out.output and "executed poses: 2" in out.output
        assert "inspected: 0.50 m over 1 segments" in out.output
        out = CliRunner().invoke(app, ["mission", "status", "--state-dir", str(tmp_path),
                                       "--json"])
        d = json.loads(out.stdout)
        assert (d["mission_id"], d["n_poses"], d["next_ids"], d["blobs"]) == \
            (mission, 2, {"goal": 1}, {"frame": 3})

    def test_status_without_state_exits_1(self, tmp_path: Path) -> None:
        out = CliRunner().invoke(app, ["mission", "status", "--state-dir", str(tmp_path)])
        assert out.exit_code == 1 and "no mission state" in out.output

    def test_reset(self, tmp_path: Path) -> None:
        mission = self._populated(tmp_path)
        out = CliRunner().invoke(app, ["mission", "reset", "--state-dir", str(tmp_path)])
        assert out.exit_code == 0, out.output
        assert f"mission {mission} (2 poses, phase executing) forgotten" in out.output
        with MissionStore(tmp_path, readonly=True) as r:
            rec = r.record()
        assert (rec.n_poses, rec.phase, rec.next_ids, rec.mission_id != mission) == \
            (0, None, {"goal": 1}, True)

    def test_reset_is_refused_while_a_mission_runs(self, tmp_path: Path) -> None:
        self._populated(tmp_path)
        with MissionStore(tmp_path):  # the running mission service's hold
            out = CliRunner().invoke(app, ["mission", "reset", "--state-dir", str(tmp_path)])
        assert out.exit_code == 1 and "in use by process" in out.output
        with MissionStore(tmp_path, readonly=True) as r:
            assert r.record().n_poses == 2

    def test_reset_without_state(self, tmp_path: Path) -> None:
        out = CliRunner().invoke(app, ["mission", "reset", "--state-dir", str(tmp_path / "x")])
        assert out.exit_code == 0 and "nothing to reset" in out.output
        assert not (tmp_path / "x").exists()

    def test_the_state_dir_comes_from_the_settings(self, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
        self._populated(tmp_path / "systemd")
        for name in [k for k in os.environ if k.startswith("BRIDGENAV_")]:
            monkeypatch.delenv(name)
        monkeypatch.setenv("STATE_DIRECTORY", f"{tmp_path / 'systemd'}:/elsewhere")
        out = CliRunner().invoke(app, ["mission", "status"])
        assert out.exit_code == 0 and "executed poses: 2" in out.output
        monkeypatch.setenv("BRIDGENAV_STATE_DIR", str(tmp_path / "none"))
        out = CliRunner().invoke(app, ["mission", "status"])
        assert out.exit_code == 1 and "no mission state in" in out.output
        monkeypatch.delenv("STATE_DIRECTORY")
        monkeypatch.delenv("BRIDGENAV_STATE_DIR")
        out = CliRunner().invoke(app, ["mission", "status"])
        assert out.exit_code == 1 and "no state directory: give --state-dir" in out.output
