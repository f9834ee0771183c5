"""An option left out on the command line must not override the settings file.

Keyword arguments are the settings' highest source, so a command that passed every option's
default would silently beat the TOML file and the environment for the record and view tools.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.services import runner


@pytest.fixture
def captured(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    seen: list[Any] = []

    def fake_run_function(func: Any, settings: Any) -> int:
        seen.append(settings)
        return 0

    monkeypatch.setattr(runner, "run_function", fake_run_function)
    return seen


class TestRecord:
    def test_the_file_wins_over_left_out_options(self, tmp_path: Path, captured: list[Any]) -> None:
        cfg = tmp_path / "rec.toml"
        cfg.write_text('keys = "bridgenav/ara1/state/**"\nfoxglove = false\nduration_s = 4.0\n')
        r = CliRunner().invoke(app, ["record", str(tmp_path / "o.mcap"), "--config", str(cfg)])
        assert r.exit_code == 0, r.output
        (s,) = captured
        assert (s.keys, s.foxglove, s.duration_s) == ("bridgenav/ara1/state/**", False, 4.0)

    def test_a_given_option_wins_over_the_file(self, tmp_path: Path, captured: list[Any]) -> None:
        cfg = tmp_path / "rec.toml"
        cfg.write_text('keys = "bridgenav/ara1/state/**"\n')
        r = CliRunner().invoke(app, ["record", str(tmp_path / "o.mcap"), "--config", str(cfg),
                                     "--keys", "bridgenav/ara1/map/**", "--no-foxglove"])
        assert r.exit_code == 0, r.output
        (s,) = captured
        assert (s.keys, s.foxglove) == ("bridgenav/ara1/map/**", False)

    def test_defaults_without_a_file(self, tmp_path: Path, captured: list[Any]) -> None:
        r = CliRunner().invoke(app, ["record", str(tmp_path / "o.mcap")])
        assert r.exit_code == 0, r.output
        (s,) = captured
        assert (s.keys, s.foxglove, s.duration_s) == ("bridgenav/**", True, None)


class TestView:
    def test_the_file_wins_over_left_out_options(self, tmp_path: Path, captured: list[Any]) -> None:
        cfg = tmp_path / "view.toml"
        cfg.write_text('port = 9001\nhost = "127.0.0.2"\n')
        r = CliRunner().invoke(app, ["view", "--config", str(cfg)])
        assert r.exit_code == 0, r.output
        (s,) = captured
        assert (s.port, s.host) == (9001, "127.0.0.2")

    def test_a_given_port_wins(self, tmp_path: Path, captured: list[Any]) -> None:
        cfg = tmp_path / "view.toml"
        cfg.write_text("port = 9001\n")
        r = CliRunner().invoke(app, ["view", "--config", str(cfg), "--port", "9002"])
        assert r.exit_code == 0, r.output
        assert captured[0].port == 9002
