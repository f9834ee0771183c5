"""The deployment files: systemd units, Zenoh JSON5 configs, the shared env file.

The layout they encode (deploy/README.md): one hub per machine; the robot's services are
clients of the robot's hub, the base station's services clients of the base station's hub,
and the base hub is the one session that crosses the link (several base sessions across it
stalled the robot's hub on a cut: tests/test_link_loss.py).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from bridgenav.config import HubSettings, ServiceSettings, load_settings
from bridgenav.services import runner
from bridgenav.services.hub import exposed_listeners

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
UNITS = DEPLOY / "systemd"
ZENOH = DEPLOY / "zenoh"
EXEC = "/opt/bridgenav/bin/bridgenav"

# unit -> (service name given to `bridgenav run`, target, zenoh config, instance name)
EXPECTED = {
    "bridgenav-hub.service": ("hub", "robot", "robot-hub.json5", None),
    "bridgenav-sim-robot.service": ("sim_robot", "robot", "robot-service.json5", None),
    "bridgenav-localizer.service": ("localizer", "robot", "robot-service.json5", None),
    "bridgenav-perception.service": ("perception", "robot", "robot-service.json5", None),
    "bridgenav-motion-controller.service": ("motion_controller", "robot", "robot-service.json5",
                                            None),
    "bridgenav-mission.service": ("mission", "robot", "robot-service.json5", None),
    "bridgenav-base-hub.service": ("hub", "base", "base-hub.json5", "hub_base"),
    "bridgenav-route-planner.service": ("route_planner", "base", "base-service.json5", None),
    "bridgenav-path-planner.service": ("path_planner", "base", "base-service.json5", None),
}
#: The hub unit each machine's other services are ordered after.
HUB_UNIT = {"robot": "bridgenav-hub.service", "base": "bridgenav-base-hub.service"}
LOOPBACK_DOOR = "tcp/127.0.0.1:7447"
#: The robot's address in the deployed files (RFC 5737 documentation range): replaced on
#: install.
ROBOT_PLACEHOLDER = "192.0.2.10"


def _parse(path: Path) -> dict[str, dict[str, list[str]]]:
    """A systemd unit as {section: {key: [values]}}; systemd keys may repeat."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = out.setdefault(line[1:-1], {})
            continue
        assert section is not None and "=" in line, f"{path.name}: stray line {raw!r}"
        key, value = (x.strip() for x in line.split("=", 1))
        section.setdefault(key, []).append(value)
    return out


class TestUnits:
    def test_the_expected_units_exist(self) -> None:
        found = {p.name for p in UNITS.glob("*.service")}
        assert found == set(EXPECTED)
        assert {p.name for p in UNITS.glob("*.target")} == {
            "bridgenav-robot.target", "bridgenav-base.target"}

    @pytest.mark.parametrize("unit", sorted(EXPECTED))
    def test_service_unit(self, unit: str) -> None:
        service, target, zconf, instance = EXPECTED[unit]
        u = _parse(UNITS / unit)
        s = u["Service"]
        assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
        assert s["Restart"] == ["on-failure"]
        # A crash loop at start (~3 s per try) must hit the limit; occasional crashes not.
        interval, burst = int(u["Unit"]["StartLimitIntervalSec"][0]), int(
            u["Unit"]["StartLimitBurst"][0])
        assert burst >= 5 and interval > burst * (int(s["RestartSec"][0]) + 2) * 2
        assert int(s["WatchdogSec"][0]) > 0
        assert s["ExecStart"] == [f"{EXEC} run {service}"]
        assert Path(EXEC).is_absolute()
        assert s["EnvironmentFile"] == ["/etc/bridgenav/bridgenav.env", "-/etc/bridgenav/%N.env"]
        assert s["Environment"] == [
            f"BRIDGENAV_ZENOH__CONFIG_FILE=/etc/bridgenav/zenoh/{zconf}",
            *([f"BRIDGENAV_INSTANCE={instance}"] if instance else [])]
        assert (ZENOH / zconf).is_file()
        assert u["Unit"]["PartOf"] == [f"bridgenav-{target}.target"]
        assert u["Install"]["WantedBy"] == [f"bridgenav-{target}.target"]
        deps = {k: [d for v in u["Unit"].get(k, []) for d in v.split()]
                for k in ("After", "Wants", "Requires")}
        for dep in (d for ds in deps.values() for d in ds):
            assert dep.endswith(".target") or (UNITS / dep).is_file(), dep
        if service != "hub":
            assert HUB_UNIT[target] in deps["After"]
        if target == "base" and service != "hub":
            # The base hub is a base service's only way to the robot.
            assert HUB_UNIT["base"] in deps["Requires"]
        if target == "base":
            assert not {d for ds in deps.values() for d in ds} & {HUB_UNIT["robot"]}

    @pytest.mark.parametrize(("target", "members"), [
        ("robot", {"hub", "sim-robot", "localizer", "perception", "motion-controller",
                   "mission"}),
        ("base", {"base-hub", "route-planner", "path-planner"}),
    ])
    def test_targets(self, target: str, members: set[str]) -> None:
        u = _parse(UNITS / f"bridgenav-{target}.target")
        wants = set(u["Unit"]["Wants"][0].split())
        assert wants == {f"bridgenav-{m}.service" for m in members}
        assert all((UNITS / w).is_file() for w in wants)
        assert u["Install"]["WantedBy"] == ["multi-user.target"]

    def test_registered_services_have_units(self) -> None:
        from bridgenav.services import SERVICES

        names = {v[0] for v in EXPECTED.values()}
        daemons = {name for name, entry in SERVICES.items() if entry.daemon}
        assert daemons <= names
        assert {"hub", "mission", "localizer"} <= daemons

    @pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                        reason="systemd-analyze is not installed; the parse tests stand")
    def test_systemd_analyze_verify(self, tmp_path: Path) -> None:
        # verify checks that ExecStart is executable: point it at the installed command.
        exe = Path(sys.executable).with_name("bridgenav")
        assert exe.is_file(), "the bridgenav console script is not installed beside python"
        for unit in UNITS.iterdir():
            text = unit.read_text().replace(EXEC, str(exe))
            (tmp_path / unit.name).write_text(text)
        files = sorted(str(p) for p in tmp_path.iterdir())
        r = subprocess.run(["systemd-analyze", "verify", "--man=no", *files],
                           capture_output=True, text=True, timeout=60)
        # verify exits 0 on unknown keys and bad values, so any output is a failure too.
        assert r.returncode == 0 and r.stderr.strip() == "" and r.stdout.strip() == "", (
            r.stdout + r.stderr)

    def test_verify_would_catch_a_typo(self, tmp_path: Path) -> None:
        if shutil.which("systemd-analyze") is None:
            pytest.skip("systemd-analyze is not installed")
        bad = (UNITS / "bridgenav-hub.service").read_text().replace("WatchdogSec", "WatchdogSecc")
        bad = bad.replace(EXEC, str(Path(sys.executable).with_name("bridgenav")))
        (tmp_path / "bridgenav-hub.service").write_text(bad)
        r = subprocess.run(["systemd-analyze", "verify", "--man=no",
                            str(tmp_path / "bridgenav-hub.service")],
                           capture_output=True, text=True, timeout=60)
        assert "Unknown key 'WatchdogSecc'" in r.stderr


def _get(conf: zenoh.Config, key: str) -> object:
    return json.loads(conf.get_json(key))


class TestZenohConfigs:
    @pytest.mark.parametrize("path", sorted(ZENOH.glob("*.json5")), ids=lambda p: p.name)
    def test_loads_with_explicit_endpoints_and_short_lease(self, path: Path) -> None:
        conf = zenoh.Config.from_file(str(path))
        assert _get(conf, "scouting/multicast/enabled") is False
        assert _get(conf, "scouting/gossip/enabled") is False
        assert _get(conf, "transport/link/tx/lease") == 1000
        mode = _get(conf, "mode")
        if mode == "router":
            assert _get(conf, "listen/endpoints")
            # The robot's hub joins nobody; the base hub joins the robot's, retrying for ever.
            assert len(_get(conf, "connect/endpoints")) == (path.name.startswith("base-hub"))
        else:
            assert mode == "client" and len(_get(conf, "connect/endpoints")) == 1
        if _get(conf, "connect/endpoints"):
            assert _get(conf, "connect/timeout_ms") == -1  # keep retrying the door

    def test_robot_listens_on_the_door_and_services_connect_to_it(self) -> None:
        hub = zenoh.Config.from_file(str(ZENOH / "robot-hub.json5"))
        svc = zenoh.Config.from_file(str(ZENOH / "robot-service.json5"))
        assert _get(hub, "listen/endpoints") == [LOOPBACK_DOOR]  # no unauthenticated door out
        assert _get(svc, "connect/endpoints") == [LOOPBACK_DOOR]

    def test_the_base_hub_alone_crosses_the_link(self) -> None:
        hub = zenoh.Config.from_file(str(ZENOH / "base-hub.json5"))
        assert _get(hub, "mode") == "router"
        assert _get(hub, "listen/endpoints") == [LOOPBACK_DOOR]  # nothing on the network
        assert _get(hub, "connect/endpoints") == [f"tcp/{ROBOT_PLACEHOLDER}:7447"]
        assert _get(hub, "connect/exit_on_failure") is False  # up without the robot in range
        # Every other config is a client of its own machine's loopback door, or the robot's
        # hub (which connects nowhere): only the base hubs cross the link.
        for path in sorted(ZENOH.glob("*.json5")):
            if path.name.startswith("base-hub"):
                continue
            conf = zenoh.Config.from_file(str(path))
            if _get(conf, "mode") == "client":
                assert _get(conf, "connect/endpoints") == [LOOPBACK_DOOR], path.name
            else:
                assert _get(conf, "connect/endpoints") == [], path.name

    def test_secure_variants(self) -> None:
        hub = zenoh.Config.from_file(str(ZENOH / "robot-hub.secure.json5"))
        base_hub = zenoh.Config.from_file(str(ZENOH / "base-hub.secure.json5"))
        base_svc = zenoh.Config.from_file(str(ZENOH / "base-service.secure.json5"))
        acl = _get(hub, "access_control")
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        # Mutual TLS across the link, from the base hub to the robot's TLS door.
        assert _get(hub, "transport/link/tls/enable_mtls") is True
        assert _get(base_hub, "transport/link/tls/enable_mtls") is True
        tls_door = [e for e in _get(hub, "listen/endpoints") if e.startswith("tls/")]
        assert tls_door == [f"tls/{ROBOT_PLACEHOLDER}:7448"]
        assert _get(base_hub, "connect/endpoints") == tls_door
        assert _get(base_hub, "listen/endpoints") == [LOOPBACK_DOOR]
        # user/password everywhere: the base hub logs in to the robot as the user the robot's
        # access control names, and asks the base station's own services for theirs.
        assert _get(hub, "transport/auth/usrpwd/dictionary_file")
        assert _get(base_hub, "transport/auth/usrpwd/dictionary_file")
        base_user = _get(base_hub, "transport/auth/usrpwd/user")
        base_subjects = [s for s in acl["subjects"] if s["id"] == "base-station"]
        assert base_subjects and base_subjects[0]["usernames"] == [base_user]
        assert base_subjects[0]["cert_common_names"] == ["bridgenav-base"]
        # The base station's services: plain TCP on their loopback, a login of their own.
        assert _get(base_svc, "connect/endpoints") == [LOOPBACK_DOOR]
        assert _get(base_svc, "transport/auth/usrpwd/user") not in (None, base_user)
        assert _get(base_svc, "transport/link/tls/enable_mtls") is not True
        cmd_rules = [r for r in acl["rules"] if r["permission"] == "allow"
                     and "ingress" in r["flows"] and "put" in r["messages"]
                     and r["id"].startswith("base")]
        assert cmd_rules and not any("cmd_vel" in k or "sensor" in k or k == "bridgenav/**"
                                     for r in cmd_rules for k in r["key_exprs"])

    def test_the_base_identity_publishes_only_what_base_services_produce(self) -> None:
        acl = _get(zenoh.Config.from_file(str(ZENOH / "robot-hub.secure.json5")),
                   "access_control")
        policy = next(p for p in acl["policies"] if p["subjects"] == ["base-station"])
        rules = [r for r in acl["rules"] if r["id"] in policy["rules"]]
        assert all(r["permission"] == "allow" for r in rules)

        def keys_for(flow: str, message: str) -> set[str]:
            return {k for r in rules if flow in r["flows"] and message in r["messages"]
                    for k in r["key_exprs"]}

        produced = {f"bridgenav/*/{k}" for k in (
            "plan/route", "plan/path", "events/route_planner", "events/path_planner",
            "events/hub_base", "health/route_planner", "health/path_planner",
            "health/hub_base")}
        assert keys_for("ingress", "put") == produced
        assert keys_for("ingress", "liveliness_token") == produced
        assert keys_for("egress", "put") == {f"bridgenav/*/{k}" for k in (
            "perception/structure", "mission/goal", "plan/route", "state/pose")}
        assert keys_for("ingress", "query") == keys_for("egress", "reply") == keys_for(
            "egress", "put")  # a restarted planner fetches what it reads, nothing else
        assert not keys_for("ingress", "delete") | keys_for("ingress", "declare_queryable")
        assert not keys_for("egress", "query") | keys_for("ingress", "reply")

    @pytest.mark.parametrize("path", sorted(ZENOH.glob("*hub*.json5")), ids=lambda p: p.name)
    def test_no_hub_opens_an_unauthenticated_door(self, path: Path) -> None:
        assert exposed_listeners(zenoh.Config.from_file(str(path))) == []

    @pytest.mark.parametrize("name", ["robot-hub.json5", "robot-service.json5",
                                      "base-hub.json5", "base-service.json5"])
    def test_the_runner_loads_them(self, name: str) -> None:
        kind = HubSettings if "hub" in name else ServiceSettings
        s = load_settings(kind, zenoh={"config_file": ZENOH / name})
        conf = runner.zenoh_config(s.zenoh)
        assert _get(conf, "transport/link/tx/lease") == 1000
        assert _get(conf, "mode") == ("router" if "hub" in name else "client")


def _named_files(text: str) -> set[str]:
    """The words of ``text`` (file names without their directory), shell braces expanded.

    >>> sorted(_named_files("cp a/x-{p,q}.service y.target"))
    ['cp', 'x-p.service', 'x-q.service', 'y.target']
    """
    words = re.findall(r"[\w.{},/-]+", text)
    out: set[str] = set()
    for word in words:
        m = re.fullmatch(r"(.*?)\{([^}]*)\}(.*)", word)
        names = [m[1] + part + m[3] for part in m[2].split(",")] if m else [word]
        out.update(n.rsplit("/", 1)[-1] for n in names)
    return out


class TestReadme:
    def test_secrets_are_never_installed_world_readable(self) -> None:
        text = (DEPLOY / "README.md").read_text()
        lines = [ln for ln in text.splitlines() if ln.startswith("sudo install -m")]
        secret = re.compile(r"key\.pem|users\.txt|\.secure\.json5")
        with_password = {p.name for p in ZENOH.glob("*.json5") if "password" in
                         p.read_text().split("access_control")[0].replace("// ", "#")
                         and '"change-me"' in p.read_text()}
        assert with_password == {"robot-service.secure.json5", "base-hub.secure.json5",
                                 "base-service.secure.json5"}
        checked = 0
        for ln in lines:
            mode = ln.split()[3]
            names = set(re.findall(r"[\w.-]+\.(?:pem|txt|json5)", ln))
            if secret.search(ln) and (names & with_password or "key.pem" in ln
                                      or "users.txt" in ln):
                assert mode in ("0640", "0600"), ln
                assert "-g bridgenav" in ln, ln
                checked += 1
        assert checked >= 7

    def test_every_deployed_file_is_installed_by_the_readme(self) -> None:
        named = _named_files((DEPLOY / "README.md").read_text())
        files = [*UNITS.iterdir(), *ZENOH.glob("*.json5"), *(DEPLOY / "env").iterdir()]
        missing = sorted(p.name for p in files if p.name not in named)
        assert not missing, f"deploy/README.md does not say where these go: {missing}"


class TestEnvFile:
    def test_every_variable_is_a_known_setting(self, monkeypatch: pytest.MonkeyPatch) -> None:
        lines = (DEPLOY / "env" / "bridgenav.env").read_text().splitlines()
        pairs = [line.split("=", 1) for line in lines if line.strip() and line[0] != "#"]
        env = {k: v for k, v in pairs}
        assert "BRIDGENAV_ZENOH__CONFIG_FILE" not in env  # each unit names its own
        ours = {k for k in env if k.startswith("BRIDGENAV_")}
        fields = {f"BRIDGENAV_{f.upper()}" for f in ServiceSettings.model_fields}
        assert ours <= fields
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        s = load_settings(ServiceSettings)
        assert s.robot_id == env["BRIDGENAV_ROBOT_ID"]
