"""``mavform web``'s server: the map page, its frames over a websocket, operator commands.

Thin I/O around :mod:`mavform.web.view` (live) and :mod:`mavform.web.replay`:

- ``GET /`` and ``/static/*``: the page (no internet needed: no CDN, no fonts);
- ``GET /api/info``: live or replay, and whether commands are allowed
  (``X-Mavform-Token`` is checked);
- ``WS /ws``: live, frames pushed as the bus brings data (a full frame with
  trails first, then one per manager tick, at most ``push_hz``; a slow page
  gets the newest frame, never a queue); replay, a frame for every
  ``{"seek": t_s}`` the page sends;
- ``GET /api/frame`` (and ``?t=`` in replay): the same frame once, for tools;
- ``POST /api/command``: an operator command, sent on the bus exactly as
  ``mavform command`` sends it (:func:`mavform.supervision.bus.send_command`,
  HMAC-signed with the key of ``--key-file``). Without a key the page is
  read-only; with one, a command also needs the random token printed in the
  page's URL (``#token=``), so that no other web page the browser opens can
  command the fleet.

On loopback the ``Host`` header must name loopback (DNS rebinding), and a
websocket's ``Origin`` must be the page's own. docs/supervision.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import logging
import secrets
import socket
import threading
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send
from starlette.websockets import WebSocket, WebSocketDisconnect

from mavform.supervision.bus import query_json, send_command
from mavform.supervision.commands import CommandError, make_command
from mavform.supervision.schema import BusSchemaError, decode_payload
from mavform.web.replay import RunReplay
from mavform.web.view import FleetMap, MapOptions
from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.errors import MavformError

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
"""The page's files."""
TOKEN_HEADER = "X-Mavform-Token"
"""The header carrying the URL's token with a command."""


class WebError(MavformError):
    """Bad ``mavform web`` options (listen address, ...)."""


@dataclass(frozen=True)
class ListenAddress:
    """Where the server listens (``--listen HOST:PORT``)."""

    host: str
    """An IP address (``localhost`` is read as 127.0.0.1)."""
    port: int
    """TCP port; 0 lets the system choose (the bound one is printed)."""

    @property
    def loopback(self) -> bool:
        """True when only this machine can connect."""
        return ipaddress.ip_address(self.host).is_loopback


def parse_listen(text: str, allow_remote: bool = False) -> ListenAddress:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6); a non-loopback host needs ``allow_remote``."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise WebError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765")
    host = host.strip("[]")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ipaddress.ip_address(host)
    except ValueError as exc:
        raise WebError(f"--listen {text!r}: {host!r} is not an IP address") from exc
    address = ListenAddress(host, int(port_text))
    if not address.loopback and not allow_remote:
        raise WebError(
            f"--listen {text}: not a loopback address; add --allow-remote to serve other machines"
        )
    return address


@dataclass(frozen=True)
class WebOptions:
    """How the server runs."""

    push_hz: float = 20.0
    """Most frames per second pushed to a page (the manager publishes 10 ticks a second)."""
    wait_tick_s: float = 0.1
    """After data that does not end a manager tick, wait this long for the tick's end
    (its formation) before a push, s: one frame per tick, whole."""
    settle_s: float = 0.003
    """After the tick's end, wait this long before building its frame, s: zenoh delivers
    each key's samples on its own thread, and a tick's last states may come just after
    its formation (measured: about 1 tick in 100 without this wait)."""
    key: bytes | None = None
    """The manager's command key (``--key-file``); None: the page is read-only."""
    token: str = ""
    """The URL's token that commands must carry (set when ``key`` is)."""
    operator: str = "web"
    """Name given in the commands (logged by the manager)."""
    command_timeout_s: float = 5.0
    """How long a command waits for the manager's answer, s."""
    check_host: bool = True
    """Refuse requests whose ``Host`` is not loopback (off with ``--allow-remote``)."""

    def __post_init__(self) -> None:
        if not self.push_hz > 0.0:
            raise WebError("push_hz must be positive")
        if self.key is not None and len(self.token) < 16:
            raise WebError("a command key needs a token of at least 16 characters")


def new_token() -> str:
    """A fresh URL token (128 bits)."""
    return secrets.token_urlsafe(16)


class LiveFeed:
    """A fleet's bus payloads folded into a :class:`FleetMap` (zenoh's thread in, locked).

    Subscribes to ``mavform/<fleet>/{vehicle/*/state,formation,events}``.
    Zenoh's thread only keeps the newest bytes of each key (every event,
    though): decoding and folding wait for :meth:`absorb`, so a server short
    of CPU skips samples instead of queueing them (no growing latency), and
    a tick costs one decode per vehicle however many samples came. A thread
    asks each new fleet's ``config`` (obstacles, d_min, d_max) until it
    answers. ``wake(urgent)`` is called from zenoh's thread after data
    (urgent: a formation, the end of a manager tick), at most once until
    :meth:`absorb` runs, and for every formation.
    """

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str = "*",
        options: MapOptions | None = None,
        *,
        config_retry_s: float = 0.5,
    ) -> None:
        self.session = session
        self.fleet = fleet
        self.map = FleetMap(options)
        self.rejected = 0
        """Samples that were not valid payloads."""
        self.received = 0
        """Samples received (decoded or skipped for a newer one)."""
        self._lock = threading.Lock()
        self._latest: dict[str, bytes] = {}
        self._events: list[tuple[str, bytes]] = []
        self._wake: Callable[[bool], None] | None = None
        self._woken = False
        self._stop = threading.Event()
        self._config_retry_s = config_retry_s
        self._subs: list[zenoh.Subscriber[None]] = []
        self._thread: threading.Thread | None = None

    def start(self, wake: Callable[[bool], None]) -> None:
        """Subscribe and start asking configs; ``wake`` is told of new data."""
        self._wake = wake
        for suffix in ("vehicle/*/state", "formation", "events"):
            self._subs.append(
                self.session.declare_subscriber(f"mavform/{self.fleet}/{suffix}", self._on_sample)
            )
        self._thread = threading.Thread(target=self._ask_configs, name="web-config", daemon=True)
        self._thread.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        urgent = key.endswith("/formation")
        with self._lock:
            self.received += 1
            if key.endswith("/events"):
                self._events.append((key, data))
            else:
                self._latest[key] = data
            notify = not self._woken or urgent
            self._woken = True
        if notify and self._wake is not None:
            self._wake(urgent)

    def _ask_configs(self) -> None:
        while not self._stop.wait(self._config_retry_s):
            with self._lock:
                missing = self.map.unconfigured()
            for fleet in missing:
                try:
                    cfg = query_json(self.session, f"mavform/{fleet}/config", timeout_s=2.0)
                except zenoh.ZError as exc:  # the session is closing
                    log.debug("config query for %s failed: %s", fleet, exc)
                    return
                if cfg is not None:
                    with self._lock:
                        self.map.set_config(fleet, cfg)
                    if self._wake is not None:
                        self._wake(True)

    def absorb(self) -> None:
        """Decode and fold what came since the last call (re-arms ``wake``)."""
        with self._lock:
            latest, self._latest = self._latest, {}
            events, self._events = self._events, []
            self._woken = False
            # States first, then the formation that ends their tick, then events.
            for key, data in sorted(latest.items(), key=lambda kv: kv[0].endswith("/formation")):
                self._fold(key, data)
            for key, data in events:
                self._fold(key, data)

    def _fold(self, key: str, data: bytes) -> None:
        try:
            self.map.ingest(key, decode_payload(data))
        except BusSchemaError:
            self.rejected += 1

    def frame(self, full: bool) -> str:
        """The current frame as JSON text, after :meth:`absorb`."""
        self.absorb()
        with self._lock:
            extra = {"rejected": self.rejected, "samples": self.received}
            frame = self.map.frame(full=full, extra=extra)
        return json.dumps(frame, separators=(",", ":"), allow_nan=False)

    def close(self) -> None:
        """Stop asking and undeclare the subscribers (the session stays open)."""
        self._stop.set()
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        self._subs.clear()
        if self._thread is not None:
            self._thread.join(timeout=5.0)


class _Client:
    """One page's websocket: the newest frame waits for it (never a queue)."""

    def __init__(self) -> None:
        self.pending: str | None = None
        self.ready = asyncio.Event()

    def offer(self, frame: str) -> None:
        self.pending = frame
        self.ready.set()

    async def next(self) -> str:
        await self.ready.wait()
        self.ready.clear()
        frame, self.pending = self.pending, None
        assert frame is not None
        return frame


class Broadcaster:
    """Pushes the live frame to every page when the bus brings data (asyncio side)."""

    def __init__(self, feed: LiveFeed, options: WebOptions) -> None:
        self.feed = feed
        self.options = options
        self.clients: set[_Client] = set()
        self.pushed = 0
        """Frames built and offered to the pages."""
        self._wake = asyncio.Event()
        self._tick_end = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None

    def wake_threadsafe(self, urgent: bool) -> None:
        """Called from zenoh's thread: there is new data (``urgent``: a tick ended)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._set, urgent)

    def _set(self, urgent: bool) -> None:
        if urgent:
            self._tick_end.set()
        self._wake.set()

    async def run(self) -> None:
        """Build one frame per manager tick (shared by every page), at most ``push_hz``.

        The frame is built on a worker thread so that the pages' sockets are
        served meanwhile.
        """
        self._loop = asyncio.get_running_loop()
        self.feed.start(self.wake_threadsafe)
        period_s = 1.0 / self.options.push_hz
        while True:
            await self._wake.wait()
            if not self._tick_end.is_set():  # states of a tick: wait for its formation
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._tick_end.wait(), self.options.wait_tick_s)
            await asyncio.sleep(self.options.settle_s)
            self._wake.clear()
            self._tick_end.clear()
            try:
                if self.clients:
                    frame = await asyncio.to_thread(self.feed.frame, False)  # re-arms wake-up
                    self.pushed += 1
                    for c in list(self.clients):
                        c.offer(frame)
                else:  # nobody looks: fold the data (trails, events) but build no frame
                    await asyncio.to_thread(self.feed.absorb)
            except Exception:  # one bad frame must not stop the map for good
                log.exception("building a frame failed")
            await asyncio.sleep(period_s)


def _host_ok(scope: Scope) -> bool:
    for name, value in scope.get("headers") or ():
        if name == b"host":
            host = value.decode("latin-1")
            host = host[1 : host.find("]")] if host.startswith("[") else host.split(":")[0]
            if host == "localhost":
                return True
            try:
                return ipaddress.ip_address(host).is_loopback
            except ValueError:
                return False
    return False


class LoopbackHostMiddleware:
    """Refuse HTTP and websocket requests whose ``Host`` is not loopback (DNS rebinding)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket") and not _host_ok(scope):
            if scope["type"] == "http":
                await JSONResponse({"error": "host not allowed"}, status_code=400)(
                    scope, receive, send
                )
            else:
                await send({"type": "websocket.close", "code": 1008})
            return
        await self.app(scope, receive, send)


def _origin_ok(ws: WebSocket) -> bool:
    origin = ws.headers.get("origin")
    return origin is None or origin.split("://", 1)[-1] == ws.headers.get("host")


def build_app(
    *,
    options: WebOptions,
    live: LiveFeed | None = None,
    replay: RunReplay | None = None,
    clock: HostClock = SYSTEM_CLOCK,
) -> Starlette:
    """The ASGI app of a live feed or a replay (exactly one of them)."""
    if (live is None) == (replay is None):
        raise WebError("give a live feed or a replay")
    mode = "live" if live is not None else "replay"
    broadcaster = Broadcaster(live, options) if live is not None else None

    def authorised(request: Request | WebSocket) -> bool:
        got = request.headers.get(TOKEN_HEADER, "")
        return bool(options.token) and hmac.compare_digest(got.encode(), options.token.encode())

    def commands_state(request: Request) -> dict[str, Any]:
        if mode == "replay":
            return {"enabled": False, "reason": "replay of a finished run: no commands"}
        if options.key is None:
            return {
                "enabled": False,
                "reason": "read-only: mavform web was started without --key-file",
            }
        if not authorised(request):
            return {
                "enabled": False,
                "reason": "read-only: open the URL mavform web printed (with its #token=)",
            }
        return {"enabled": True, "reason": "commands signed with the fleet's key"}

    async def index(request: Request) -> Response:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def info(request: Request) -> Response:
        body: dict[str, Any] = {
            "mode": mode,
            "commands": commands_state(request),
            "push_hz": options.push_hz,
        }
        if replay is not None:
            body["replay"] = replay.info()
        else:
            assert live is not None
            body["fleet"] = live.fleet
        return JSONResponse(body)

    async def frame(request: Request) -> Response:
        if replay is not None:
            try:
                t_s = float(request.query_params.get("t", replay.end_s))
            except ValueError:
                return JSONResponse({"error": "t must be a number"}, status_code=400)
            return JSONResponse(await asyncio.to_thread(replay.frame_at, t_s))
        assert live is not None
        return Response(live.frame(full=True), media_type="application/json")

    async def command(request: Request) -> Response:
        state = commands_state(request)
        if not state["enabled"]:
            return JSONResponse({"status": "refused", "detail": state["reason"]}, status_code=403)
        assert live is not None and options.key is not None
        try:
            body = await request.json()
        except ValueError:
            return JSONResponse({"status": "refused", "detail": "not JSON"}, status_code=400)
        if not isinstance(body, dict):
            return JSONResponse({"status": "refused", "detail": "not an object"}, status_code=400)
        fields = {k: v for k, v in body.items() if k not in ("kind", "fleet")}
        try:
            cmd = make_command(
                str(body.get("kind")),
                str(body.get("fleet")),
                clock.unix_s(),
                operator=options.operator,
                **fields,
            )
        except (CommandError, TypeError) as exc:
            return JSONResponse({"status": "refused", "detail": str(exc)}, status_code=400)
        result = await asyncio.to_thread(
            send_command, live.session, cmd, options.key, options.command_timeout_s
        )
        log.info(
            "command %s %s: %s %s", cmd.kind.value, cmd.command_id, result.status, result.detail
        )
        return JSONResponse(
            {"status": result.status, "detail": result.detail, "command_id": cmd.command_id}
        )

    async def ws_live(ws: WebSocket) -> None:
        assert broadcaster is not None and live is not None
        client = _Client()
        broadcaster.clients.add(client)

        async def drain() -> None:  # the page sends nothing; this notices it leaving
            while (await ws.receive())["type"] != "websocket.disconnect":
                pass

        reader = asyncio.create_task(drain())
        try:
            await ws.send_text(live.frame(full=True))
            while not reader.done():
                waiter = asyncio.create_task(client.next())
                done, _ = await asyncio.wait({waiter, reader}, return_when=asyncio.FIRST_COMPLETED)
                if waiter not in done:
                    waiter.cancel()
                    break
                await ws.send_text(waiter.result())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            broadcaster.clients.discard(client)
            reader.cancel()

    async def ws_replay(ws: WebSocket) -> None:
        assert replay is not None
        try:
            while True:
                msg = await ws.receive_json()
                t_s = msg.get("seek") if isinstance(msg, dict) else None
                if isinstance(t_s, bool) or not isinstance(t_s, int | float):
                    await ws.send_text(json.dumps({"error": 'send {"seek": t_s}'}))
                    continue
                frame = await asyncio.to_thread(replay.frame_at, float(t_s))
                await ws.send_text(json.dumps(frame, separators=(",", ":")))
        except (WebSocketDisconnect, RuntimeError, ValueError):
            pass

    async def ws_endpoint(ws: WebSocket) -> None:
        if options.check_host and not _origin_ok(ws):
            await ws.close(code=1008)
            return
        await ws.accept()
        await (ws_live(ws) if live is not None else ws_replay(ws))

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        task = asyncio.create_task(broadcaster.run()) if broadcaster is not None else None
        try:
            yield
        finally:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            if live is not None:
                live.close()

    app = Starlette(
        routes=[
            Route("/", index),
            Route("/api/info", info),
            Route("/api/frame", frame),
            Route("/api/command", command, methods=["POST"]),
            WebSocketRoute("/ws", ws_endpoint),
            Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
        ],
        lifespan=lifespan,
    )
    if options.check_host:
        app.add_middleware(LoopbackHostMiddleware)
    return app


def bind(address: ListenAddress) -> socket.socket:
    """A listening TCP socket on ``address`` (port 0: the system's choice)."""
    family = socket.AF_INET6 if ":" in address.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((address.host, address.port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise WebError(f"cannot listen on {address.host}:{address.port}: {exc.strerror}") from exc
    return sock


def url_of(sock: socket.socket, token: str | None = None) -> str:
    """The page's URL on ``sock`` (with ``#token=`` when commands need one)."""
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/" + (f"#token={token}" if token else "")


def serve(app: Starlette, sock: socket.socket) -> None:
    """Run uvicorn on ``sock`` until SIGINT/SIGTERM (uvicorn's own handlers)."""
    import uvicorn

    config = uvicorn.Config(
        app,
        log_level="warning",
        access_log=False,
        ws_per_message_deflate=False,  # loopback: compression would only cost CPU
        lifespan="on",
    )
    uvicorn.Server(config).run(sockets=[sock])
