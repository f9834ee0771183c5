"""The secure configs across the link (issue 11): who gets a session, and what the base
identity may publish and read, in two network namespaces with certificates from
``bridgenav certs``.

Every denial has an allowed twin in the same run, through the same hubs, so a zero is the
access control's (or the authentication's) doing, not a dead link or a broken recorder:

- strangers: a client with a certificate of a rogue CA, one with no client certificate and
  one with a wrong password get no session on the robot's TLS door, while the same client
  with the right certificate and password does, and its plan reaches the robot;
- the base identity (through the base hub): ``plan/route`` and ``events/route_planner``
  reach the robot, ``control/cmd_vel``, ``mission/goal`` and ``events/sim_robot`` do not; a
  ``health/route_planner`` token from the base is seen on the robot, a ``health/sim_robot``
  token is not;
- what the base reads: ``perception/structure`` and ``state/pose`` reach it,
  ``control/cmd_vel`` does not; the robot's health tokens are not shown to it.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest
from _netns import NetnsPair, require_netns
from _procs import NsProc, idle_service_argv
from _zenoh_configs import ROBOT_ADDR

from bridgenav.certs import write_certificates
from bridgenav.services.launcher import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.netns]

TOOL = str(Path(__file__).with_name("_nstool.py"))
TLS_DOOR = f"tls/{ROBOT_ADDR}:7448"
K = "bridgenav/ara1/"
#: The robot's own publications for the read checks go under another robot id, so the
#: robot-side recorder of the base's publications never sees them.
R = "bridgenav/ara2/"


def _client_configs(net: NetnsPair) -> dict[str, Path]:
    """Clients of the robot's TLS door that differ from a good one in one thing each."""
    import zenoh

    good = zenoh.Config.from_file(str(net.configs["base-hub"]))
    good.insert_json5("mode", '"client"')
    good.insert_json5("listen/endpoints", "[]")
    good.insert_json5("connect/endpoints", json.dumps([TLS_DOOR]))
    good.insert_json5("connect/timeout_ms", "4000")
    good.insert_json5("connect/exit_on_failure", "true")
    good.insert_json5("transport/auth/usrpwd/dictionary_file", "null")
    text = str(good)
    rogue_dir = net.workdir / "rogue-tls"
    write_certificates(rogue_dir, ROBOT_ADDR, days=1)  # a CA of its own, CN bridgenav-base
    tls = net.workdir / "tls"
    variants = {
        "good": text,
        "rogue": text.replace(f"{tls}/base-key.pem", f"{rogue_dir}/base-key.pem")
                     .replace(f"{tls}/base-cert.pem", f"{rogue_dir}/base-cert.pem"),
        "badpw": None,
        "nocert": None,
    }
    pw = json.loads(good.get_json("transport/auth/usrpwd/password"))
    variants["badpw"] = text.replace(json.dumps(pw), json.dumps("wrong-" + pw))
    nocert = zenoh.Config.from_json5(text)
    nocert.insert_json5("transport/link/tls/connect_private_key", "null")
    nocert.insert_json5("transport/link/tls/connect_certificate", "null")
    nocert.insert_json5("transport/link/tls/enable_mtls", "false")
    variants["nocert"] = str(nocert)
    out = {}
    for name, body in variants.items():
        assert body is not None
        out[name] = net.workdir / f"client-{name}.json5"
        out[name].write_text(body)
    assert out["rogue"].read_text() != text and out["badpw"].read_text() != text
    return out


def _tool(net: NetnsPair, side: str, args: list[str], config: Path | str, name: str) -> NsProc:
    return net.start(side, [sys.executable, TOOL, *args, "--config", str(config)], name=name)


def _keys(rec, topic: str | None = None) -> set[str]:  # type: ignore[no-untyped-def]
    return {r["key"] for r in rec.rows(topic)}


class TestSecureLink:
    def test_strangers_get_no_session_and_the_base_identity_only_its_own_keys(
            self, tmp_path: Path) -> None:
        require_netns()
        t0 = time.monotonic()
        with NetnsPair(tmp_path, secure=True) as net:
            net.start_hubs()
            base_cfg = net.configs["base-service"]
            robot_cfg = net.configs["robot-service"]
            # base-side processes holding tokens: an allowed name and a robot service's name
            net.start_service("base", "route_planner", argv=idle_service_argv("route_planner"))
            net.start_service("base", "sim_robot", argv=idle_service_argv("sim_robot"))
            net.start_service("robot", "probe_robot", argv=idle_service_argv("probe_robot"))
            assert wait_until(lambda: "route_planner" in net.live("robot"), 20)

            # -- what the base may publish --------------------------------------------
            at_robot = net.record("robot", ["route", "cmd_vel", "goal", "events"],
                                  name="robot-rec")
            for key in ("plan/route", "control/cmd_vel", "mission/goal",
                        "events/route_planner", "events/sim_robot"):
                _tool(net, "base", ["publish", "--key", K + key, "--rate-hz", "50"], base_cfg,
                      f"base-pub-{key.replace('/', '-')}").wait_for_log("publishing ")
            # -- what the base may read -----------------------------------------------
            at_base = net.record("base", ["structure", "pose", "cmd_vel"], name="base-rec",
                                 robot_id="ara2")
            for key in ("perception/structure", "state/pose", "control/cmd_vel"):
                _tool(net, "robot", ["publish", "--key", R + key, "--rate-hz", "50"],
                      robot_cfg, f"robot-pub-{key.replace('/', '-')}").wait_for_log(
                          "publishing ")
            # -- strangers at the TLS door, and the good twin -------------------------
            clients = _client_configs(net)
            strangers = {}
            for name, cfg in clients.items():
                strangers[name] = _tool(net, "base", ["publish", "--key",
                                                      f"bridgenav/{name}/plan/route",
                                                      "--rate-hz", "50"], cfg, f"client-{name}")
            at_robot_clients = net.record("robot", ["raw"], name="robot-clients",
                                          raw_key="bridgenav/*/plan/route")

            # The allowed twins arrive (20 of each: every publisher has run > 0.4 s) ...
            assert at_robot.wait_for(lambda r: r["key"] == K + "plan/route"
                                     and "error" in r, "route", 20), at_robot.proc.stderr()
            assert at_robot.wait_for(lambda r: r["key"] == K + "events/route_planner",
                                     "events", 20)
            assert at_base.wait_for(lambda r: r["key"] == R + "perception/structure",
                                    "structure", 20), at_base.proc.stderr()
            assert at_base.wait_for(lambda r: r["key"] == R + "state/pose", "pose", 20)
            assert at_robot_clients.wait_for(lambda r: r["key"] == "bridgenav/good/plan/route",
                                             "raw", 20), strangers["good"].stderr()
            for name in ("rogue", "nocert", "badpw"):
                assert strangers[name].wait(20) != 0, strangers[name].stderr()
            time.sleep(1.0)  # an allowed twin arrives in milliseconds: a second of nothing
            # ... and the denied flows never did.
            seen_robot = _keys(at_robot)
            assert K + "plan/route" in seen_robot and K + "events/route_planner" in seen_robot
            for denied in ("control/cmd_vel", "mission/goal", "events/sim_robot"):
                assert K + denied not in seen_robot, denied
            assert _keys(at_robot_clients) - {K + "plan/route"} == {"bridgenav/good/plan/route"}
            assert R + "control/cmd_vel" not in _keys(at_base)
            live_robot = net.live("robot")
            assert "route_planner" in live_robot and "sim_robot" not in live_robot
            assert "probe_robot" not in net.live("base")  # robot tokens stay on the robot
            assert strangers["good"].alive()
        print(f"\nsecure link test: {time.monotonic() - t0:.1f} s")
