"""The OPC UA server of the daemon: an address space that mirrors :meth:`ControlLoop.status`,
and methods that go through :meth:`ControlLoop.command` exactly as the operator socket does.

Layout (namespace :data:`NAMESPACE_URI`; ``docs/opcua.md`` has the full table)::

    Objects/Rtmd/State, Alive, FaultReason, Recipe, Segment, SegmentIndex, WaitingForOperator,
                 Paused, ReferenceC, PowerW, RunId, Cycle
    Objects/Rtmd/Readings/<sensor id>       C, StatusCode Bad for a failed or masked channel
    Objects/Rtmd/Duties/<heater id>         0..1
    Objects/Rtmd/Alarms/Codes, Messages, Count
    Objects/Rtmd/Cure/DegreeOfCure          0..1 (Bad when the plant reports none)
    Objects/Rtmd/ModelHealth/Nis, NisRatio, WhitenessQ, WhitenessRatio, Mismatch, Summary (Bad: none)
    Objects/Rtmd/LastCommand/Command, User, Accepted, Result
    Objects/Rtmd/StartRecipe(Name), Release(), Pause(), Resume(), Abort(), Ack(Code) -> Result

The variables are refreshed from ``loop.status()`` every ``opcua.update_period_wall_s`` by a task
of the event loop (a few dozen in-memory writes: it never waits on the station or the solver),
and once more after each method call. Security: only Basic256Sha256 with SignAndEncrypt is
offered, with the configured certificate; sessions log in with a user of the users file
(:mod:`rtmd.daemon.opcua_auth`), or anonymously when ``opcua.anonymous_read``. Reading, browsing
and subscribing need a session; calling a method needs a user whose role is in
:data:`~rtmd.daemon.opcua_auth.METHOD_ROLES`; nothing is writable. A refused command answers a Bad
StatusCode (``BadInvalidState`` when the loop's state refuses it, ``BadInvalidArgument`` for a bad
argument) with the loop's reason as the output
argument and in ``LastCommand/Result``; every call is logged with the user.

asyncua is imported only here, and this module only when ``opcua.enabled`` (``rtmd[opcua]``).
"""
from __future__ import annotations

import asyncio
import contextvars
import json
import logging
import math
from collections.abc import Callable
from typing import Any

import structlog
from asyncua import Server, ua
from asyncua.crypto.permission_rules import USER_TYPES, PermissionRuleset, User, UserRole

from rtmd.daemon.config import OpcuaConfig
from rtmd.daemon.control_socket import REFUSAL_ERRORS
from rtmd.daemon.opcua_auth import METHOD_ROLES, PasswordChecker, read_users
from rtmd.drivers.station import ChannelStatus
from rtmd.recipe import RecipeError

__all__ = ["NAMESPACE_URI", "ROOT", "METHODS", "OpcuaServer", "start_opcua"]

log = structlog.get_logger("rtmd.opcua")

#: URI of the rtmd namespace.
NAMESPACE_URI = "urn:rtmd"
#: Browse name of the object under Objects that holds everything.
ROOT = "Rtmd"
#: The methods: browse name -> (loop command, names of its String input arguments).
METHODS: dict[str, tuple[str, tuple[str, ...]]] = {
    "StartRecipe": ("start", ("Name",)),
    "Release": ("release", ()),
    "Pause": ("pause", ()),
    "Resume": ("resume", ()),
    "Abort": ("abort", ()),
    "Ack": ("ack", ("Code",)),
}
#: Numeric model-health nodes: browse name -> (key of ``status()["model_health"]``, i.e.
#: :meth:`rtmd.estimation.health.HealthStatus.as_dict`, and the node's description). A key the loop
#: does not give, or gives as None (NaN: window not full), leaves the node BadNoData.
MODEL_HEALTH: dict[str, tuple[str, str]] = {
    "Nis": ("nis", "normalized innovation squared of the last update (Bad: none)"),
    "NisRatio": ("nis_ratio",
                 "window NIS sum / its chi-square threshold; > 1: the model misses (Bad: window not full)"),
    "WhitenessQ": ("whiteness_q", "window Ljung-Box statistic of the innovations (Bad: window not full)"),
    "WhitenessRatio": ("whiteness_ratio",
                       "WhitenessQ / its chi-square threshold; > 1: correlated (Bad: window not full)"),
}
#: Level of asyncua's own loggers (at INFO it logs every request: the daemon's log would be mostly that).
ASYNCUA_LOG_LEVEL = logging.WARNING
#: Longest a server stop may take before it is abandoned, wall s (the heaters go off after it).
STOP_TIMEOUT_WALL_S = 5.0

_CALL = ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)
_WRITE = ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary)
#: The user of the request being processed (set by the ruleset, read by the method callbacks:
#: asyncua runs a request's permission check and its method in the same task, one after the other).
_CALLER: contextvars.ContextVar[User | None] = contextvars.ContextVar("rtmd_opcua_caller", default=None)

_GOOD = ua.StatusCode(ua.StatusCodes.Good)
_NO_DATA = ua.StatusCode(ua.StatusCodes.BadNoData)
_SENSOR_FAILURE = ua.StatusCode(ua.StatusCodes.BadSensorFailure)
_OUT_OF_SERVICE = ua.StatusCode(ua.StatusCodes.BadOutOfService)


class _Ruleset(PermissionRuleset):
    """Any session may read, browse and subscribe; only a method role may call; nobody may write."""

    def __init__(self) -> None:
        self._read = {ua.NodeId(t) for t in USER_TYPES} - {_CALL, _WRITE}

    def check_validity(self, user: User, action_type_id: ua.NodeId, body: Any) -> bool:
        """True when ``user`` may make a request of type ``action_type_id``."""
        if action_type_id == _CALL:
            _CALLER.set(user)
            return user.role == UserRole.User
        return action_type_id in self._read


class _UserManager:
    """asyncua user manager over the users file: method roles become ``UserRole.User``, viewers and
    anonymous sessions ``UserRole.Anonymous`` (read only)."""

    def __init__(self, checker: PasswordChecker | None, anonymous_read: bool) -> None:
        self.checker = checker
        self.anonymous_read = anonymous_read

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> User | None:
        """The session's user, or None to refuse the login."""
        if username is None:
            # an anonymous token (``certificate`` is the secure channel's: X509 identity tokens are not offered)
            return User(role=UserRole.Anonymous, name=None) if self.anonymous_read else None
        entry = self.checker.check(username, password) if self.checker is not None else None
        if entry is None:
            log.warning("opcua_login_refused", user=username)
            return None
        log.info("opcua_login", user=entry.name, role=entry.role)
        return User(role=UserRole.User if entry.role in METHOD_ROLES else UserRole.Anonymous, name=entry.name)


def _dv(value: Any, vtype: ua.VariantType, status: ua.StatusCode = _GOOD, *, array: bool = False) -> ua.DataValue:
    return ua.DataValue(ua.Variant(value, vtype, is_array=array), StatusCode=status)


def _num(v: Any) -> float | None:
    """``v`` as a finite float, or None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        return None
    return float(v)


def _model_health(loop: Any, status: dict[str, Any]) -> dict[str, Any] | None:
    """The loop's model-health figures if it exposes any (``status()["model_health"]`` or a
    ``model_health`` attribute or method), else None."""
    mh = status.get("model_health")
    if mh is None:
        mh = getattr(loop, "model_health", None)
        if callable(mh):
            try:
                mh = mh()
            except Exception:
                mh = None
    return mh if isinstance(mh, dict) else None


class OpcuaServer:
    """The OPC UA server over a running :class:`~rtmd.daemon.service.ControlLoop`.

    Parameters
    ----------
    cfg : the ``[opcua]`` section (enabled, paths resolved).
    loop : the control loop (``status``, ``command``, ``sensor_ids``, ``mold.heater_ids``, ``last_snapshot``).
    plant_time : the daemon's plant clock, s (the ``t_s`` of each command).
    """

    def __init__(self, cfg: OpcuaConfig, loop: Any, plant_time: Callable[[], float]) -> None:
        self.cfg = cfg
        self.loop = loop
        self.plant_time = plant_time
        self.server: Server | None = None
        self.idx = 0
        self.nodes: dict[str, Any] = {}
        self._roles: dict[str, str] = {}
        self._task: asyncio.Task[None] | None = None
        self._refresh_failed = False

    # ---- set-up ------------------------------------------------------------------
    async def start(self) -> None:
        """Build the address space and listen on ``cfg.endpoint``.

        Raises
        ------
        OSError
            The certificate, key or users file cannot be read, or the endpoint cannot be listened on.
        ValueError
            The users file is invalid (its path and line named).
        """
        cfg = self.cfg
        logging.getLogger("asyncua").setLevel(ASYNCUA_LOG_LEVEL)
        checker = None
        if cfg.users_file is not None:
            try:
                users = read_users(cfg.users_file)
            except OSError as err:
                raise ValueError(f"opcua.users_file {cfg.users_file}: cannot read: {err.strerror or err}") from None
            except ValueError as err:  # UsersFileError: its path and line
                raise ValueError(f"opcua.users_file: {err}") from None
            self._roles = {u.name: u.role for u in users.values()}
            checker = PasswordChecker(users)
        self.server = server = Server(user_manager=_UserManager(checker, cfg.anonymous_read))
        await server.init()
        server.set_endpoint(cfg.endpoint)
        server.set_server_name("rtmd")
        await server.set_application_uri(cfg.application_uri)
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt], permission_ruleset=_Ruleset())
        server.set_identity_tokens([ua.UserNameIdentityToken,
                                    *([ua.AnonymousIdentityToken] if cfg.anonymous_read else [])])
        for what, path, load in (("certificate", cfg.certificate, server.load_certificate),
                                 ("private_key", cfg.private_key, server.load_private_key)):
            try:
                await load(str(path))
            except OSError as err:
                raise ValueError(f"opcua.{what} {path}: cannot read: {err.strerror or err}") from None
            except Exception as err:
                raise ValueError(f"opcua.{what} {path}: not a usable PEM/DER {what.replace('_', ' ')} "
                                 f"({err})") from None
        self.idx = await server.register_namespace(NAMESPACE_URI)
        await self._build(server)
        await self.refresh()
        await server.start()
        self._task = asyncio.create_task(self._refresh_forever(), name="opcua_refresh")
        log.info("opcua_started", endpoint=cfg.endpoint, anonymous_read=cfg.anonymous_read,
                 users=len(self._roles), policy="Basic256Sha256 SignAndEncrypt")

    async def _build(self, server: Server) -> None:
        idx = self.idx
        root = await server.nodes.objects.add_object(ua.NodeId(ROOT, idx), ua.QualifiedName(ROOT, idx))
        V = ua.VariantType

        async def var(parent: Any, path: str, name: str, value: Any, vtype: ua.VariantType, desc: str,
                      *, array: bool = False) -> None:
            node = await parent.add_variable(ua.NodeId(path, idx), ua.QualifiedName(name, idx),
                                             ua.Variant(value, vtype, is_array=array), varianttype=vtype)
            if array:
                await node.write_value_rank(1)
                await node.write_array_dimensions([0])
            await node.write_attribute(ua.AttributeIds.Description,
                                       ua.DataValue(ua.Variant(ua.LocalizedText(desc), V.LocalizedText)))
            self.nodes[path] = node

        async def folder(name: str) -> Any:
            return await root.add_object(ua.NodeId(f"{ROOT}.{name}", idx), ua.QualifiedName(name, idx))

        for name, vtype, value, desc in (
                ("State", V.String, "", "operating mode: waiting_for_station, idle, auto, manual, fault"),
                ("Alive", V.Boolean, False, "the control cycle is alive"),
                ("FaultReason", V.String, "", "why the loop is latched in fault (empty: not in fault)"),
                ("Recipe", V.String, "", "recipe of the active run (empty: no run)"),
                ("Segment", V.String, "", "name of the recipe segment running (empty: no run)"),
                ("SegmentIndex", V.Int32, -1, "index of the recipe segment running (-1: no run)"),
                ("WaitingForOperator", V.Boolean, False, "the recipe waits for Release"),
                ("Paused", V.Boolean, False, "the recipe is paused"),
                ("ReferenceC", V.Double, 0.0, "reference temperature of the recipe, C (Bad: no run)"),
                ("PowerW", V.Double, 0.0, "total heater power commanded, W"),
                ("RunId", V.Int64, 0, "records run id (Bad: no run)"),
                ("Cycle", V.Int64, 0, "control cycles of the run")):
            await var(root, f"{ROOT}.{name}", name, value, vtype, desc)
        readings = await folder("Readings")
        for sid in self.loop.sensor_ids:
            await var(readings, f"{ROOT}.Readings.{sid}", sid, math.nan, V.Double,
                      f"thermocouple {sid}, C (BadSensorFailure: the station reports it failed; "
                      "BadOutOfService: masked by the daemon)")
        duties = await folder("Duties")
        for hid in self.loop.mold.heater_ids:
            await var(duties, f"{ROOT}.Duties.{hid}", hid, 0.0, V.Double, f"heater {hid} duty commanded, 0..1")
        alarms = await folder("Alarms")
        await var(alarms, f"{ROOT}.Alarms.Codes", "Codes", [], V.String, "active alarm codes", array=True)
        await var(alarms, f"{ROOT}.Alarms.Messages", "Messages", [], V.String,
                  "active alarm messages, in the order of Codes", array=True)
        await var(alarms, f"{ROOT}.Alarms.Count", "Count", 0, V.UInt32, "number of active alarms")
        cure = await folder("Cure")
        await var(cure, f"{ROOT}.Cure.DegreeOfCure", "DegreeOfCure", 0.0, V.Double,
                  "degree of cure the plant reports, 0..1 (Bad: none reported)")
        health = await folder("ModelHealth")
        for name, (_key, desc) in MODEL_HEALTH.items():
            await var(health, f"{ROOT}.ModelHealth.{name}", name, 0.0, V.Double, desc)
        await var(health, f"{ROOT}.ModelHealth.Mismatch", "Mismatch", False, V.Boolean,
                  "a full window whose NIS ratio is above the allowance: re-commission (Bad: not exposed)")
        await var(health, f"{ROOT}.ModelHealth.Summary", "Summary", "", V.String,
                  "every model-health figure the loop exposes, JSON (Bad: none)")
        last = await folder("LastCommand")
        for name, vtype, value, desc in (("Command", V.String, "", "method last called"),
                                         ("User", V.String, "", "OPC UA user who called it"),
                                         ("Accepted", V.Boolean, False, "the loop accepted it"),
                                         ("Result", V.String, "", "the loop's answer (JSON) or its refusal")):
            await var(last, f"{ROOT}.LastCommand.{name}", name, value, vtype, desc)
        out = ua.Argument(Name="Result", DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1,
                          Description=ua.LocalizedText("the loop's answer (JSON) or the reason of a refusal"))
        for mname, (cmd, inputs) in METHODS.items():
            args = [ua.Argument(Name=a, DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1) for a in inputs]
            await root.add_method(ua.NodeId(f"{ROOT}.{mname}", idx), ua.QualifiedName(mname, idx),
                                  self._method(mname, cmd, inputs), args, [out])

    # ---- values ------------------------------------------------------------------
    async def _set(self, path: str, dv: ua.DataValue) -> None:
        assert self.server is not None
        await self.server.write_attribute_value(self.nodes[path].nodeid, dv)

    async def refresh(self) -> None:
        """Copy the loop's status into the variables (in memory; no I/O)."""
        loop, V, R = self.loop, ua.VariantType, ROOT
        st = loop.status(self.plant_time())
        s = {
            "State": _dv(str(st["mode"]), V.String), "Alive": _dv(bool(st["alive"]), V.Boolean),
            "FaultReason": _dv(str(st.get("fault_reason") or ""), V.String),
            "Recipe": _dv(st.get("recipe") or "", V.String), "Segment": _dv(st.get("segment") or "", V.String),
            "SegmentIndex": _dv(-1 if st.get("segment_index") is None else int(st["segment_index"]), V.Int32),
            "WaitingForOperator": _dv(bool(st.get("waiting_for_operator")), V.Boolean),
            "Paused": _dv(bool(st.get("paused")), V.Boolean),
            "PowerW": _dv(float(st.get("power_w") or 0.0), V.Double),
            "Cycle": _dv(int(st.get("cycle") or 0), V.Int64),
        }
        ref = _num(st.get("reference_c"))
        s["ReferenceC"] = _dv(0.0, V.Double, _NO_DATA) if ref is None else _dv(ref, V.Double)
        run = st.get("run_id")
        s["RunId"] = _dv(0, V.Int64, _NO_DATA) if run is None else _dv(int(run), V.Int64)
        for name, dv in s.items():
            await self._set(f"{R}.{name}", dv)
        snap = getattr(loop, "last_snapshot", None)
        masked = set(st.get("masked_sensors") or ())
        for i, sid in enumerate(loop.sensor_ids):
            value = _num((st.get("readings_c") or {}).get(sid))
            if snap is None or value is None and snap.status[i] == ChannelStatus.OK:
                code = _NO_DATA
            elif snap.status[i] != ChannelStatus.OK:
                code = _SENSOR_FAILURE
            elif sid in masked:
                code = _OUT_OF_SERVICE
            else:
                code = _GOOD
            await self._set(f"{R}.Readings.{sid}", _dv(math.nan if value is None else value, V.Double, code))
        for hid, d in (st.get("duties") or {}).items():
            await self._set(f"{R}.Duties.{hid}", _dv(float(d), V.Double))
        alarms = dict(st.get("alarms") or {})
        codes = sorted(alarms)
        await self._set(f"{R}.Alarms.Codes", _dv(codes, V.String, array=True))
        await self._set(f"{R}.Alarms.Messages", _dv([str(alarms[c]) for c in codes], V.String, array=True))
        await self._set(f"{R}.Alarms.Count", _dv(len(codes), V.UInt32))
        cure = _num(None if snap is None else (getattr(snap, "extra", None) or {}).get("degree_of_cure"))
        await self._set(f"{R}.Cure.DegreeOfCure", _dv(0.0, V.Double, _NO_DATA) if cure is None else _dv(cure, V.Double))
        mh = _model_health(loop, st)
        for name, (key, _desc) in MODEL_HEALTH.items():
            v = _num(None if mh is None else mh.get(key))
            await self._set(f"{R}.ModelHealth.{name}", _dv(0.0, V.Double, _NO_DATA) if v is None else _dv(v, V.Double))
        mm = None if mh is None else mh.get("mismatch")
        await self._set(f"{R}.ModelHealth.Mismatch", _dv(bool(mm), V.Boolean) if isinstance(mm, bool) else
                        _dv(False, V.Boolean, _NO_DATA))
        await self._set(f"{R}.ModelHealth.Summary", _dv("", V.String, _NO_DATA) if mh is None else
                        _dv(json.dumps(mh, default=str, sort_keys=True), V.String))

    async def _refresh_forever(self) -> None:
        while True:
            await asyncio.sleep(self.cfg.update_period_wall_s)
            try:
                await self.refresh()
                if self._refresh_failed:
                    log.info("opcua_refresh_recovered")
                self._refresh_failed = False
            except Exception as err:
                if not self._refresh_failed:
                    log.error("opcua_refresh_failed", error=f"{type(err).__name__}: {err}")
                self._refresh_failed = True

    # ---- methods -----------------------------------------------------------------
    def _method(self, mname: str, cmd: str, inputs: tuple[str, ...]) -> Callable[..., Any]:
        async def call(parent: ua.NodeId, *variants: ua.Variant) -> ua.CallMethodResult:
            return await self.call(mname, cmd, inputs, [v.Value for v in variants])
        return call

    async def call(self, mname: str, cmd: str, inputs: tuple[str, ...], values: list[Any]) -> ua.CallMethodResult:
        """Run method ``mname`` as loop command ``cmd`` for the calling user; the result carries a
        StatusCode and the answer (JSON) or the refusal as its one output argument."""
        user = _CALLER.get()
        name = None if user is None else user.name
        role = self._roles.get(name or "")
        res = ua.CallMethodResult()
        if role not in METHOD_ROLES:  # the ruleset refuses first; this is the second lock
            log.warning("opcua_command_refused", method=mname, user=name, reason="no method role")
            return self._answer(res, ua.StatusCodes.BadUserAccessDenied, f"{mname}: user {name} may not call methods")
        if len(values) != len(inputs) or not all(isinstance(v, str) for v in values):
            return self._answer(res, ua.StatusCodes.BadInvalidArgument,
                                f"{mname} takes {len(inputs)} String argument(s) {', '.join(inputs)}")
        args: dict[str, Any] = {"start": lambda: {"recipe": values[0]},
                                "ack": lambda: {"code": values[0]},
                                "abort": lambda: {"reason": f"OPC UA abort by {name}"}}.get(cmd, dict)()
        log.info("opcua_command", method=mname, cmd=cmd, args=args, user=name, role=role)
        try:
            # the loop's own operator_command line carries the OPC UA user too (structlog contextvars)
            with structlog.contextvars.bound_contextvars(opcua_user=name, opcua_role=role):
                answer = await self.loop.command(cmd, args, self.plant_time())
        except REFUSAL_ERRORS as err:
            code = ua.StatusCodes.BadInvalidState if isinstance(err, (RuntimeError, RecipeError)) \
                else ua.StatusCodes.BadInvalidArgument
            log.info("opcua_command_refused", method=mname, cmd=cmd, user=name, reason=str(err))
            await self._last(mname, name, False, str(err))
            return self._answer(res, code, str(err))
        except Exception as err:
            log.error("opcua_command_failed", method=mname, cmd=cmd, user=name, error=f"{type(err).__name__}: {err}")
            await self._last(mname, name, False, f"internal error: {type(err).__name__}: {err}")
            return self._answer(res, ua.StatusCodes.BadInternalError, f"internal error: {type(err).__name__}: {err}")
        text = json.dumps(answer, default=str, sort_keys=True)
        await self._last(mname, name, True, text)
        try:
            await self.refresh()
        except Exception:
            pass
        return self._answer(res, ua.StatusCodes.Good, text)

    @staticmethod
    def _answer(res: ua.CallMethodResult, code: int, text: str) -> ua.CallMethodResult:
        res.StatusCode = ua.StatusCode(code)
        res.OutputArguments = [ua.Variant(text, ua.VariantType.String)]
        return res

    async def _last(self, mname: str, user: str | None, ok: bool, text: str) -> None:
        V = ua.VariantType
        for key, dv in (("Command", _dv(mname, V.String)), ("User", _dv(user or "", V.String)),
                        ("Accepted", _dv(ok, V.Boolean)), ("Result", _dv(text, V.String))):
            await self._set(f"{ROOT}.LastCommand.{key}", dv)

    # ---- stop --------------------------------------------------------------------
    async def stop(self) -> None:
        """Stop refreshing and close the server (bounded by :data:`STOP_TIMEOUT_WALL_S`); never raises."""
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
            self._task = None
        if self.server is not None:
            try:
                await asyncio.wait_for(self.server.stop(), STOP_TIMEOUT_WALL_S)
            except Exception as err:
                log.error("opcua_stop_failed", error=f"{type(err).__name__}: {err}")
            self.server = None
            log.info("opcua_stopped")


async def start_opcua(cfg: OpcuaConfig, loop: Any, plant_time: Callable[[], float]) -> OpcuaServer:
    """Start the OPC UA server of ``cfg`` over ``loop`` (``Daemon._listen``).

    Raises
    ------
    rtmd.daemon.service.StartupError
        :data:`~rtmd.daemon.exit_codes.EXIT_LISTEN_FAILED` naming the endpoint or the file and the error.
    """
    from rtmd.daemon.exit_codes import EXIT_LISTEN_FAILED
    from rtmd.daemon.service import StartupError

    srv = OpcuaServer(cfg, loop, plant_time)
    try:
        await srv.start()
    except (OSError, ValueError) as err:
        await srv.stop()
        where = getattr(err, "filename", None)
        why = f"{err.strerror} ({where})" if isinstance(err, OSError) and err.strerror and where else str(err)
        raise StartupError(EXIT_LISTEN_FAILED, f"opcua {cfg.endpoint}: cannot start: {why}") from None
    return srv
