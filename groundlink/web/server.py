"""The operator view's HTTP and WebSocket server (adapter: aiohttp, on its own thread and event loop).

Why aiohttp: one well-kept package (HTTP/1.1 server, WebSocket, TLS through ``ssl``, static files)
with no ASGI server beside it to configure, that runs its own event loop on a thread of the ground
link's process without touching the loop's thread or its signal handlers.

Routes (every one behind the login when ``[web] users`` is set; see groundlink.web.config)::

    GET  /                 the page (static/index.html); without a session: 401 and the login form
    POST /login            form user, password -> a session cookie, 303 to /; wrong: 401 after a delay
    POST /logout
    GET  /static/...       the page's script, style and Leaflet (vendored, no CDN)
    GET  /api/config       the page's settings (tile URL, mode names and colours, whether logged in)
    GET  /api/roads        the road network's lanes ([map], groundlink.web.roads)
    GET  /api/picture      the snapshot (groundlink.web.picture)
    GET  /api/track/LABEL  a vehicle's history from the record: positions, mode timeline, its alerts
    POST /api/ack          {"seq": N, "who": NAME}: acknowledge alert N (who: the session's user when
                           logged in, else the name typed, attributed as such); 200 with the record's row
    GET  /ws               WebSocket: the snapshot, then "picture" updates at the picture's rate (at
                           most one per ``update_interval_s``), "alert" and "ack" messages at once

Security beyond the login: an unauthenticated request gets 401 with a body that says nothing of the
picture; the session cookie is ``HttpOnly; SameSite=Strict`` (``Secure`` under TLS); a state-changing
request needs the ``X-Groundwatch: 1`` header (no cross-site form can send it) and the WebSocket
and POSTs an ``Origin`` of this server; on the loopback the ``Host`` must be a loopback name (no DNS
rebinding); every response carries a Content-Security-Policy of ``'self'`` (and the tile server's
host when one is configured), ``X-Frame-Options: DENY`` and ``no-store`` on the API.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import ssl
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from groundlink.web.auth import SESSION_COOKIE, Sessions, verify_password
from groundlink.web.config import WebSection, is_loopback
from groundlink.web.picture import Picture

__all__ = ["STATIC_DIR", "WebServer"]

STATIC_DIR = Path(__file__).resolve().parent / "static"
LOGIN_FAIL_DELAY_S = 0.5
ACK_TIMEOUT_S = 10.0
_LOG = logging.getLogger("groundlink.web")
_NAME_OK = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_.@-")

_LOGIN_PAGE = """<!doctype html><html lang="en"><head><meta charset="utf-8"><title>groundwatch</title>
<link rel="icon" href="data:,">
<style>body{{font:15px system-ui,sans-serif;background:#1d232a;color:#e8e8e8;display:flex;
justify-content:center;align-items:center;height:100vh;margin:0}}form{{background:#2a323b;padding:28px;
border-radius:8px;min-width:260px}}input{{display:block;width:100%;margin:6px 0 14px;padding:7px;
box-sizing:border-box}}button{{padding:7px 18px}}.err{{color:#ff7b72}}</style></head><body>
<form method="post" action="/login" id="login"><h2>groundwatch operator view</h2>{error}
<label>Name<input name="user" id="user" autocomplete="username" required></label>
<label>Password<input name="password" id="password" type="password" autocomplete="current-password"
required></label><button type="submit" id="submit">Log in</button></form></body></html>"""


def _login_response(error: str = "") -> web.Response:
    """401 with the login form (no script; its own inline style allowed, nothing else)."""
    resp = web.Response(status=401, text=_LOGIN_PAGE.format(error=error), content_type="text/html")
    resp.headers["Content-Security-Policy"] = ("default-src 'none'; style-src 'unsafe-inline'; "
                                               "img-src data:; form-action 'self'; frame-ancestors 'none'; "
                                               "base-uri 'none'")
    return resp


class _Client:
    """One page's WebSocket: the newest picture update waiting and the events queued before it."""

    def __init__(self, ws: web.WebSocketResponse):
        self.ws = ws
        self.events: deque[str] = deque(maxlen=2000)
        self.picture: str | None = None
        self.wake = asyncio.Event()


class WebServer:
    """The server (module doc). ``on_ack(seq, who, via, peer) -> Future`` (resolved by the ground
    link's loop with the record's row, or an exception); ``history(label) -> dict | None``;
    ``roads() -> dict``. :meth:`start` returns the URL once it listens."""

    def __init__(self, cfg: WebSection, picture: Picture, *, on_ack: Callable[[int, str, str, str], Future],
                 history: Callable[[str], dict | None], roads: Callable[[], dict], page_config: dict):
        self.cfg = cfg
        self.picture = picture
        self.on_ack = on_ack
        self.history = history
        self.roads = roads
        self.page_config = page_config
        self.sessions = Sessions(cfg.session_timeout_s)
        self.url = ""
        self.port = 0
        self.stats = {"ws_clients": 0, "ws_sent": 0, "ws_bytes": 0, "refused_401": 0, "logins_failed": 0,
                      "acks": 0, "pictures_sent": 0}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._clients: set[_Client] = set()
        self._dirty: asyncio.Event | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._stopping = False
        picture.add_listener(self._on_picture_event)

    # --- lifecycle (the ground link's thread) --------------------------------------------------------
    def start(self, timeout_s: float = 15.0) -> str:
        self._thread = threading.Thread(target=self._run, name="groundlink-web", daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise RuntimeError(f"the web server did not start in {timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self.url

    def stop(self, timeout_s: float = 5.0) -> None:
        loop = self._loop
        if loop is None or self._thread is None:
            return
        self._stopping = True
        fut = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
        with contextlib.suppress(Exception):
            fut.result(timeout_s)
        loop.call_soon_threadsafe(loop.stop)
        self._thread.join(timeout_s)

    def _ssl_context(self) -> ssl.SSLContext | None:
        if not self.cfg.tls:
            return None
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        ctx.load_cert_chain(self.cfg.tls_cert_file, self.cfg.tls_key_file)
        return ctx

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._startup())
        except BaseException as exc:  # noqa: BLE001 -- handed to start()
            self._error = exc
            self._started.set()
            loop.close()
            return
        self._started.set()
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    async def _startup(self) -> None:
        self._dirty = asyncio.Event()
        app = web.Application(middlewares=[self._guard], client_max_size=64 * 1024)
        r = app.router
        r.add_get("/", self._index)
        r.add_post("/login", self._login)
        r.add_post("/logout", self._logout)
        r.add_get("/api/config", self._config)
        r.add_get("/api/roads", self._roads)
        r.add_get("/api/picture", self._picture)
        r.add_get("/api/track/{label}", self._track)
        r.add_post("/api/ack", self._ack)
        r.add_get("/ws", self._ws)
        r.add_static("/static/", STATIC_DIR, show_index=False, follow_symlinks=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.cfg.bind, self.cfg.port, ssl_context=self._ssl_context(),
                           reuse_address=True)
        await site.start()
        sock = site._server.sockets[0]  # the bound port (0 in the config: a free one)
        self.port = int(sock.getsockname()[1])
        host = self.cfg.bind if ":" not in self.cfg.bind else f"[{self.cfg.bind}]"
        self.url = f"{'https' if self.cfg.tls else 'http'}://{host}:{self.port}/"
        asyncio.get_running_loop().create_task(self._broadcast())

    async def _shutdown(self) -> None:
        for c in list(self._clients):
            with contextlib.suppress(Exception):
                await c.ws.close(code=1001, message=b"ground link stopping")
        if self._runner is not None:
            await self._runner.cleanup()

    # --- the picture's events (the writer's thread) -------------------------------------------------------
    def _on_picture_event(self, kind: str, payload: dict) -> None:
        loop = self._loop
        if loop is None or self._stopping:
            return
        with contextlib.suppress(RuntimeError):  # the loop closed under us at shutdown
            if kind == "picture":
                loop.call_soon_threadsafe(self._dirty.set)
            else:
                text = json.dumps({"type": kind, **({"alert": payload} if kind == "alert" else payload)},
                                  separators=(",", ":"))
                loop.call_soon_threadsafe(self._push_event, text)

    def _push_event(self, text: str) -> None:
        for c in self._clients:
            c.events.append(text)
            c.wake.set()

    async def _broadcast(self) -> None:
        """One picture update to every page each time the picture changed, at most every
        update_interval_s (the batches of several UAVs at one time go out as one)."""
        assert self._dirty is not None
        while True:
            await self._dirty.wait()
            self._dirty.clear()
            if self._clients:
                text = json.dumps(self.picture.update(), separators=(",", ":"))
                self.stats["pictures_sent"] += 1
                for c in self._clients:
                    c.picture = text
                    c.wake.set()
            await asyncio.sleep(self.cfg.update_interval_s)

    async def _writer(self, c: _Client) -> None:
        while not c.ws.closed:
            await c.wake.wait()
            c.wake.clear()
            while c.events or c.picture is not None:
                if c.events:
                    text = c.events.popleft()
                else:
                    text, c.picture = c.picture, None
                await c.ws.send_str(text)
                self.stats["ws_sent"] += 1
                self.stats["ws_bytes"] += len(text)

    # --- security -------------------------------------------------------------------------------------
    def _user(self, request: web.Request) -> str | None:
        """The logged-in user, or ``""`` when no login is configured (loopback only), None when refused."""
        if not self.cfg.login_required:
            return ""
        return self.sessions.user_of(request.cookies.get(SESSION_COOKIE))

    def _host_ok(self, request: web.Request) -> bool:
        if not is_loopback(self.cfg.bind):
            return True
        host = (request.host or "").rsplit(":", 1)[0].strip("[]")
        return is_loopback(host)

    def _origin_ok(self, request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        if origin is None:
            return request.method == "GET"  # a WebSocket from a browser always sends one
        o = urlsplit(origin)
        return o.scheme in ("http", "https") and o.netloc == request.host

    @web.middleware
    async def _guard(self, request: web.Request, handler):
        if not self._host_ok(request):
            return web.Response(status=421, text="421: Misdirected Request")
        public = request.path == "/login" and request.method == "POST"
        user = self._user(request)
        if user is None and not public:
            self.stats["refused_401"] += 1
            if request.path == "/" and request.method == "GET":
                resp = _login_response()
            else:
                resp = web.Response(status=401, text="401: Unauthorized")
        else:
            request["user"] = user
            try:
                resp = await handler(request)
            except web.HTTPException as exc:
                resp = exc
        if not resp.prepared:
            self._headers(request, resp)
        return resp

    def _tile_source(self) -> str:
        """The tile server's origin for the CSP (``{s}`` subdomains as a wildcard)."""
        u = urlsplit(self.cfg.tile_url.replace("{s}", "SUB"))
        return f"{u.scheme}://{u.netloc.replace('SUB', '*')}"

    def _headers(self, request: web.Request, resp: web.StreamResponse) -> None:
        img = "'self' data:" + (f" {self._tile_source()}" if self.cfg.tile_url else "")
        resp.headers.setdefault("Content-Security-Policy", (
            f"default-src 'self'; img-src {img}; style-src 'self'; script-src 'self'; "
            "connect-src 'self'; frame-ancestors 'none'; form-action 'self'; base-uri 'none'"))
        resp.headers["X-Frame-Options"] = "DENY"
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["Referrer-Policy"] = "same-origin"  # no-referrer would send "Origin: null"
        if request.path.startswith("/api/") or request.path in ("/", "/login"):
            resp.headers["Cache-Control"] = "no-store"
        if self.cfg.tls:
            resp.headers["Strict-Transport-Security"] = "max-age=31536000"

    def _state_change_ok(self, request: web.Request) -> bool:
        return request.headers.get("X-Groundwatch") == "1" and self._origin_ok(request)

    # --- handlers ---------------------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _login(self, request: web.Request) -> web.StreamResponse:
        if not self.cfg.login_required:
            return web.Response(status=303, headers={"Location": "/"})
        if not self._origin_ok(request) and request.headers.get("Origin") is not None:
            return web.Response(status=403, text="403: Forbidden")
        form = await request.post()
        name, password = str(form.get("user", "")), str(form.get("password", ""))
        stored = self.cfg.user_hash(name)
        ok = False
        if stored is not None and password:
            ok = await asyncio.get_running_loop().run_in_executor(None, verify_password, password, stored)
        if not ok:
            self.stats["logins_failed"] += 1
            _LOG.warning("web: login refused for %r from %s", name[:64], request.remote)
            await asyncio.sleep(LOGIN_FAIL_DELAY_S)
            return _login_response('<p class="err" id="error">Wrong name or password.</p>')
        _LOG.info("web: %s logged in from %s", name, request.remote)
        resp = web.Response(status=303, headers={"Location": "/"})
        resp.set_cookie(SESSION_COOKIE, self.sessions.open(name), httponly=True, samesite="Strict",
                        secure=self.cfg.tls, path="/")
        return resp

    async def _logout(self, request: web.Request) -> web.StreamResponse:
        if not self._state_change_ok(request):
            return web.Response(status=403, text="403: Forbidden")
        self.sessions.close(request.cookies.get(SESSION_COOKIE))
        resp = web.json_response({"ok": True})
        resp.del_cookie(SESSION_COOKIE, path="/")
        return resp

    async def _config(self, request: web.Request) -> web.StreamResponse:
        return web.json_response({**self.page_config, "user": request["user"] or None,
                                  "login": self.cfg.login_required})

    async def _roads(self, request: web.Request) -> web.StreamResponse:
        return web.json_response(self.roads(), dumps=lambda o: json.dumps(o, separators=(",", ":")))

    async def _picture(self, request: web.Request) -> web.StreamResponse:
        return web.json_response(self.picture.snapshot())

    async def _track(self, request: web.Request) -> web.StreamResponse:
        label = request.match_info["label"]
        if not label or len(label) > 40 or not set(label) <= set("0123456789."):
            return web.Response(status=404, text="404: Not Found")
        h = await asyncio.get_running_loop().run_in_executor(None, self.history, label)
        if h is None:
            return web.Response(status=404, text="404: Not Found")
        return web.json_response(h)

    async def _ack(self, request: web.Request) -> web.StreamResponse:
        if not self._state_change_ok(request):
            return web.Response(status=403, text="403: Forbidden")
        try:
            body = await request.json()
            seq = int(body["seq"])
        except (ValueError, KeyError, TypeError):
            return web.json_response({"error": "need {\"seq\": N}"}, status=400)
        user = request["user"]
        if user:
            who, via = user, "web"
        else:
            who, via = str(body.get("who", "")).strip(), "web-nologin"
            if not who or len(who) > 64 or not set(who) <= _NAME_OK:
                return web.json_response({"error": "who: give your name (1-64 of A-Z a-z 0-9 _ . @ -)"},
                                         status=400)
        try:
            pending = asyncio.wrap_future(self.on_ack(seq, who, via, request.remote or ""))
            row = await asyncio.wait_for(pending, ACK_TIMEOUT_S)
        except KeyError:
            return web.json_response({"error": f"no alert {seq}"}, status=404)
        except TimeoutError:
            return web.json_response({"error": "the ground link did not answer"}, status=503)
        self.stats["acks"] += 1
        return web.json_response(row)

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self._origin_ok(request) or request.headers.get("Origin") is None:
            return web.Response(status=403, text="403: Forbidden")
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4096)
        self._headers(request, ws)
        await ws.prepare(request)
        c = _Client(ws)
        c.events.append(json.dumps(self.picture.snapshot(), separators=(",", ":")))
        c.wake.set()
        self._clients.add(c)
        self.stats["ws_clients"] = len(self._clients)
        writer = asyncio.get_running_loop().create_task(self._writer(c))
        try:
            async for msg in ws:  # the page sends nothing but pings; a close ends the loop
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            self._clients.discard(c)
            self.stats["ws_clients"] = len(self._clients)
            writer.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await writer
        return ws
