"""The zenoh bus of a fleet: publishers, queryables and operator commands.

Keys (docs/supervision.md), under ``mavform/<fleet>/``:

- ``vehicle/<sysid>/state``, ``formation``, ``events``: JSON payloads of
  :mod:`mavform.supervision.schema`, published by the manager;
- ``config``, ``metrics``: queryables answering the running scenario and the
  metrics so far;
- ``command``: a queryable; an operator's ``get`` carries a
  :mod:`mavform.supervision.commands` command as its payload and receives one
  :class:`~mavform.supervision.commands.CommandResult` as the reply. The query is held
  until the manager calls :meth:`FleetBus.answer` (or refused at once).
- ``mavlink/<sysid>/rx`` and ``.../tx``: raw MAVLink frames (:mod:`mavform.supervision.bridge`).

Embedded default: a peer session listening on ``tcp/127.0.0.1:7447`` with
multicast and gossip scouting off, so nothing leaves loopback.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import zenoh

from mavform.supervision.commands import (
    CommandAuthenticator,
    CommandError,
    CommandRefused,
    CommandResult,
    OperatorCommand,
    encode_command,
    peek_command_id,
)
from mavform.supervision.schema import (
    SCHEMA_CONFIG,
    SCHEMA_EVENT,
    SCHEMA_FORMATION,
    SCHEMA_METRICS,
    SCHEMA_STATE,
    BusSchemaError,
    check_fleet_name,
    encode_payload,
    normalise,
    with_schema,
)
from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.errors import MavformError

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the embedded default peer listens and where clients connect."""
_JSON = zenoh.Encoding.APPLICATION_JSON


class BusError(MavformError, RuntimeError):
    """The zenoh session could not be opened or configured."""


@dataclass(frozen=True)
class BusConfig:
    """How to open the zenoh session (``--zenoh-listen/-connect/-config``)."""

    mode: str = "peer"
    """Zenoh mode: ``peer``, ``client`` or ``router``."""
    listen: tuple[str, ...] | None = None
    """Endpoints to listen on; None = :data:`DEFAULT_ENDPOINT` (unless a config file is given)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (a router, another peer)."""
    config_file: str | None = None
    """A zenoh JSON5 config file, applied first; the fields above override it."""
    multicast_scouting: bool = False
    """Zenoh multicast scouting; off by default so nothing leaves loopback."""
    publish_rate_hz: float = 10.0
    """Rate at which the manager publishes state and formation."""
    command_key: bytes | None = None
    """The manager's 32-byte key; with it, every command needs a valid HMAC."""
    command_max_age_s: float = 30.0
    """Replay window: commands whose timestamp is further off are refused."""
    answer_timeout_s: float = 5.0
    """A command not answered by the manager within this is answered ``failed``."""
    connect_wait_s: float = 30.0
    """Client mode: how long to keep retrying while no endpoint answers yet."""
    lossless: bool = False
    """Publish state, formation and events with congestion control BLOCK: a put
    waits for room in the transmit queue instead of dropping the sample, so a
    subscriber sees every step. For lockstep runs, whose simulation time does
    not run on the wall clock (a slow subscriber slows the run; zenoh closes a
    link blocked for 5 s). False (DROP, for real time): a stalled subscriber
    never stalls the loop, and loses samples instead."""
    admin_space: bool = False
    """Serve the session's zenoh admin space (read only), so that the endpoints it
    listens on can be read back (:func:`listening_endpoints`: a port bound at 0)."""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise BusError(f"zenoh mode must be peer, client or router, not {self.mode!r}")
        if not self.publish_rate_hz > 0.0:
            raise BusError("publish_rate_hz must be positive")


def connecting(endpoints: Sequence[str], **fields: Any) -> BusConfig:
    """A client of ``endpoints`` (watch, operator, bridge).

    Client, not peer: a zenoh 1.x router forwards between its clients and
    peers but not between two peers (it expects them to meet directly), so
    anything that reaches the fleet through ``mavform router`` is a client.
    """
    return BusConfig(mode="client", listen=(), connect=tuple(endpoints), **fields)


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """Build the :class:`zenoh.Config` for ``config``; raise :class:`BusError` on a bad one."""
    try:
        if config.config_file is not None:
            zc = zenoh.Config.from_file(config.config_file)
        else:
            zc = zenoh.Config()
        zc.insert_json5("mode", json.dumps(config.mode))
        zc.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
        zc.insert_json5("scouting/gossip/enabled", "false")
        listen = config.listen
        if listen is None and config.config_file is None:
            listen = (DEFAULT_ENDPOINT,) if config.mode != "client" else ()
        if listen is not None:
            zc.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if config.connect or config.config_file is None:
            zc.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
        if config.admin_space:
            zc.insert_json5("adminspace/enabled", "true")
            zc.insert_json5("adminspace/permissions", "{read: true, write: false}")
        if config.mode == "peer" and config.connect:
            # Keep retrying in the background: a watcher or bridge may start
            # before the manager it connects to (a client fails at once).
            zc.insert_json5("connect/exit_on_failure", "false")
            zc.insert_json5(
                "connect/retry",
                "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 1.5}",
            )
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise BusError(f"bad zenoh configuration: {exc}") from exc
    return zc


def open_session(config: BusConfig, *, clock: HostClock = SYSTEM_CLOCK) -> zenoh.Session:
    """Open a zenoh session; raise :class:`BusError` (e.g. the port is taken).

    A client retries for ``connect_wait_s`` of ``clock``'s wall time.
    """
    deadline = clock.monotonic_s() + (config.connect_wait_s if config.mode == "client" else 0.0)
    while True:
        try:
            return zenoh.open(zenoh_config(config))
        except zenoh.ZError as exc:
            # A client fails at once when nothing listens yet; the manager or
            # router may still be starting, so retry for a bounded time.
            if clock.monotonic_s() >= deadline:
                raise BusError(f"cannot open zenoh session: {exc}") from exc
        clock.sleep_s(0.2)


FREE_LOOPBACK_ENDPOINT = "tcp/127.0.0.1:0"
"""A free loopback port, chosen by the system (read back with :func:`listening_endpoints`)."""


def listening_endpoints(session: zenoh.Session, timeout_s: float = 2.0) -> tuple[str, ...]:
    """The endpoints ``session`` listens on, ports bound at 0 resolved.

    Read from the session's own admin space (``@/<zid>/<mode>``: its
    ``locators``), which needs :attr:`BusConfig.admin_space`; empty when it
    cannot be read.
    """
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            obj = json.loads(reply.ok.payload.to_bytes())
        except ValueError:  # the metrics entry is compressed, not JSON
            continue
        if isinstance(obj, dict) and isinstance(obj.get("locators"), list):
            return tuple(str(x) for x in obj["locators"])
    return ()


def open_listening_session(timeout_s: float = 10.0) -> tuple[zenoh.Session, str]:
    """A peer session on :data:`FREE_LOOPBACK_ENDPOINT` and the endpoint it really got.

    Port 0 read back through :func:`listening_endpoints` (zenoh 1.x tells the
    port only through the admin space), never a port found free and handed
    on, which another process could take in between. For benchmarks and
    tools that start their own subscribers.
    """
    session = open_session(BusConfig(listen=(FREE_LOOPBACK_ENDPOINT,), admin_space=True))
    found = listening_endpoints(session, timeout_s)
    if not found:
        session.close()
        raise BusError("the zenoh session did not report its endpoint")
    return session, found[0]


def open_fleet_bus(
    fleet: str, config: BusConfig, *, fallback: bool = False, clock: HostClock = SYSTEM_CLOCK
) -> FleetBus:
    """A :class:`FleetBus`; with ``fallback``, on a free loopback port when its own is taken.

    ``mavform run`` falls back when the default endpoint (7447) is taken by
    another run, instead of running without a bus: the run then listens on
    :data:`FREE_LOOPBACK_ENDPOINT` and :attr:`FleetBus.endpoints` says where.
    """
    try:
        return FleetBus(fleet, config, clock=clock)
    except BusError:
        if not fallback:
            raise
    free = dataclasses.replace(config, listen=(FREE_LOOPBACK_ENDPOINT,), admin_space=True)
    return FleetBus(fleet, free, clock=clock)


def wait_connected(
    session: zenoh.Session, timeout_s: float, *, clock: HostClock = SYSTEM_CLOCK
) -> bool:
    """Wait (bounded, ``clock``'s wall time) until ``session`` has a peer or router."""
    deadline = clock.monotonic_s() + timeout_s
    while True:
        info = session.info
        if list(info.peers_zid()) or list(info.routers_zid()):
            return True
        if clock.monotonic_s() >= deadline:
            return False
        clock.sleep_s(0.02)


def fleet_prefix(fleet: str) -> str:
    """``mavform/<fleet>`` after checking the name."""
    return f"mavform/{check_fleet_name(fleet)}"


class Bus(Protocol):
    """The one bus interface: what the manager and its supervisor use of a bus.

    :class:`FleetBus` (zenoh) and :class:`NullBus` (nothing) implement it;
    a manager given no bus at all builds no payloads.
    """

    @property
    def fleet(self) -> str:
        """The fleet's name (the ``mavform/<fleet>/`` key chunk)."""
        ...

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None: ...
    def publish_formation(self, payload: dict[str, Any]) -> None: ...
    def publish_event(self, payload: dict[str, Any]) -> None: ...
    def state_wanted(self, sysid: int) -> bool:
        """Whether anyone subscribes to vehicle ``sysid``'s state now (else it is not built)."""
        ...

    def formation_wanted(self) -> bool:
        """Whether anyone subscribes to the formation now (else it is not built)."""
        ...

    def serve_config(self, get: Callable[[], dict[str, Any]]) -> None: ...
    def serve_metrics(self, get: Callable[[], dict[str, Any]]) -> None: ...
    def poll_commands(self) -> list[OperatorCommand]: ...
    def answer(self, command: OperatorCommand, result: CommandResult) -> None: ...
    def take_refused(self) -> list[dict[str, Any]]: ...
    def wait_subscribers(self, timeout_s: float) -> bool: ...
    def close(self) -> None: ...


class NullBus:
    """A bus that publishes nothing and receives no commands (no zenoh)."""

    def __init__(self, fleet: str = "", config: BusConfig | None = None) -> None:
        self.fleet = fleet

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None:
        """Do nothing."""

    def publish_formation(self, payload: dict[str, Any]) -> None:
        """Do nothing."""

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Do nothing."""

    def state_wanted(self, sysid: int) -> bool:
        """True: it takes every payload, as if every key had a subscriber (the fakes and
        the publishing benchmark built on it see them all)."""
        return True

    def formation_wanted(self) -> bool:
        """True, as :meth:`state_wanted`."""
        return True

    def serve_config(self, get: Callable[[], dict[str, Any]]) -> None:
        """Do nothing."""

    def serve_metrics(self, get: Callable[[], dict[str, Any]]) -> None:
        """Do nothing."""

    def poll_commands(self) -> list[OperatorCommand]:
        """No commands, ever."""
        return []

    def answer(self, command: OperatorCommand, result: CommandResult) -> None:
        """Do nothing."""

    def take_refused(self) -> list[dict[str, Any]]:
        """No refusals, ever."""
        return []

    def wait_subscribers(self, timeout_s: float) -> bool:
        """Nobody can subscribe: False at once."""
        return False

    def close(self) -> None:
        """Do nothing."""


@dataclass
class _Pending:
    query: zenoh.Query
    received_wall_s: float


def _matching(pub: zenoh.Publisher) -> bool:
    """Whether any subscriber matches ``pub``'s key expression now."""
    # zenoh's stub types matching_status as bool; it is a MatchingStatus object.
    status: Any = pub.matching_status
    return bool(status.matching)


class FleetBus:
    """The manager's side of the bus for one fleet.

    ``publish_*`` encode each payload once and put it with the congestion
    control :attr:`BusConfig.lossless` chooses (BLOCK in lockstep: every step
    delivered; DROP in real time: a stalled subscriber never stalls the loop).
    Commands arrive on a zenoh thread, are checked by a
    :class:`~mavform.supervision.commands.CommandAuthenticator` there, and wait in a
    locked queue for :meth:`poll_commands`; refused ones are answered at
    once and published as ``command_refused`` events. ``clock`` gives the
    Unix time of the replay window and the wall time of answer timeouts.
    """

    def __init__(
        self,
        fleet: str,
        config: BusConfig,
        *,
        session: zenoh.Session | None = None,
        clock: HostClock = SYSTEM_CLOCK,
    ) -> None:
        self.fleet = check_fleet_name(fleet)
        self.config = config
        self._prefix = fleet_prefix(fleet)
        self._owns_session = session is None
        self._clock = clock
        self._session = session if session is not None else open_session(config, clock=clock)
        self._lock = threading.RLock()  # _refuse may run with it held
        self._commands: deque[OperatorCommand] = deque()
        self._pending: dict[str, _Pending] = {}
        self._auth = CommandAuthenticator(fleet, config.command_key, config.command_max_age_s)
        self._last_t_s = 0.0
        self._closed = False
        self.published = 0
        """Payloads put on the bus so far."""
        self.rejected_payloads = 0
        """Payloads that could not be encoded (counted, not sent)."""
        self.refused_commands = 0
        """Commands refused (malformed, unauthenticated, replayed)."""
        self._refused: list[dict[str, Any]] = []
        self._state_pubs: dict[int, zenoh.Publisher] = {}
        self._formation_pub = self._declare_pub("formation")
        self._event_pub = self._declare_pub("events", zenoh.Priority.INTERACTIVE_HIGH)
        self._queryables: list[zenoh.Queryable[None]] = [
            self._session.declare_queryable(f"{self._prefix}/command", self._on_command)
        ]

    @property
    def session(self) -> zenoh.Session:
        """The underlying zenoh session (for a bridge sharing it)."""
        return self._session

    @property
    def endpoints(self) -> tuple[str, ...]:
        """Where this bus listens (a port bound at 0 resolved when the admin space is on)."""
        if self.config.admin_space:
            found = listening_endpoints(self._session)
            if found:
                return found
        if self.config.listen is not None:
            return self.config.listen
        return (DEFAULT_ENDPOINT,) if self.config.config_file is None else ()

    def _declare_pub(
        self, suffix: str, priority: zenoh.Priority = zenoh.Priority.DATA
    ) -> zenoh.Publisher:
        return self._session.declare_publisher(
            f"{self._prefix}/{suffix}",
            encoding=_JSON,
            congestion_control=(
                zenoh.CongestionControl.BLOCK
                if self.config.lossless
                else zenoh.CongestionControl.DROP
            ),
            priority=priority,
        )

    def _put(self, pub: zenoh.Publisher, payload: dict[str, Any], schema: str) -> None:
        if self._closed:
            return
        try:
            data = encode_payload(normalise(payload, schema))
        except BusSchemaError as exc:
            self.rejected_payloads += 1
            log.warning("bus payload rejected: %s", exc)
            return
        t_s = payload.get("t_s", payload.get("time_s"))
        if isinstance(t_s, int | float):
            self._last_t_s = float(t_s)
        pub.put(data)
        self.published += 1

    def _state_pub(self, sysid: int) -> zenoh.Publisher | None:
        """Vehicle ``sysid``'s state publisher, declared on first use (None once closed)."""
        pub = self._state_pubs.get(sysid)
        if pub is None:
            if self._closed:
                return None
            pub = self._declare_pub(f"vehicle/{int(sysid)}/state")
            self._state_pubs[sysid] = pub
        return pub

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None:
        """Put one vehicle's state on ``vehicle/<sysid>/state``."""
        pub = self._state_pub(sysid)
        if pub is not None:
            self._put(pub, payload, SCHEMA_STATE)

    def publish_formation(self, payload: dict[str, Any]) -> None:
        """Put the formation on ``formation``."""
        self._put(self._formation_pub, payload, SCHEMA_FORMATION)

    def state_wanted(self, sysid: int) -> bool:
        """Whether a subscriber matches ``vehicle/<sysid>/state`` now (zenoh's matching
        status of its publisher, about 1 us; a subscriber anywhere zenoh routes to counts)."""
        if self._closed:
            return False
        pub = self._state_pub(sysid)
        return pub is not None and _matching(pub)

    def formation_wanted(self) -> bool:
        """Whether a subscriber matches ``formation`` now (as :meth:`state_wanted`)."""
        return not self._closed and _matching(self._formation_pub)

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Put one event on ``events``."""
        self._put(self._event_pub, payload, SCHEMA_EVENT)

    def _serve(self, suffix: str, schema: str, get: Callable[[], dict[str, Any]]) -> None:
        key = f"{self._prefix}/{suffix}"

        def on_query(query: zenoh.Query) -> None:
            try:
                data = encode_payload(with_schema(get(), schema))
            except Exception as exc:  # a failing provider must not kill zenoh's thread
                log.warning("queryable %s failed: %s", key, exc)
                query.reply_err(str(exc))
                return
            query.reply(key, data, encoding=_JSON)

        self._queryables.append(self._session.declare_queryable(key, on_query))

    def serve_config(self, get: Callable[[], dict[str, Any]]) -> None:
        """Answer ``config`` queries with ``get()`` (the running scenario)."""
        self._serve("config", SCHEMA_CONFIG, get)

    def serve_metrics(self, get: Callable[[], dict[str, Any]]) -> None:
        """Answer ``metrics`` queries with ``get()`` (the metrics so far)."""
        self._serve("metrics", SCHEMA_METRICS, get)

    def _on_command(self, query: zenoh.Query) -> None:
        data = query.payload.to_bytes() if query.payload is not None else b""
        try:
            with self._lock:
                command = self._auth.check(data, self._clock.unix_s())
        except (CommandError, CommandRefused) as exc:
            cid = getattr(exc, "command_id", None) or peek_command_id(data) or ""
            self._refuse(query, cid, str(exc))
            return
        with self._lock:
            if command.command_id in self._pending:
                self._refuse(query, command.command_id, "duplicate command id")
                return
            self._pending[command.command_id] = _Pending(query, self._clock.monotonic_s())
            self._commands.append(command)

    def _refuse(self, query: zenoh.Query, command_id: str, reason: str) -> None:
        self.refused_commands += 1
        log.warning("operator command refused: %s", reason)
        result = CommandResult(command_id, "refused", reason)
        with self._lock:
            self._refused.append({"command_id": command_id, "reason": reason})
        self._reply(query, result)
        self.publish_event(
            {
                "t_s": self._last_t_s,
                "kind": "command_refused",
                "sysid": None,
                "detail": f"command refused: {reason}",
                "data": {"command_id": command_id, "reason": reason},
            }
        )

    def _reply(self, query: zenoh.Query, result: CommandResult) -> None:
        try:
            query.reply(f"{self._prefix}/command", encode_payload(result.to_dict()), encoding=_JSON)
        except zenoh.ZError as exc:  # the operator gave up waiting
            log.info("command answer not delivered: %s", exc)
        finally:
            query.drop()

    def poll_commands(self) -> list[OperatorCommand]:
        """Commands accepted since the last poll, oldest first (thread-safe).

        Also answers ``failed`` to commands left unanswered longer than
        ``answer_timeout_s``, so an operator never waits forever.
        """
        now = self._clock.monotonic_s()
        with self._lock:
            out = list(self._commands)
            self._commands.clear()
            stale = [
                cid
                for cid, p in self._pending.items()
                if now - p.received_wall_s > self.config.answer_timeout_s
            ]
            expired = [self._pending.pop(cid) for cid in stale]
        for cid, p in zip(stale, expired, strict=True):
            self._reply(p.query, CommandResult(cid, "failed", "not answered in time"))
        return out

    def take_refused(self) -> list[dict[str, Any]]:
        """Refusals (``command_id``, ``reason``) since the last call, oldest first.

        The bus has already answered and published them; the manager takes
        them to log them in events.jsonl too.
        """
        with self._lock:
            out, self._refused = self._refused, []
        return out

    def wait_subscribers(self, timeout_s: float) -> bool:
        """Wait (bounded) until someone subscribes to ``formation``; True if someone does."""
        deadline = self._clock.monotonic_s() + timeout_s
        while not self.formation_wanted():
            if self._clock.monotonic_s() >= deadline:
                return False
            self._clock.sleep_s(0.02)
        return True

    def answer(self, command: OperatorCommand, result: CommandResult) -> None:
        """Reply to ``command``'s operator with ``result`` (once; later calls are ignored)."""
        with self._lock:
            pending = self._pending.pop(command.command_id, None)
        if pending is not None:
            self._reply(pending.query, result)

    def close(self) -> None:
        """Answer what is pending, undeclare everything and close the session."""
        if self._closed:
            return
        with self._lock:
            pending = list(self._pending.items())
            self._pending.clear()
        for cid, p in pending:
            self._reply(p.query, CommandResult(cid, "failed", "manager shutting down"))
        self._closed = True
        for q in self._queryables:
            q.undeclare()
        for pub in [self._formation_pub, self._event_pub, *self._state_pubs.values()]:
            pub.undeclare()
        if self._owns_session:
            self._session.close()


def send_command(
    session: zenoh.Session,
    command: OperatorCommand,
    key: bytes | None,
    timeout_s: float = 5.0,
) -> CommandResult:
    """Send ``command`` to its fleet's manager and wait for the answer.

    Returns a ``failed`` result when nobody answers within ``timeout_s``.
    """
    data = encode_command(command, key)
    selector = f"{fleet_prefix(command.fleet)}/command"
    for reply in session.get(selector, payload=data, encoding=_JSON, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            return CommandResult.from_dict(json.loads(reply.ok.payload.to_bytes()))
        except (ValueError, CommandError) as exc:
            return CommandResult(command.command_id, "failed", f"bad answer: {exc}")
    return CommandResult(command.command_id, "failed", "no answer (is the manager running?)")


def query_json(session: zenoh.Session, key: str, timeout_s: float = 3.0) -> dict[str, Any] | None:
    """The first JSON object answering a query on ``key``, or None."""
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            obj = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(obj, dict):
            return obj
    return None


def endpoints(values: Sequence[str] | None) -> tuple[str, ...] | None:
    """Normalise repeated ``--zenoh-listen`` / ``--connect`` values (None stays None)."""
    if values is None:
        return None
    out = []
    for v in values:
        v = v.strip()
        if "/" not in v:
            raise BusError(f"zenoh endpoint {v!r} must look like tcp/HOST:PORT")
        out.append(v)
    return tuple(out)


def config_file_exists(path: str | None) -> str | None:
    """Check ``--zenoh-config FILE`` early for a clear error."""
    if path is not None and not Path(path).is_file():
        raise BusError(f"zenoh config file {path} not found")
    return path
