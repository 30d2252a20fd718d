"""The OPC UA server against a running bench daemon, with an asyncua client over Basic256Sha256."""
from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("asyncua")

from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from rtmd.daemon.config import ConfigError, parse_config
from rtmd.daemon.exit_codes import EXIT_LISTEN_FAILED
from rtmd.daemon.opcua import METHODS, NAMESPACE_URI, ROOT
from rtmd.daemon.opcua_auth import add_user, make_certificate
from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import Daemon, StartupError
from rtmd.drivers.sim import SimStation, build_station_model
from tests.daemon.conftest import TEST_PLANT_CYCLES, make_config, warm_model

#: Plant seconds per wall second: Ts = 200 s is 2 s of wall time.
TIME_SCALE = 100.0
#: Station watchdog, plant s (1 s of wall time).
WATCHDOG_S = 100.0
#: Longest wall time a test waits for something the daemon does within a few seconds, s.
WAIT_WALL_S = 30.0
#: Users of the tests: name -> (role, password).
USERS = {"olga": ("operator", "operator-pass-1"), "vic": ("viewer", "viewer-pass-1")}
CLIENT_URI = "urn:rtmd:test-client"

# A run that waits for the operator first: Release moves it to the ramp (37 plant min: 22 wall s at TIME_SCALE).
WAIT_FIRST_TOML = """
name = "wait_first"
[[segments]]
kind = "wait_for_operator"
name = "load"
[[segments]]
kind = "ramp"
name = "ramp"
target_c = 60.0
rate_c_per_min = 1.0
[[segments]]
kind = "hold"
name = "hold"
duration_s = 1000.0
[[segments]]
kind = "end"
action = "heaters_off"
"""


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Server and client certificates and a users file (made once for the module)."""
    d = tmp_path_factory.mktemp("opcua")
    cert, key = make_certificate(d / "server")
    ccert, ckey = make_certificate(d / "client", application_uri=CLIENT_URI, common_name="test-client")
    users = d / "users"
    for name, (role, pw) in USERS.items():
        add_user(users, name, role, pw)
    return {"cert": cert, "key": key, "client_cert": ccert, "client_key": ckey, "users": users}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench(tmp_path: Path, creds: dict[str, Path], **opcua: Any) -> tuple[Any, Any, SimStation, str]:
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "wait_first.toml").write_text(WAIT_FIRST_TOML)
    url = f"opc.tcp://127.0.0.1:{free_port()}"
    section = {"enabled": True, "endpoint": url, "certificate": str(creds["cert"]), "private_key": str(creds["key"]),
               "users_file": str(creds["users"]), "anonymous_read": True, "update_period_wall_s": 0.2, **opcua}
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S}, recipes={"directory": str(recipes)},
                      opcua=section)
    model = warm_model(build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES))
    return cfg, model, SimStation(model, watchdog_timeout_s=WATCHDOG_S, time_scale=TIME_SCALE), url


async def client_for(url: str, creds: dict[str, Path], user: str | None) -> Client:
    c = Client(url)
    c.application_uri = CLIENT_URI
    await c.set_security(SecurityPolicyBasic256Sha256, str(creds["client_cert"]), str(creds["client_key"]),
                         mode=ua.MessageSecurityMode.SignAndEncrypt)
    if user is not None:
        c.set_user(user)
        c.set_password(USERS[user][1] if user in USERS else "wrong-password")
    return c


async def until(pred: Any, what: str) -> None:
    """Wait (event-loop friendly) until ``pred()`` is true; fail naming ``what`` after WAIT_WALL_S."""
    for _ in range(int(WAIT_WALL_S / 0.05)):
        if pred():
            return
        await asyncio.sleep(0.05)
    raise AssertionError(f"not within {WAIT_WALL_S} s: {what}")


async def call(client: Client, method: str, *args: str) -> ua.CallMethodResult:
    """Call ``Rtmd.<method>`` and return the raw result (a Bad status is returned, not raised; a
    request the server refuses as a whole, a ServiceFault, comes back as a result of that status)."""
    idx = await client.get_namespace_index(NAMESPACE_URI)
    req = ua.CallMethodRequest()
    req.ObjectId = ua.NodeId(ROOT, idx)
    req.MethodId = ua.NodeId(f"{ROOT}.{method}", idx)
    req.InputArguments = [ua.Variant(a, ua.VariantType.String) for a in args]
    try:
        return (await client.uaclient.call([req]))[0]
    except ua.UaStatusCodeError as err:
        return ua.CallMethodResult(StatusCode=ua.StatusCode(err.code))


class Changes:
    """Subscription handler: every value a monitored node reported, by node id string."""

    def __init__(self) -> None:
        self.values: dict[str, list[Any]] = {}

    def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
        self.values.setdefault(node.nodeid.Identifier, []).append(val)


def test_opcua_server_mirrors_the_daemon_and_runs_commands_for_operators_only(tmp_path: Path, components,
                                                                            creds) -> None:
    cfg, model, station, url = bench(tmp_path, creds)
    out: dict[str, Any] = {}

    async def main() -> int:
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components)
        task = asyncio.create_task(daemon.run())
        await until(lambda: daemon.opcua is not None and daemon.loop.mode == "idle" and daemon.jobs, "daemon up")
        await daemon.opcua.refresh()  # the variables show the idle loop from here on
        op = await client_for(url, creds, "olga")
        async with op:
            idx = await op.get_namespace_index(NAMESPACE_URI)

            def node(p: str) -> Any:
                return op.get_node(ua.NodeId(f"{ROOT}.{p}", idx))

            root = op.get_node(ua.NodeId(ROOT, idx))
            out["children"] = {(await c.read_browse_name()).Name for c in await root.get_children()}
            out["readings"] = [(await c.read_browse_name()).Name for c in await node("Readings").get_children()]
            out["duties"] = [(await c.read_browse_name()).Name for c in await node("Duties").get_children()]
            out["idle_state"] = await node("State").read_value()
            out["idle_ref"] = await node("ReferenceC").read_data_value(raise_on_bad_status=False)
            t1 = await node("Readings.T1").read_data_value()
            out["t1"] = (t1.Value.Value, daemon.loop.last_snapshot.temperatures_c[0])

            res = await call(op, "StartRecipe", "wait_first")
            assert res.StatusCode.is_good(), res.OutputArguments
            await until(lambda: daemon.loop.runner is not None, "run started")
            out["running"] = {k: await node(k).read_value()
                              for k in ("State", "Recipe", "Segment", "WaitingForOperator", "ReferenceC")}
            out["ref_loop"] = daemon.loop.status(daemon.plant_time())["reference_c"]

            changes = Changes()
            sub = await op.create_subscription(100, changes)
            await sub.subscribe_data_change([node("Cycle"), node("Readings.T1")])
            await until(lambda: len(set(changes.values.get(f"{ROOT}.Cycle", []))) >= 2, "Cycle changes")
            out["cycles"] = changes.values[f"{ROOT}.Cycle"]
            out["t1_notified"] = changes.values.get(f"{ROOT}.Readings.T1", [])
            await sub.delete()

            res = await call(op, "Release")
            out["release"] = res.StatusCode
            out["after_release"] = daemon.loop.status(daemon.plant_time())
            out["segment_node"] = await node("Segment").read_value()
            res = await call(op, "Release")  # not waiting any more: the loop refuses
            out["release2"] = (res.StatusCode, res.OutputArguments[0].Value)
            out["last"] = {k: await node(f"LastCommand.{k}").read_value() for k in ("Command", "User", "Accepted",
                                                                                   "Result")}
            res = await call(op, "Ack", "no_such_alarm")
            out["ack"] = (res.StatusCode, res.OutputArguments[0].Value)
        anon = await client_for(url, creds, None)
        async with anon:
            idx = await anon.get_namespace_index(NAMESPACE_URI)
            out["anon_state"] = await anon.get_node(ua.NodeId(f"{ROOT}.State", idx)).read_value()
            seg = daemon.loop.status(daemon.plant_time())["segment"]
            out["anon_pause"] = (await call(anon, "Pause")).StatusCode
            out["anon_paused"] = daemon.loop.status(daemon.plant_time())["paused"], seg
        viewer = await client_for(url, creds, "vic")
        async with viewer:
            out["viewer_abort"] = (await call(viewer, "Abort")).StatusCode
            out["viewer_mode"] = daemon.loop.mode
        async with await client_for(url, creds, "olga") as op:
            idx = await op.get_namespace_index(NAMESPACE_URI)
            for m in ("Pause", "Resume"):
                out[m] = ((await call(op, m)).StatusCode, daemon.loop.status(daemon.plant_time())["paused"],
                          await op.get_node(ua.NodeId(f"{ROOT}.Paused", idx)).read_value())
            out["Abort"] = ((await call(op, "Abort")).StatusCode, daemon.loop.mode,
                            await op.get_node(ua.NodeId(f"{ROOT}.State", idx)).read_value())
        bad = await client_for(url, creds, "olga-wrong")
        bad.set_user("olga")
        try:
            async with bad:
                out["wrong_password"] = "connected"
        except ua.UaStatusCodeError as err:
            out["wrong_password"] = type(err).__name__
        daemon.request_stop("test over")
        return await asyncio.wait_for(task, timeout=20.0)

    rc = asyncio.run(main())
    assert rc == 0
    assert {"State", "Recipe", "Segment", "ReferenceC", "Readings", "Duties", "Alarms", "Cure", "ModelHealth",
            "LastCommand", *METHODS} <= out["children"]
    assert out["readings"] == [f"T{k}" for k in range(1, 15)]
    assert len(out["duties"]) == 20
    assert out["idle_state"] == "idle" and out["idle_ref"].StatusCode.is_bad()  # no run: no reference
    assert out["t1"][0] == pytest.approx(out["t1"][1], abs=0.5)  # the station's reading (refreshed each 0.2 s)
    r = out["running"]
    assert r["State"] == "auto" and r["Recipe"] == "wait_first" and r["Segment"] == "load" and r["WaitingForOperator"]
    assert r["ReferenceC"] == pytest.approx(out["ref_loop"])
    assert out["cycles"] == sorted(out["cycles"]) and len(set(out["cycles"])) >= 2  # counts up, as notified
    assert out["t1_notified"] and all(20.0 < v < 30.0 for v in out["t1_notified"])  # the reading, in C
    assert out["release"].is_good()
    assert not out["after_release"]["waiting_for_operator"] and out["after_release"]["segment"] == "ramp"
    assert out["segment_node"] == "ramp"
    code, reason = out["release2"]
    assert code.value == ua.StatusCodes.BadInvalidState and "not waiting for the operator" in reason
    assert out["last"] == {"Command": "Release", "User": "olga", "Accepted": False, "Result": reason}
    assert out["ack"][0].is_bad() and out["ack"][1]
    assert out["anon_state"] == "auto"
    assert out["anon_pause"].value == ua.StatusCodes.BadUserAccessDenied and out["anon_paused"][0] is False
    assert out["viewer_abort"].value == ua.StatusCodes.BadUserAccessDenied and out["viewer_mode"] == "auto"
    assert out["wrong_password"] == "BadUserAccessDenied"
    assert out["Pause"][0].is_good() and out["Pause"][1:] == (True, True)
    assert out["Resume"][0].is_good() and out["Resume"][1:] == (False, False)
    assert out["Abort"][0].is_good() and out["Abort"][1:] == ("idle", "idle")
    run = RecordsReader(cfg.records.path).run(-1)
    assert (run.recipe, run.status, run.reason) == ("wait_first", "aborted", "OPC UA abort by olga")
    assert not model.enabled and np.all(model.duty_counts == 0)  # stopped: heaters off


def test_without_anonymous_read_a_client_without_user_is_refused(tmp_path: Path, components, creds) -> None:
    cfg, model, station, url = bench(tmp_path, creds, anonymous_read=False)

    async def main() -> tuple[str, str]:
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components)
        task = asyncio.create_task(daemon.run())
        await until(lambda: daemon.opcua is not None and daemon.loop.mode == "idle" and daemon.jobs, "daemon up")
        await daemon.opcua.refresh()
        try:
            async with await client_for(url, creds, None):
                anon = "connected"
        except ua.UaStatusCodeError as err:
            anon = type(err).__name__
        async with await client_for(url, creds, "vic") as c:
            idx = await c.get_namespace_index(NAMESPACE_URI)
            state = await c.get_node(ua.NodeId(f"{ROOT}.State", idx)).read_value()
        daemon.request_stop("test over")
        assert await asyncio.wait_for(task, timeout=20.0) == 0
        return anon, state

    anon, state = asyncio.run(main())
    assert anon == "BadIdentityTokenRejected"
    assert state == "idle"


def test_disabled_opcua_starts_no_server(tmp_path: Path, components, creds) -> None:
    cfg, model, station, url = bench(tmp_path, creds, enabled=False)
    port = int(url.rsplit(":", 1)[1])

    async def main() -> tuple[Any, bool]:
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components)
        task = asyncio.create_task(daemon.run())
        await until(lambda: daemon.server is not None and daemon.loop.last_snapshot is not None, "daemon up")
        try:
            _, w = await asyncio.open_connection("127.0.0.1", port)
            w.close()
            listening = True
        except OSError:
            listening = False
        daemon.request_stop("test over")
        assert await asyncio.wait_for(task, timeout=20.0) == 0
        return daemon.opcua, listening

    srv, listening = asyncio.run(main())
    assert srv is None and not listening


@pytest.mark.parametrize("key, content, why", [
    ("certificate", "not a certificate\n", "not a usable PEM/DER certificate"),
    ("private_key", None, "cannot read: No such file or directory"),
    ("users_file", "olga:operator\n", "expected NAME:ROLE:HASH"),
])
def test_an_unusable_credentials_file_stops_the_start_naming_it(tmp_path: Path, components, creds, key: str,
                                                                 content: str | None, why: str) -> None:
    bad = tmp_path / "bad.pem"
    if content is not None:
        bad.write_text(content)
    cfg, model, station, url = bench(tmp_path, creds, **{key: str(bad)})

    async def main() -> None:
        await Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components).run()

    with pytest.raises(StartupError) as exc:
        asyncio.run(main())
    msg = str(exc.value)
    assert exc.value.exit_code == EXIT_LISTEN_FAILED and f"opcua.{key}" in msg and str(bad) in msg and why in msg, msg
    assert not model.enabled


def test_enabled_without_asyncua_is_a_config_error_naming_the_extra(tmp_path: Path, creds, monkeypatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "asyncua" else real(name, *a))
    with pytest.raises(ConfigError, match=r"opcua\.enabled: .*asyncua.*rtmd\[opcua\]"):
        parse_config({"opcua": {"enabled": True, "certificate": str(creds["cert"]),
                                "private_key": str(creds["key"]), "users_file": str(creds["users"])}})


def test_the_daemon_imports_no_asyncua() -> None:
    code = ("import sys, rtmd.daemon.service, rtmd.daemon.config, rtmd.cli; rtmd.cli.build_parser(); "
            "print('asyncua' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


class FakeLoop:
    """A loop's status with a failed channel (T2), a masked one (T3), a cure and model health."""

    sensor_ids = [f"T{k}" for k in range(1, 15)]
    mold = type("M", (), {"heater_ids": [f"H{k}" for k in range(1, 21)]})()

    def __init__(self) -> None:
        from rtmd.drivers.station import ChannelStatus

        status = [ChannelStatus.OK] * 14
        status[1] = ChannelStatus.OPEN
        self.last_snapshot = type("S", (), {"status": tuple(status), "extra": {"degree_of_cure": 0.42}})()
        self.model_health = lambda: {"nis": 5.5, "nis_ratio": None, "whiteness_q": 12.0, "whiteness_ratio": 0.9,
                                     "mismatch": False, "nis_dof": 6}

    def status(self, t_s: float) -> dict[str, Any]:
        readings = {s: 20.0 + k for k, s in enumerate(self.sensor_ids)}
        readings["T2"] = float("nan")
        return {"mode": "fault", "alive": True, "fault_reason": "overtemp", "recipe": None, "segment": None,
                "segment_index": None, "reference_c": None, "readings_c": readings, "masked_sensors": ["T3"],
                "duties": {h: 0.05 * k for k, h in enumerate(self.mold.heater_ids)}, "power_w": 0.0, "run_id": None,
                "cycle": 0, "alarms": {"overtemp": "T1 above 180 C", "b_code": "second"}}

    async def command(self, cmd: str, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        raise AssertionError("not called")


def test_refresh_maps_channel_status_alarms_cure_and_model_health(tmp_path: Path, creds) -> None:
    from rtmd.daemon.opcua import OpcuaServer

    cfg = parse_config({"opcua": {"enabled": True, "endpoint": f"opc.tcp://127.0.0.1:{free_port()}",
                                  "certificate": str(creds["cert"]), "private_key": str(creds["key"]),
                                  "users_file": str(creds["users"])}})

    async def main() -> dict[str, ua.DataValue]:
        srv = OpcuaServer(cfg.opcua, FakeLoop(), lambda: 0.0)
        await srv.start()
        try:
            return {p: await n.read_data_value(raise_on_bad_status=False) for p, n in srv.nodes.items()}
        finally:
            await srv.stop()

    dv = asyncio.run(main())
    code = {p: v.StatusCode.value for p, v in dv.items()}
    val = {p: v.Value.Value for p, v in dv.items()}
    S = ua.StatusCodes
    assert code["Rtmd.Readings.T1"] == S.Good and val["Rtmd.Readings.T1"] == 20.0
    assert code["Rtmd.Readings.T2"] == S.BadSensorFailure and code["Rtmd.Readings.T3"] == S.BadOutOfService
    assert val["Rtmd.Readings.T14"] == 33.0 and val["Rtmd.Duties.H20"] == pytest.approx(0.95)
    assert (val["Rtmd.State"], val["Rtmd.FaultReason"], val["Rtmd.Recipe"], val["Rtmd.SegmentIndex"]) == \
        ("fault", "overtemp", "", -1)
    assert code["Rtmd.ReferenceC"] == S.BadNoData and code["Rtmd.RunId"] == S.BadNoData
    assert val["Rtmd.Alarms.Codes"] == ["b_code", "overtemp"] and val["Rtmd.Alarms.Messages"] == \
        ["second", "T1 above 180 C"] and val["Rtmd.Alarms.Count"] == 2
    assert val["Rtmd.Cure.DegreeOfCure"] == 0.42 and code["Rtmd.Cure.DegreeOfCure"] == S.Good
    assert (val["Rtmd.ModelHealth.Nis"], val["Rtmd.ModelHealth.WhitenessQ"], val["Rtmd.ModelHealth.WhitenessRatio"]) \
        == (5.5, 12.0, 0.9)
    assert code["Rtmd.ModelHealth.NisRatio"] == S.BadNoData  # None: the window is not full yet
    assert val["Rtmd.ModelHealth.Mismatch"] is False and code["Rtmd.ModelHealth.Mismatch"] == S.Good
    assert '"nis_dof": 6' in val["Rtmd.ModelHealth.Summary"]
