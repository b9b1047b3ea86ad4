"""The GUI's aiohttp app: static page, JSON API, websocket stream of the watched views.

Security: the server answers only requests whose ``Host`` names the address it is bound to
(loopback aliases when bound to loopback) and whose ``Origin``, when present, is that same
address (both refused with 403 otherwise: no DNS rebinding, no cross-site requests). Bound off
loopback, every request and the websocket also need the server's token, as Jupyter does: the
printed URL carries it (``/?token=...``), the first request with it sets a cookie the page then
sends, and scripts may send ``Authorization: token ...`` (401 otherwise). No endpoint takes a
server path: snapshots and exports go to one folder under names checked by
:func:`imarker.gui.files.safe_file_name`, configs are loaded from the request body, and the keys
that name files (``camera``, ``reveal.spatial.rig``) are read-only in every spelling.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import logging
import secrets
import socket
import threading
from pathlib import Path
from typing import Any

import yaml
from aiohttp import web

from ..config import COLOR_PRESETS, PipelineConfig, config_from_dict, config_to_dict, dump_config, flatten_config, with_overrides
from ..dictionaries import dictionary_names
from ..types import ImarkerError, Mode
from .controls import control_specs, mode_sections, path_keys
from .files import output_path
from .hub import Hub
from ..fileio import UniqueKeyLoader, load_yaml, write_text, yaml_problem
from .rules import (
    FileExists,
    check_overwrite,
    check_changes,
    check_eyedropper_mode,
    check_dictionary_files,
    check_read_only_kept,
    eyedropper_request,
    file_name,
    keep_read_only,
    pause_request,
    reset_changes,
)
from .worker import VIEWS, LiveSession

__all__ = ["API", "HUB", "TOKEN_COOKIE", "GuiApi", "GuiServer", "allowed_hosts", "host_guard", "token_guard", "make_app", "is_loopback"]

log = logging.getLogger("imarker")

STATIC = Path(__file__).with_name("static")
_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".png": "image/png", ".svg": "image/svg+xml"}
_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    """True when ``host`` is a loopback name or address (``::ffff:127.0.0.1`` included)."""
    if host == "localhost":
        return True
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        return False
    mapped = getattr(addr, "ipv4_mapped", None)  # ::ffff:127.0.0.1 is 127.0.0.1
    return bool(addr.is_loopback or (mapped is not None and mapped.is_loopback))



def _fmt(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def allowed_hosts(host: str, port: int) -> set[str]:
    """``Host`` header values (``name:port``, lower case) the server accepts when bound to ``host``.

    Loopback binds accept the loopback aliases; a wildcard bind (``0.0.0.0``, ``::``) accepts
    the loopback aliases, this machine's host names and their addresses; any other bind accepts
    exactly that address.
    """
    names = {host.lower()}
    if is_loopback(host) or host in ("0.0.0.0", "::", ""):
        names.update(_LOOPBACK)
    if host in ("0.0.0.0", "::", ""):
        for name in {socket.gethostname(), socket.getfqdn()}:
            names.add(name.lower())
            try:
                names.update(info[4][0] for info in socket.getaddrinfo(name, None))
            except OSError:
                pass
    return {_fmt(n, port) for n in names if n}


def _json_error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)


def host_guard(hosts: set[str]):
    """Middleware answering 403 unless ``Host`` is one of ``hosts`` and ``Origin`` (if any) too."""
    origins = {f"http://{h}" for h in hosts}

    @web.middleware
    async def guard(request: web.Request, handler):
        host = (request.headers.get("Host") or "").lower()
        if host not in hosts:
            return _json_error(403, f"refused: Host {host!r} is not this server; open the URL the server printed")
        origin = request.headers.get("Origin")
        if origin is not None and origin.lower() not in origins:
            return _json_error(403, f"refused: foreign Origin {origin!r}")
        return await handler(request)

    return guard


#: the cookie that carries the token after the first request with ``?token=``
TOKEN_COOKIE = "imarker_token"


def token_guard(token: str):
    """Middleware answering 401 unless the request carries ``token``.

    Accepted: the ``token`` query parameter (the printed URL; the response then sets
    :data:`TOKEN_COOKIE` so the page's own requests and its websocket carry it), the cookie, or
    an ``Authorization: token <token>`` header. Compared in constant time.
    """

    def given(request: web.Request) -> tuple[str, bool]:
        query = request.query.get("token")
        if query is not None:
            return query, True
        auth = request.headers.get("Authorization", "")
        if auth.lower().startswith("token "):
            return auth[6:].strip(), False
        return request.cookies.get(TOKEN_COOKIE, ""), False

    @web.middleware
    async def guard(request: web.Request, handler):
        value, from_query = given(request)
        if not hmac.compare_digest(value.encode(), token.encode()):
            return _json_error(401, "refused: this GUI needs its token; open the URL with ?token=... that the server printed")
        response = await handler(request)
        if from_query and isinstance(response, web.StreamResponse) and not response.prepared:
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="Strict")
        return response

    return guard


def _refusals(handler):
    """Turn an :class:`ImarkerError` of a route into a 400 with the reason (shown beside the control)."""

    async def wrapped(request: web.Request) -> web.Response:
        try:
            return await handler(request)
        except FileExists as exc:  # the page asks before it overwrites
            return web.json_response({"error": str(exc), "exists": True}, status=409)
        except ImarkerError as exc:
            return _json_error(400, str(exc))
        except (TimeoutError, asyncio.TimeoutError):
            return _json_error(504, "the GUI worker did not answer within 30 s; try again")
        except web.HTTPException:  # aiohttp's own answers: 413 for a body over client_max_size
            raise
        except Exception as exc:  # noqa: BLE001 - a bug in one request must not take the server down
            log.warning("gui: %s failed: %r", request.path, exc)
            return _json_error(500, f"internal error: {type(exc).__name__}: {exc}")

    return wrapped


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise ImarkerError(f"request body gives key {next(k for k in keys if keys.count(k) > 1)!r} twice")
    return dict(pairs)


async def _body_json(request: web.Request) -> dict[str, Any]:
    try:
        data = json.loads(await request.text(), object_pairs_hook=_unique_pairs)
    except ImarkerError:  # a key given twice (ImarkerError is a ValueError: keep its message)
        raise
    except (ValueError, UnicodeDecodeError, RecursionError):  # RecursionError: nesting too deep
        raise ImarkerError("request body must be a JSON object") from None
    if not isinstance(data, dict):
        raise ImarkerError("request body must be a JSON object")
    return data


class GuiApi:
    """The GUI's routes, one method each, over one :class:`LiveSession`.

    Parameter edits are read-modify-write of the one current configuration, so they hold
    :attr:`lock`; everything that touches the pipeline runs in the session's worker thread.
    """

    def __init__(self, session: LiveSession, out_dir: str | Path) -> None:
        self.session = session
        self.out_dir = Path(out_dir)
        self.read_only = set(path_keys())
        self.lock = asyncio.Lock()
        self.static_files = {p.name: p for p in STATIC.iterdir() if p.is_file() and p.suffix in _TYPES}

    def routes(self) -> list[web.RouteDef]:
        """Every route of the API (the websocket is the hub's)."""
        r = _refusals
        return [
            web.get("/", self.index),
            web.get("/static/{name}", self.static),
            web.get("/api/schema", self.schema),
            web.get("/api/state", self.get_state),
            web.post("/api/set", r(self.set_params)),
            web.post("/api/eyedropper", r(self.eyedropper)),
            web.post("/api/pause", r(self.pause)),
            web.post("/api/step", r(self.step)),
            web.post("/api/snapshot", r(self.snapshot)),
            web.post("/api/export", r(self.export)),
            web.post("/api/config", r(self.load)),
            web.post("/api/reset", r(self.reset)),
        ]

    async def in_worker(self, fn, *args, **kw):
        """Run ``fn(*args, **kw)`` in the session's worker thread and await its result."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, lambda: self.session.call(lambda: fn(*args, **kw)))

    def state(self) -> dict[str, Any]:
        """The page's view of the session: configuration, sections, source, pause, last frame."""
        session = self.session
        cfg = session.config
        return {
            "config": config_to_dict(cfg),
            "flat": flatten_config(cfg),
            "sections": mode_sections(cfg.mode),
            "source": session.source_name,
            "is_pair": session.is_pair,
            "paused": session.paused,
            "out_dir": str(self.out_dir),
            "intrinsics": session.intrinsics_origin,
            "current": session.current(),
        }

    async def _apply(self, cfg: PipelineConfig) -> web.Response:
        await self.in_worker(self.session.apply_config, cfg)
        return web.json_response(self.state())

    async def index(self, request: web.Request) -> web.Response:
        return web.FileResponse(self.static_files["index.html"], headers={"Cache-Control": "no-cache"})

    async def static(self, request: web.Request) -> web.StreamResponse:
        path = self.static_files.get(request.match_info["name"])
        if path is None:
            return _json_error(404, "no such file")
        return web.FileResponse(path, headers={"Content-Type": _TYPES[path.suffix], "Cache-Control": "no-cache"})

    async def schema(self, request: web.Request) -> web.Response:
        return web.json_response({
            "controls": control_specs(),
            "sections": {m.value: mode_sections(m) for m in Mode},
            "views": list(VIEWS),
            "read_only": sorted(self.read_only),
            "suggestions": {"reveal.masking.color": list(COLOR_PRESETS), "marker.dictionary": dictionary_names()},
            "presets": {k: [list(lo), list(hi)] for k, (lo, hi) in COLOR_PRESETS.items()},
            "json_schema": PipelineConfig.model_json_schema(),
        })

    async def get_state(self, request: web.Request) -> web.Response:
        return web.json_response(self.state())

    async def set_params(self, request: web.Request) -> web.Response:
        changes = check_changes(await _body_json(request), self.read_only)
        async with self.lock:
            current = self.session.config
            check_dictionary_files(changes, current.marker.dictionaries)
            cfg = with_overrides(current, changes)
            check_read_only_kept(flatten_config(cfg), flatten_config(current), self.read_only)
            return await self._apply(cfg)

    async def reset(self, request: web.Request) -> web.Response:
        """Defaults back, for everything or one section (``{"section": ...}``); mode and file keys stay."""
        data = await _body_json(request)
        async with self.lock:
            current = self.session.config
            flat = flatten_config(current)
            section_of = {spec["key"]: spec["section"] for spec in control_specs()}
            changes = reset_changes(data, flat, flatten_config(PipelineConfig()), section_of, {"mode", *self.read_only})
            cfg = with_overrides(current, changes) if changes else current
            return await self._apply(cfg)

    async def eyedropper(self, request: web.Request) -> web.Response:
        region, seq = eyedropper_request(await _body_json(request))
        async with self.lock:
            check_eyedropper_mode(self.session.config.mode)
            lower, upper = await self.in_worker(self.session.eyedropper, region, seq)
            hint = await self.in_worker(self.session.eyedropper_hint, region)
            cfg = with_overrides(self.session.config, {"reveal.masking.hsv_lower": lower, "reveal.masking.hsv_upper": upper})
            await self.in_worker(self.session.apply_config, cfg)
            # the new range may reveal the marker the region lies on (cells decode inverted)
            hint = hint or await self.in_worker(self.session.eyedropper_hint, region)
            return web.json_response({**self.state(), "hint": hint})

    async def pause(self, request: web.Request) -> web.Response:
        await self.in_worker(self.session.pause, pause_request(await _body_json(request)))
        return web.json_response(self.state())

    async def step(self, request: web.Request) -> web.Response:
        await self.in_worker(self.session.step)
        return web.json_response(self.state())

    async def snapshot(self, request: web.Request) -> web.Response:
        name = file_name(await _body_json(request), "snapshot")
        files = await self.in_worker(self.session.snapshot, self.out_dir, name)
        return web.json_response({"files": files, "out_dir": str(self.out_dir)})

    async def export(self, request: web.Request) -> web.Response:
        # NAME.yaml (the CLI's config) and NAME.ros.yaml (ROS 2 ros__parameters, for imarker-ros
        # --ros-args --params-file and ros2 launch); "format": "ros" returns the latter's text
        from ..rosmsg.params import dump_ros_params

        body = await _body_json(request)
        path = output_path(self.out_dir, file_name(body, "imarker"), ".yaml")
        ros_path = output_path(self.out_dir, path.name[: -len(".yaml")], ".ros.yaml")
        text, ros_text = dump_config(self.session.config), dump_ros_params(self.session.config)
        check_overwrite(path, body, text)
        check_overwrite(ros_path, body, ros_text)
        write_text(path, text)  # atomic: a full disk leaves no truncated export
        write_text(ros_path, ros_text)
        ros = body.get("format") == "ros"
        return web.json_response({"file": (ros_path if ros else path).name, "out_dir": str(self.out_dir),
                                  "yaml": ros_text if ros else text, "ros_file": ros_path.name})

    async def load(self, request: web.Request) -> web.Response:
        try:
            text = (await request.read()).decode("utf-8")
        except UnicodeDecodeError:
            raise ImarkerError("the uploaded config must be UTF-8 YAML text") from None
        try:
            data = load_yaml(text, UniqueKeyLoader)
        except yaml.YAMLError as exc:
            raise ImarkerError(f"the uploaded config is not valid YAML: {yaml_problem(exc)}") from None
        from ..rosmsg.params import is_ros_params, parse_ros_params

        # the CLI's YAML or a ROS params file (its node options do not apply to the GUI)
        cfg = parse_ros_params(data, source="the uploaded config")[0] if is_ros_params(data) else config_from_dict(data or {})
        async with self.lock:
            check_dictionary_files({"marker.dictionary": cfg.marker.dictionary}, self.session.config.marker.dictionaries)
            current = flatten_config(self.session.config)
            keep = keep_read_only(flatten_config(cfg), current, self.read_only)
            cfg = with_overrides(cfg, keep) if keep else cfg
            check_read_only_kept(flatten_config(cfg), current, self.read_only)
            return await self._apply(cfg)


#: the application's websocket hub and route handlers (``app[HUB]``, ``app[API]``)
HUB = web.AppKey("hub", Hub)
API = web.AppKey("api", GuiApi)


def make_app(session: LiveSession, out_dir: str | Path, hosts: set[str], token: str | None = None) -> web.Application:
    """The aiohttp application serving ``session``; ``hosts`` as from :func:`allowed_hosts`.

    With ``token``, every route and the websocket need it (:func:`token_guard`).
    ``app[HUB]`` is the websocket :class:`~imarker.gui.hub.Hub`; publish packets to it.
    """
    api = GuiApi(session, out_dir)
    hub = Hub(session)
    guards = [host_guard(set(hosts))] + ([token_guard(token)] if token else [])
    app = web.Application(middlewares=guards, client_max_size=2 * 1024 * 1024)
    app.add_routes([*api.routes(), web.get("/ws", hub.handle)])
    app[API] = api
    app[HUB] = hub
    return app


def _bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: a free one)."""
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
        sock = socket.socket(family, kind, proto)
    except OSError as exc:
        raise ImarkerError(f"cannot listen on {_fmt(host, port)}: {exc.strerror}; choose another --host") from None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise ImarkerError(f"cannot listen on {_fmt(host, port)}: {exc.strerror}; choose another --port") from None
    sock.setblocking(False)
    return sock


class GuiServer:
    """Serve a :class:`LiveSession` on ``host:port`` (port 0 picks a free port).

    ``start()`` runs the server in a background thread and returns once it listens
    (:attr:`url` is then known); ``serve_forever()`` runs it in the calling thread.

    ``token``: required by every request (see :func:`token_guard`). ``None`` (the default)
    makes a random one when ``host`` is not a loopback address and none on loopback; ``""``
    turns it off, on a loopback host only (elsewhere it is refused). :attr:`url` includes it.
    """

    def __init__(self, session: LiveSession, host: str = "127.0.0.1", port: int = 8765, out_dir: str | Path = "imarker-gui-out",
                 token: str | None = None) -> None:
        if not 0 <= int(port) <= 65535:
            raise ImarkerError(f"port must be in 0-65535, got {port}")
        if token is None:
            token = "" if is_loopback(host) else secrets.token_urlsafe(24)
        if token == "" and not is_loopback(host):
            raise ImarkerError(f"an empty token would serve the API to anyone who can reach {host}; the token can be "
                               "off only on a loopback host (127.0.0.1, ::1): leave --token out for a random one")
        if token and (len(token) < 8 or not all(c.isalnum() or c in "-_." for c in token)):
            raise ImarkerError("token must be at least 8 characters of letters, digits, - _ .")
        self.token = token
        self.session = session
        self.host = host
        self.port = int(port)
        self.out_dir = Path(out_dir)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else ("::1" if self.host == "::" else self.host)
        return f"http://{_fmt(host, self.port)}/" + (f"?token={self.token}" if self.token else "")

    async def _start(self) -> None:
        self._loop = asyncio.get_running_loop()
        sock = _bind(self.host, self.port)
        self.port = sock.getsockname()[1]
        app = make_app(self.session, self.out_dir, allowed_hosts(self.host, self.port), self.token or None)
        hub = app[HUB]
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        await web.SockSite(self._runner, sock).start()
        loop = self._loop

        def deliver(packet) -> None:
            if loop.is_closed():  # shutting down: the worker may publish one last frame
                return
            try:
                loop.call_soon_threadsafe(hub.publish, packet)
            except RuntimeError:  # closed between the check and the call
                pass

        self.session.on_packet = deliver
        self.session.start()

    async def _stop(self) -> None:
        self.session.on_packet = None
        if self._runner is not None:
            await self._runner.cleanup()

    def start(self, timeout: float = 20.0) -> "GuiServer":
        def target() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self._start())
            except BaseException as exc:
                self._error = exc
                self._ready.set()
                return
            self._ready.set()
            loop.run_forever()
            loop.run_until_complete(self._stop())
            loop.close()

        self._thread = threading.Thread(target=target, name="imarker-gui-server", daemon=True)
        self._thread.start()
        self._ready.wait(timeout)
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        self.session.stop()
        if self._loop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10)

    def serve_forever(self, on_ready=None) -> None:
        async def main() -> None:
            await self._start()
            if on_ready is not None:
                on_ready(self)
            try:
                await asyncio.Event().wait()
            finally:
                self.session.on_packet = None
                await asyncio.get_running_loop().run_in_executor(None, self.session.stop)
                await self._stop()

        try:
            asyncio.run(main())
        finally:
            self.session.stop()
