"""One HTTP request to a GUI server on loopback, for the GUI tests (no aiohttp client needed)."""

from __future__ import annotations

import http.client
import json


def http_request(port, method, path, body=None, headers=None, host=None, timeout=40):
    """``(status, JSON body or raw bytes, Set-Cookie header)`` of one request to ``127.0.0.1:port``.

    ``body``: a dict (sent as JSON), bytes or str; ``host`` overrides the Host header.
    """
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    hdrs = {"Host": host or f"127.0.0.1:{port}", **(headers or {})}
    data = None if body is None else (body if isinstance(body, (bytes, str)) else json.dumps(body))
    if data is not None and "Content-Type" not in hdrs:
        hdrs["Content-Type"] = "application/json"
    conn.request(method, path, body=data, headers=hdrs)
    r = conn.getresponse()
    raw = r.read()
    cookie = r.getheader("Set-Cookie")
    conn.close()
    try:
        return r.status, json.loads(raw), cookie
    except ValueError:
        return r.status, raw, cookie
