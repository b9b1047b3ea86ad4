"""The GUI's aiohttp app: static page, JSON API, websocket stream of the watched views.

Security: the server answers only requests whose ``Host`` names the address it is bound to
(loopback aliases when bound to loopback) and whose ``Origin``, when present, is that same
address (both refused with 403 otherwise: no DNS rebinding, no cross-site requests). No endpoint
takes a server path: snapshots and exports go to one folder under names checked by
:func:`imarker.gui.files.safe_file_name`, configs are loaded from the request body, and the keys
that name files (``camera``, ``reveal.spatial.rig``) are read-only.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

import yaml
from aiohttp import WSMsgType, web

from ..config import COLOR_PRESETS, PipelineConfig, config_from_dict, config_to_dict, dump_config, flatten_config, with_overrides
from ..dictionaries import dictionary_names
from ..types import ImarkerError, Mode
from .controls import control_specs, mode_sections, path_keys
from .files import output_path, safe_file_name
from .worker import VIEWS, LiveSession, Packet

__all__ = ["GuiServer", "allowed_hosts", "make_app"]

log = logging.getLogger("imarker")

STATIC = Path(__file__).with_name("static")
_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".png": "image/png", ".svg": "image/svg+xml"}
_LOOPBACK = ("127.0.0.1", "localhost", "::1")
#: how long a client may take to acknowledge a frame before the next one is sent anyway, s
ACK_TIMEOUT = 1.0


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _fmt(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def allowed_hosts(host: str, port: int) -> set[str]:
    """``Host`` header values (``name:port``, lower case) the server accepts when bound to ``host``.

    Loopback binds accept the loopback aliases; a wildcard bind (``0.0.0.0``, ``::``) accepts
    the loopback aliases, this machine's host names and their addresses; any other bind accepts
    exactly that address.
    """
    names = {host.lower()}
    if _is_loopback(host) or host in ("0.0.0.0", "::", ""):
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


class _Hub:
    """The latest packet and the connected websocket clients (event-loop side)."""

    def __init__(self) -> None:
        self.packet: Packet | None = None
        self.clients: dict[web.WebSocketResponse, dict[str, Any]] = {}

    def publish(self, packet: Packet) -> None:
        self.packet = packet
        for state in self.clients.values():
            state["event"].set()

    def views(self) -> set[str]:
        out: set[str] = set()
        for state in self.clients.values():
            out |= state["views"]
        return out

    def max_width(self) -> int | None:
        """The widest display of any watching client (None: some client wants full size)."""
        widths = [st["width"] for st in self.clients.values() if st["views"]]
        return None if not widths or None in widths else max(widths)


def make_app(session: LiveSession, out_dir: str | Path, hosts: set[str]) -> web.Application:
    """The aiohttp application serving ``session``; ``hosts`` as from :func:`allowed_hosts`."""
    out_dir = Path(out_dir)
    static_files = {p.name: p for p in STATIC.iterdir() if p.is_file() and p.suffix in _TYPES}
    hub = _Hub()
    lock = asyncio.Lock()  # edits are read-modify-write of the one current configuration
    read_only = set(path_keys())

    @web.middleware
    async def guard(request: web.Request, handler):
        host = (request.headers.get("Host") or "").lower()
        if host not in hosts:
            return _json_error(403, f"refused: Host {host!r} is not this server; open the URL the server printed")
        origin = request.headers.get("Origin")
        if origin is not None and origin.lower() not in {f"http://{h}" for h in hosts}:
            return _json_error(403, f"refused: foreign Origin {origin!r}")
        return await handler(request)

    app = web.Application(middlewares=[guard], client_max_size=2 * 1024 * 1024)

    async def in_worker(fn, *args, **kw):
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, lambda: session.call(lambda: fn(*args, **kw)))

    async def body_json(request: web.Request) -> dict[str, Any]:
        try:
            data = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ImarkerError("request body must be a JSON object") from None
        if not isinstance(data, dict):
            raise ImarkerError("request body must be a JSON object")
        return data

    def state() -> dict[str, Any]:
        cfg = session.config
        return {
            "config": config_to_dict(cfg),
            "flat": flatten_config(cfg),
            "sections": mode_sections(cfg.mode),
            "source": session.source_name,
            "is_pair": session.is_pair,
            "paused": session.paused,
            "out_dir": str(out_dir),
            "current": session.current(),
        }

    async def apply(cfg: PipelineConfig) -> web.Response:
        await in_worker(session.apply_config, cfg)
        return web.json_response(state())

    def api(handler):
        async def wrapped(request: web.Request) -> web.Response:
            try:
                return await handler(request)
            except ImarkerError as exc:  # the refusal reason, shown next to the control
                return _json_error(400, str(exc))
        return wrapped

    async def index(request: web.Request) -> web.Response:
        return web.FileResponse(static_files["index.html"], headers={"Cache-Control": "no-cache"})

    async def static(request: web.Request) -> web.StreamResponse:
        path = static_files.get(request.match_info["name"])
        if path is None:
            return _json_error(404, "no such file")
        return web.FileResponse(path, headers={"Content-Type": _TYPES[path.suffix], "Cache-Control": "no-cache"})

    async def schema(request: web.Request) -> web.Response:
        return web.json_response({
            "controls": control_specs(),
            "sections": {m.value: mode_sections(m) for m in Mode},
            "views": list(VIEWS),
            "read_only": sorted(read_only),
            "suggestions": {"reveal.masking.color": list(COLOR_PRESETS), "marker.dictionary": dictionary_names()},
            "presets": {k: [list(lo), list(hi)] for k, (lo, hi) in COLOR_PRESETS.items()},
            "json_schema": PipelineConfig.model_json_schema(),
        })

    async def get_state(request: web.Request) -> web.Response:
        return web.json_response(state())

    @api
    async def set_params(request: web.Request) -> web.Response:
        changes = (await body_json(request)).get("changes")
        if not isinstance(changes, dict) or not changes:
            raise ImarkerError('body must be {"changes": {"dotted.key": value, ...}}')
        for key in changes:
            if key in read_only or any(key.startswith(k + ".") for k in read_only):
                raise ImarkerError(f"{key} names a file and is set on the command line (--camera, --rig), not in the GUI")
        async with lock:
            return await apply(with_overrides(session.config, changes))

    @api
    async def eyedropper(request: web.Request) -> web.Response:
        data = await body_json(request)
        region = data.get("region")
        if not isinstance(region, list):
            raise ImarkerError("region must be [x, y] or [x0, y0, x1, y1] in raw-image pixels")
        seq = data.get("seq")
        async with lock:
            if session.config.mode is not Mode.MASKING:
                raise ImarkerError("the eyedropper sets the masking colour range; switch the mode to masking first")
            lower, upper = await in_worker(session.eyedropper, region, seq if isinstance(seq, int) else None)
            cfg = with_overrides(session.config, {"reveal.masking.hsv_lower": lower, "reveal.masking.hsv_upper": upper})
            resp = await apply(cfg)
        return resp

    @api
    async def pause(request: web.Request) -> web.Response:
        await in_worker(session.pause, bool((await body_json(request)).get("paused", True)))
        return web.json_response(state())

    @api
    async def step(request: web.Request) -> web.Response:
        await in_worker(session.step)
        return web.json_response(state())

    def _name(data: dict[str, Any], default_prefix: str) -> str:
        name = data.get("name") or time.strftime(f"{default_prefix}-%Y%m%d-%H%M%S")
        return safe_file_name(str(name))

    @api
    async def snapshot(request: web.Request) -> web.Response:
        name = _name(await body_json(request), "snapshot")
        files = await in_worker(session.snapshot, out_dir, name)
        return web.json_response({"files": files, "out_dir": str(out_dir)})

    @api
    async def export(request: web.Request) -> web.Response:
        # NAME.yaml (the CLI's config) and NAME.ros.yaml (ROS 2 ros__parameters, for imarker-ros
        # --ros-args --params-file and ros2 launch); "format": "ros" returns the latter's text
        from ..rosmsg.params import dump_ros_params

        body = await body_json(request)
        name = _name(body, "imarker")
        path = output_path(out_dir, name, ".yaml")
        ros_path = output_path(out_dir, path.name[: -len(".yaml")], ".ros.yaml")
        text, ros_text = dump_config(session.config), dump_ros_params(session.config)
        out_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        ros_path.write_text(ros_text, encoding="utf-8")
        ros = body.get("format") == "ros"
        return web.json_response({"file": (ros_path if ros else path).name, "out_dir": str(out_dir),
                                  "yaml": ros_text if ros else text, "ros_file": ros_path.name})

    @api
    async def load(request: web.Request) -> web.Response:
        text = await request.text()
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ImarkerError(f"the uploaded config is not valid YAML: {exc}") from None
        from ..rosmsg.params import is_ros_params, parse_ros_params

        # the CLI's YAML or a ROS params file (its node options do not apply to the GUI)
        cfg = parse_ros_params(data, source="the uploaded config")[0] if is_ros_params(data) else config_from_dict(data or {})
        current = flatten_config(session.config)
        new = flatten_config(cfg)
        keep = {}
        for key in read_only:
            if new.get(key) is None:
                keep[key] = current.get(key)
            elif new[key] != current.get(key):
                raise ImarkerError(
                    f"the uploaded config sets {key}={new[key]!r}; file paths are set on the command line "
                    f"(--camera, --rig), not by upload (current: {current.get(key)!r})"
                )
        async with lock:
            return await apply(with_overrides(cfg, keep) if keep else cfg)

    async def ws_handler(request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        st: dict[str, Any] = {"views": set(), "width": None, "event": asyncio.Event(), "acked": True}
        hub.clients[ws] = st
        sender = asyncio.create_task(_send_loop(ws, st))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    data = json.loads(msg.data)
                except json.JSONDecodeError:
                    continue
                if data.get("type") == "views" and isinstance(data.get("views"), list):
                    st["views"] = {v for v in data["views"] if v in VIEWS}
                    width = data.get("width")
                    st["width"] = int(width) if isinstance(width, (int, float)) and width >= 16 else None
                    session.set_views(hub.views(), hub.max_width())
                    st["event"].set()
                elif data.get("type") == "ack":
                    st["acked"] = True
                    st["event"].set()
        finally:
            sender.cancel()
            hub.clients.pop(ws, None)
            session.set_views(hub.views(), hub.max_width())
        return ws

    async def _send_loop(ws: web.WebSocketResponse, st: dict[str, Any]) -> None:
        last = 0
        while not ws.closed:
            try:
                await asyncio.wait_for(st["event"].wait(), timeout=ACK_TIMEOUT)
            except asyncio.TimeoutError:
                st["acked"] = True  # a lost ack must not stall the stream
            st["event"].clear()
            packet = hub.packet
            if packet is None or packet.seq == last or not st["acked"]:
                continue
            images = [v for v in VIEWS if v in st["views"] and v in packet.jpegs]
            await ws.send_str(json.dumps({"type": "frame", **packet.meta, "images": images}))
            for v in images:
                name = v.encode()
                await ws.send_bytes(bytes([len(name)]) + name + packet.jpegs[v])
            st["acked"] = False
            last = packet.seq

    app.router.add_get("/", index)
    app.router.add_get("/static/{name}", static)
    app.router.add_get("/api/schema", schema)
    app.router.add_get("/api/state", get_state)
    app.router.add_post("/api/set", set_params)
    app.router.add_post("/api/eyedropper", eyedropper)
    app.router.add_post("/api/pause", pause)
    app.router.add_post("/api/step", step)
    app.router.add_post("/api/snapshot", snapshot)
    app.router.add_post("/api/export", export)
    app.router.add_post("/api/config", load)
    app.router.add_get("/ws", ws_handler)
    app["hub"] = hub
    return app


class GuiServer:
    """Serve a :class:`LiveSession` on ``host:port`` (port 0 picks a free port).

    ``start()`` runs the server in a background thread and returns once it listens
    (:attr:`url` is then known); ``serve_forever()`` runs it in the calling thread.
    """

    def __init__(self, session: LiveSession, host: str = "127.0.0.1", port: int = 8765, out_dir: str | Path = "imarker-gui-out") -> None:
        if not 0 <= int(port) <= 65535:
            raise ImarkerError(f"port must be in 0-65535, got {port}")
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
        return f"http://{_fmt(host, self.port)}/"

    async def _start(self) -> None:
        self._loop = asyncio.get_running_loop()
        hosts: set[str] = set()
        app = make_app(self.session, self.out_dir, hosts)
        hub: _Hub = app["hub"]
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            raise ImarkerError(f"cannot listen on {_fmt(self.host, self.port)}: {exc.strerror}; choose another --port") from None
        self.port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        hosts.update(allowed_hosts(self.host, self.port))
        loop = self._loop
        self.session.on_packet = lambda p: loop.call_soon_threadsafe(hub.publish, p)
        self.session.start()

    async def _stop(self) -> None:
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
                await self._stop()

        try:
            asyncio.run(main())
        finally:
            self.session.stop()
