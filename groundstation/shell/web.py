"""The operator's page: one self-contained HTML file, a JSON API and a WebSocket. The I/O shell's.

The service's loop is a selector loop, not asyncio, so the server (aiohttp: HTTP and WebSocket
in one small, well-kept asyncio library) runs its own event loop in a daemon thread. The loop
hands it a snapshot 5 times a second while a page is connected, once a second otherwise
(:meth:`WebServer.publish`: a dict the core built and
nobody changes after), and the new decision records (:meth:`WebServer.add_decisions`); the
server never reads the core. Every connected page gets the newest snapshot as it is
published, so more than 4 a second; one that reads slower skips snapshots rather than queue
them (only the newest matters).

Routes:

* ``GET /``: the page (groundstation/static/operator.html, every asset inside it: no CDN);
* ``GET /api/state``: the newest snapshot: ``aircraft`` (sysid, link, lat, lon, alt, heading,
  speed, mode, held, target, rtt_s, loss, telemetry_hz, ...), ``alerts`` (pair, level,
  range_m, t_cpa_s, miss_m), ``decisions`` (the most recent), ``links``;
* ``GET /api/decisions?since=T``: every decision with ``t`` > T (Unix seconds; all without T);
* ``GET /ws``: the snapshots as JSON text messages;
* replay only: ``GET /api/replay``: every frame of the recorded flight and its decisions (the
  page's slider scrubs through them without asking again).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from importlib import resources

from aiohttp import WSMsgType, web

log = logging.getLogger("groundstation")

PAGE = "operator.html"


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (PORT 0: any free port, read back from :attr:`WebServer.port`)."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise ValueError(f"--web {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    try:
        n = int(port)
    except ValueError:
        raise ValueError(f"--web {text!r}: port {port!r} is not a number") from None
    if not 0 <= n <= 65535:
        raise ValueError(f"--web {text!r}: port {n} is out of range")
    return host.strip("[]"), n


def page_html() -> str:
    return resources.files("groundstation.shell").joinpath("static", PAGE).read_text(encoding="utf-8")


class WebServer:
    """``start()`` binds and serves in a thread; ``publish(snapshot)`` from the service's loop."""

    def __init__(self, address: str, *, mode: str = "live", tiles: str | None = None, replay: dict | None = None,
                 max_decisions: int = 100_000):
        self.host, self.port = parse_address(address)
        self.mode, self.tiles, self.replay = mode, tiles, replay
        self.max_decisions = max_decisions
        self._lock = threading.Lock()
        self._snapshot: dict = {"aircraft": [], "alerts": [], "decisions": [], "links": []}
        self._text = json.dumps(self._snapshot)
        self._decisions: list[dict] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._clients: set = set()
        self._new = None                 # asyncio.Event, in the server's loop
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.published = 0
        self.sent = 0

    # -- the service's side ---------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._serve, name="groundstation-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise OSError(f"--web {self.host}:{self.port}: the server did not start in {timeout:.0f} s")
        if self._error is not None:
            raise OSError(f"--web {self.host}:{self.port}: {self._error}") from None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def publish(self, snapshot: dict) -> None:
        """The newest picture; the caller must not change it afterwards."""
        text = json.dumps(snapshot, separators=(",", ":"), default=str)
        with self._lock:
            self._snapshot, self._text = snapshot, text
        self.published += 1
        if self._loop is not None and self._new is not None:
            self._loop.call_soon_threadsafe(self._new.set)

    @property
    def clients(self) -> int:
        """Pages connected now (read from the service's thread: a len, no lock needed)."""
        return len(self._clients)

    def add_decisions(self, records: list[dict]) -> None:
        if not records:
            return
        with self._lock:
            self._decisions.extend(records)
            if len(self._decisions) > self.max_decisions:
                del self._decisions[:-self.max_decisions]

    def stop(self) -> None:
        loop = self._loop
        if loop is None:
            return
        fut = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
        try:
            fut.result(5.0)
        except Exception:          # noqa: BLE001 - stopping: nothing left to report it to
            pass
        loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(5.0)
        self._loop = None

    # -- the server's thread ----------------------------------------------------------------------
    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._start())
        except BaseException as exc:      # noqa: BLE001 - reported to start() in the other thread
            self._error = exc
            self._ready.set()
            loop.close()
            return
        self._loop = loop
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            loop.close()

    async def _start(self) -> None:
        self._new = asyncio.Event()
        app = web.Application()
        app.router.add_get("/", self._page)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/decisions", self._decisions_since)
        app.router.add_get("/api/replay", self._replay)
        app.router.add_get("/ws", self._ws)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        sockets = getattr(site._server, "sockets", None) or []
        if sockets:
            self.port = sockets[0].getsockname()[1]
        self._fan_task = asyncio.get_running_loop().create_task(self._fan_out())

    async def _shutdown(self) -> None:
        task = getattr(self, "_fan_task", None)
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
        for ws in list(self._clients):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    async def _page(self, request) -> web.Response:
        html = page_html()
        config = {"mode": self.mode, "tiles": self.tiles}
        html = html.replace("/*CONFIG*/null", json.dumps(config))
        return web.Response(text=html, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def _state(self, request) -> web.Response:
        with self._lock:
            text = self._text
        return web.Response(text=text, content_type="application/json")

    async def _decisions_since(self, request) -> web.Response:
        since = request.query.get("since")
        try:
            t = float(since) if since not in (None, "") else None
        except ValueError:
            return web.json_response({"error": f"since={since!r}: expected a time in Unix seconds"}, status=400)
        with self._lock:
            source = self._decisions if self.mode == "live" else (self.replay or {}).get("decisions", [])
            out = [r for r in source if t is None or r.get("t", 0) > t]
        return web.json_response({"since": t, "decisions": out})

    async def _replay(self, request) -> web.Response:
        if self.replay is None:
            return web.json_response({"error": "not a replay: this is the live service"}, status=404)
        return web.Response(text=self._replay_text(), content_type="application/json")

    def _replay_text(self) -> str:
        if not hasattr(self, "_replay_cache"):
            self._replay_cache = json.dumps(self.replay, separators=(",", ":"), default=str)
        return self._replay_cache

    async def _ws(self, request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self._clients.add(ws)
        try:
            with self._lock:
                text = self._text
            await ws.send_str(text)
            async for msg in ws:         # the page sends nothing we act on; this waits for its close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(ws)
        return ws

    async def _fan_out(self) -> None:
        """Each new snapshot to every page; a page still sending the last one skips this one."""
        busy: set = set()

        async def send(ws, text):
            busy.add(ws)
            try:
                await ws.send_str(text)
                self.sent += 1
            except (ConnectionError, RuntimeError):
                self._clients.discard(ws)
            finally:
                busy.discard(ws)

        while True:
            await self._new.wait()
            self._new.clear()
            with self._lock:
                text = self._text
            for ws in list(self._clients):
                if ws not in busy and not ws.closed:
                    asyncio.get_running_loop().create_task(send(ws, text))
