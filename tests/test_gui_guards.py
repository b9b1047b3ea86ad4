"""The GUI's guards, route by route: read-only file keys in every spelling, malformed requests,
websocket messages, the worker surviving rejected edits and failing frames, and the token
required off loopback."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest
from http_helpers import http_request
import yaml

from imarker.cli.common import open_sources
from imarker.config import PipelineConfig
from imarker.gui.rules import check_changes, check_read_only_kept, client_message, client_views, expand_keys, pause_request
from imarker.sources.base import Source
from imarker.types import Frame, ImarkerError

aiohttp = pytest.importorskip("aiohttp")

SIM = "sim:frames=4,width=160,height=120,markers=1"
SECRET = "/etc/passwd"

#: every spelling of an edit that would set a file key
FILE_KEY_SPELLINGS = [
    {"camera": SECRET},
    {"reveal.spatial.rig": SECRET},
    {"reveal.spatial": {"rig": SECRET}},
    {"reveal.spatial": {"rig": SECRET, "mirrored": "yes"}},
    {"reveal": {"spatial": {"rig": SECRET}}},
    {"reveal": {"spatial.rig": SECRET}},
    {"reveal.spatial": {"check_every": 3}},  # a parent object without the key: would reset rig
    {" reveal.spatial.rig ": SECRET},
    {"reveal. spatial .rig": SECRET},
    {"reveal.spatial.rig.x": SECRET},
    {"reveal": SECRET},
    {"reveal.spatial": SECRET},
    {"reveal.spatial": None},
]


# ---- the pure rules -------------------------------------------------------------------------------
def test_expand_keys_walks_nested_and_dotted_spellings():
    assert expand_keys({"reveal.spatial": {"rig": 1}, "a": 2}) == ["reveal.spatial", "reveal.spatial.rig", "a"]
    assert expand_keys({" reveal . spatial ": {"rig": 1}}) == ["reveal.spatial", "reveal.spatial.rig"]


@pytest.mark.parametrize("changes", FILE_KEY_SPELLINGS, ids=lambda c: json.dumps(c))
def test_every_spelling_of_a_file_key_is_refused(changes):
    from imarker.config import flatten_config, with_overrides
    from imarker.gui.controls import path_keys

    read_only = path_keys()
    current = PipelineConfig(reveal={"spatial": {"rig": "kept.yaml"}})
    with pytest.raises(ImarkerError):
        check_changes({"changes": changes}, read_only)
        new = with_overrides(current, changes)  # only reached when the syntactic check passed
        check_read_only_kept(flatten_config(new), flatten_config(current), read_only)


def test_pause_request_accepts_only_booleans():
    assert pause_request({"paused": False}) is False and pause_request({}) is True
    for bad in ("no", "false", 0, 1, None, [], {}):
        with pytest.raises(ImarkerError, match="paused must be true or false"):
            pause_request({"paused": bad})


def test_client_messages_of_any_shape_are_parsed_or_ignored():
    assert client_message("[1,2]") == [1, 2] and client_message("null") is None
    assert client_message("[" * 100000) is None and client_message("{bad") is None
    for data in ([1, 2], None, "x", 3, {"type": "views", "views": "all"}, {"type": "views", "views": [1, None]}):
        got = client_views(data, ["raw"])
        assert got is None or got[0] == set()
    assert client_views({"type": "views", "views": ["raw"], "width": float("inf")}, ["raw"]) == ({"raw"}, None)
    assert client_views({"type": "views", "views": ["raw"], "width": True}, ["raw"]) == ({"raw"}, None)
    assert client_views({"type": "views", "views": ["raw"], "width": 640.7}, ["raw"]) == ({"raw"}, 640)


# ---- the server -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from imarker.gui.server import GuiServer
    from imarker.gui.worker import LiveSession

    out = tmp_path_factory.mktemp("gui-guards")
    session = LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), max_fps=20)
    srv = GuiServer(session, port=0, out_dir=out).start()
    _wait_frame(session)
    yield srv
    srv.stop()


def _wait_frame(session, after: int = 0, timeout: float = 30.0) -> int:
    deadline = time.time() + timeout
    while session.packet is None or session.packet.seq <= after or session.packet.meta.get("frame") is None:
        assert time.time() < deadline, "no new frame from the worker"
        time.sleep(0.05)
    return session.packet.seq


def _request(port, method, path, body=None, headers=None, host=None):
    return http_request(port, method, path, body, headers, host)


def _req(srv, method, path, body=None, headers=None):
    status, data, _ = _request(srv.port, method, path, body, headers)
    return status, data


@pytest.mark.parametrize("changes", FILE_KEY_SPELLINGS, ids=lambda c: json.dumps(c))
def test_set_refuses_every_spelling_of_a_file_key(server, changes):
    status, data = _req(server, "POST", "/api/set", {"changes": changes})
    if SECRET in json.dumps(changes):
        assert status == 400, data
    assert server.session.config.reveal.spatial.rig is None and server.session.config.camera is None


@pytest.mark.parametrize("text", [
    "camera: /etc/passwd\n",
    "reveal:\n  spatial:\n    rig: /etc/passwd\n",
    "reveal: {spatial: {rig: /etc/passwd, mirrored: 'yes'}}\nmode: spatial\n",
])
def test_config_upload_refuses_file_keys(server, text):
    status, data = _req(server, "POST", "/api/config", text, {"Content-Type": "text/plain"})
    assert status == 400 and "file paths are set on the command line" in data["error"]
    assert server.session.config.reveal.spatial.rig is None


MALFORMED = [b"not json", b"[1, 2]", b"null", b'"x"', b"3", b"[" * 50000 + b"]" * 50000,
             b'{"a":' * 5000 + b"1" + b"}" * 5000, b"\xff\xfe", b'{"changes": 1e400}', b""]
POST_ROUTES = ["/api/set", "/api/eyedropper", "/api/pause", "/api/snapshot", "/api/export", "/api/config", "/api/step"]


@pytest.mark.parametrize("route", POST_ROUTES)
def test_malformed_bodies_are_refused_on_every_route(server, route):
    for body in MALFORMED:
        status, data = _req(server, "POST", route, body)
        assert status in (200, 400), (route, body[:20], status, data)
        assert isinstance(data, dict) and (status == 200 or data.get("error"))
    assert _req(server, "GET", "/api/state")[0] == 200


@pytest.mark.parametrize("region", ["x", [1], [1, 2, 3], ["a", "b"], [True, False], [[1], [2]], [1e400, 1],
                                    [1e300, 1e300], [None, None], {"x": 1}, [-1e9, -1e9, -1e9, -1e9]])
def test_malformed_eyedropper_regions_are_refused(server, region):
    body = json.dumps({"region": region}).replace("Infinity", "1e400")
    status, data = _req(server, "POST", "/api/eyedropper", body)
    assert status == 400 and "region" in data["error"]


def test_paused_must_be_a_boolean(server):
    assert _req(server, "POST", "/api/pause", {"paused": False})[1]["paused"] is False
    status, data = _req(server, "POST", "/api/pause", {"paused": "no"})
    assert status == 400 and not server.session.paused
    assert _req(server, "POST", "/api/pause", {"paused": True})[1]["paused"] is True
    assert _req(server, "POST", "/api/pause", {"paused": False})[1]["paused"] is False


def test_get_routes_and_unknown_paths(server):
    for path in ("/", "/static/app.js", "/api/schema", "/api/state"):
        assert _req(server, "GET", path)[0] == 200
    for path in ("/static/../server.py", "/static/%2e%2e%2fserver.py", "/api/nope", "/static/"):
        assert _req(server, "GET", path)[0] in (403, 404)


def test_worker_survives_rejected_edits(server):
    assert _req(server, "POST", "/api/pause", {"paused": False})[0] == 200
    for key, value in [("postprocess.open_kernel", 999999), ("postprocess.median_kernel", 100001),
                       ("postprocess.blur_kernel", 99999), ("marker.size", "nan"), ("reveal.masking.value_ratio", 1e400),
                       ("mode", "spatial")]:
        status, data = _req(server, "POST", "/api/set", json.dumps({"changes": {key: value}}).replace("Infinity", "1e400"))
        assert status == 400, (key, data)
    seq = server.session.packet.seq
    assert _req(server, "POST", "/api/set", {"changes": {"postprocess.blur_kernel": 3}})[0] == 200
    assert _wait_frame(server.session, seq) > seq
    assert _req(server, "POST", "/api/set", {"changes": {"postprocess.blur_kernel": 0}})[0] == 200


def test_websocket_survives_malformed_messages_and_non_acking_clients(server):
    assert _req(server, "POST", "/api/pause", {"paused": False})[0] == 200
    port = server.port

    async def scenario():
        async with aiohttp.ClientSession() as http:
            async with http.ws_connect(f"http://127.0.0.1:{port}/ws", headers={"Host": f"127.0.0.1:{port}"}) as ws:
                for text in ["[1,2]", "null", "3", '"x"', "{", "[" * 60000, '{"type": "views", "width": 1e400}',
                             '{"type": "views", "views": ["raw"], "width": 1e400}',
                             '{"type": "set", "changes": {"camera": "/etc/passwd"}}',
                             '{"type": "views", "views": [["raw"]], "width": "wide"}']:
                    await ws.send_str(text)
                await ws.send_bytes(b"\x00\x01")
                await ws.send_str(json.dumps({"type": "views", "views": ["raw"], "width": 64}))
                frames = 0
                t0 = time.time()
                while frames < 3 and time.time() - t0 < 20:  # never acks: still gets a frame per ACK_TIMEOUT
                    msg = await ws.receive(timeout=20)
                    if msg.type == aiohttp.WSMsgType.TEXT and json.loads(msg.data).get("type") == "frame":
                        frames += 1
                return frames

    assert asyncio.run(scenario()) == 3
    assert server.session.config.camera is None


class _FailingSource(Source):
    """Two good frames, then a frame that makes the pipeline raise a non-ImarkerError, then a source error."""

    def __init__(self) -> None:
        super().__init__("failing")

    @property
    def length(self):
        return None

    def _frames(self):
        for i in range(2):
            yield Frame(np.full((48, 64, 3), 90, np.uint8), index=i, timestamp=i / 30)
        yield Frame(np.full((48, 64, 3), 90, np.uint8), index=2, timestamp=2 / 30, meta={"explode": True})
        raise RuntimeError("camera unplugged")


def test_worker_survives_failing_frames_and_sources(monkeypatch):
    from imarker.gui.worker import LiveSession
    from imarker.pipeline import Pipeline

    real = Pipeline.process

    def process(self, frame):
        if frame.meta.get("explode"):
            raise ValueError("a bug in one stage")
        return real(self, frame)

    monkeypatch.setattr(Pipeline, "process", process)
    session = LiveSession(lambda mode: _FailingSource(), PipelineConfig(), max_fps=50)
    session.start()
    try:
        deadline = time.time() + 20
        while "camera unplugged" not in (session.packet.meta.get("error", "") if session.packet else ""):
            assert time.time() < deadline, session.packet and session.packet.meta
            time.sleep(0.05)
        assert session._thread.is_alive() and session.paused
        assert session.call(lambda: 42) == 42  # still answers commands
    finally:
        session.stop()


def test_unreadable_source_fails_at_start_up(tmp_path):
    from imarker.gui.worker import LiveSession

    bad = tmp_path / "bad.png"
    bad.write_bytes(b"garbage")
    with pytest.raises(ImarkerError, match="bad.png"):
        LiveSession(lambda mode: open_sources([str(bad)], mode), PipelineConfig())


# ---- the token off loopback ------------------------------------------------------------------------
def test_token_is_required_off_loopback(tmp_path):
    from imarker.gui.server import TOKEN_COOKIE, GuiServer
    from imarker.gui.worker import LiveSession

    session = LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), max_fps=10)
    srv = GuiServer(session, host="0.0.0.0", port=0, out_dir=tmp_path).start()
    try:
        _wait_frame(session)
        token = srv.token
        assert len(token) >= 24 and srv.url.endswith(f"/?token={token}")
        port = srv.port
        for path in ("/", "/static/app.js", "/api/schema", "/api/state"):
            assert _request(port, "GET", path)[0] == 401
            assert _request(port, "GET", path + "?token=wrong" + token)[0] == 401
            assert _request(port, "GET", path, headers={"Cookie": f"{TOKEN_COOKIE}=nope"})[0] == 401
        for route in POST_ROUTES:
            assert _request(port, "POST", route, {"paused": True})[0] == 401
        assert session.paused is False
        status, _, cookie = _request(port, "GET", f"/?token={token}")
        assert status == 200 and cookie.startswith(f"{TOKEN_COOKIE}={token}") and "HttpOnly" in cookie
        assert _request(port, "GET", "/api/state", headers={"Cookie": f"{TOKEN_COOKIE}={token}"})[0] == 200
        assert _request(port, "GET", "/api/state", headers={"Authorization": f"token {token}"})[0] == 200
        # the Host guard still applies with the token
        assert _request(port, "GET", f"/api/state?token={token}", host="evil.example:80")[0] == 403

        async def ws(headers):
            async with aiohttp.ClientSession() as http:
                try:
                    async with http.ws_connect(f"http://127.0.0.1:{port}/ws", headers=headers) as sock:
                        await sock.send_str(json.dumps({"type": "views", "views": ["raw"]}))
                        msg = await sock.receive(timeout=20)
                        return msg.type
                except aiohttp.WSServerHandshakeError as exc:
                    return exc.status

        host = {"Host": f"127.0.0.1:{port}"}
        assert asyncio.run(ws(host)) == 401
        assert asyncio.run(ws({**host, "Cookie": f"{TOKEN_COOKIE}={token}"})) == aiohttp.WSMsgType.TEXT
    finally:
        srv.stop()


def test_loopback_needs_no_token_unless_given(tmp_path):
    from imarker.gui.server import GuiServer
    from imarker.gui.worker import LiveSession

    session = LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), max_fps=10)
    assert GuiServer(session, port=0).token == ""
    with pytest.raises(ImarkerError, match="token must be"):
        GuiServer(session, port=0, token="a b")
    srv = GuiServer(session, port=0, out_dir=tmp_path, token="loopback-secret").start()
    try:
        assert _request(srv.port, "GET", "/api/state")[0] == 401
        assert _request(srv.port, "GET", "/api/state?token=loopback-secret")[0] == 200
    finally:
        srv.stop()


def test_export_and_snapshot_are_atomic_and_checked(server, monkeypatch):
    import os

    from imarker import fileio

    assert _req(server, "POST", "/api/export", {"name": "ok"})[0] == 200
    before = sorted(p.name for p in server.out_dir.iterdir())

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fileio.os, "fsync", full_disk)
    for route, name in (("/api/export", "full"), ("/api/snapshot", "fullsnap")):
        status, data = _req(server, "POST", route, {"name": name})
        assert status == 400 and "no space left" in data["error"]
    monkeypatch.setattr(fileio.os, "fsync", os.fsync)
    assert sorted(p.name for p in server.out_dir.iterdir()) == before
    assert yaml.safe_load((server.out_dir / "ok.yaml").read_text())["mode"] == "masking"


# ---- hardening issue 26: the empty token, big and duplicated bodies, big id lists, frame names ----------------
def test_an_empty_token_is_refused_off_loopback():
    from imarker.gui.server import GuiServer, is_loopback
    from imarker.gui.worker import LiveSession

    session = LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), max_fps=10)
    assert is_loopback("::ffff:127.0.0.1") and is_loopback("127.0.0.2") and not is_loopback("::ffff:10.0.0.1")
    for host in ("0.0.0.0", "::", "10.0.0.1", "::ffff:10.0.0.1"):
        with pytest.raises(ImarkerError, match="empty token"):
            GuiServer(session, host=host, port=0, token="")
    assert GuiServer(session, host="::ffff:127.0.0.1", port=0).token == ""


def test_a_body_over_the_limit_gets_413(server):
    status, _ = _req(server, "POST", "/api/set", b'{"changes": {"x": "' + b"a" * (3 * 2**20) + b'"}}')
    assert status == 413
    assert _req(server, "GET", "/api/state")[0] == 200


def test_keys_given_twice_are_refused_in_bodies_and_uploads(server):
    status, data = _req(server, "POST", "/api/set", b'{"changes": {"mode": "masking"}, "changes": {"mode": "printed"}}')
    assert status == 400 and "twice" in data["error"]
    status, data = _req(server, "POST", "/api/config", "mode: masking\nmode: printed\n", {"Content-Type": "text/plain"})
    assert status == 400 and "twice" in data["error"]
    assert server.session.config.mode.value == "masking"


def test_marker_id_lists_and_frame_names_are_bounded(server):
    status, data = _req(server, "POST", "/api/set", {"changes": {"marker.ids": list(range(100000))}})
    assert status == 400 and "4096" in data["error"]
    status, data = _req(server, "POST", "/api/set", {"changes": {"marker.frames": {"3": ""}}})
    assert status == 400 and "frame" in data["error"]
    t0 = time.perf_counter()
    assert _req(server, "POST", "/api/export", {"name": "bounded"})[0] == 200
    assert time.perf_counter() - t0 < 5.0
    from imarker.rosmsg.params import load_params_file

    load_params_file(server.out_dir / "bounded.ros.yaml")  # the exported .ros.yaml loads back
