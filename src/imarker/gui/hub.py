"""The GUI's websocket hub: the latest packet, the connected clients, one paced stream each.

Each client says which views it watches (and how wide it displays them); the hub tells the
worker the union (:meth:`LiveSession.set_views`) so only watched views are encoded. A client is
sent a new frame only after it acknowledged the previous one (back-pressure: a slow client gets
fewer frames, never a backlog), or after :data:`ACK_TIMEOUT` if an acknowledgement was lost.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass, field

from aiohttp import WSMsgType, web

from .rules import client_message, client_views
from .worker import VIEWS, LiveSession, Packet

__all__ = ["ACK_TIMEOUT", "Hub"]

#: how long a client may take to acknowledge a frame before the next one is sent anyway, s
ACK_TIMEOUT = 1.0


@dataclass
class _Client:
    """One websocket client's watched views, display width and acknowledgement state."""

    views: set[str] = field(default_factory=set)
    width: int | None = None
    event: asyncio.Event = field(default_factory=asyncio.Event)
    acked: bool = True


class Hub:
    """The latest packet and the connected websocket clients (event-loop side)."""

    def __init__(self, session: LiveSession) -> None:
        self.session = session
        self.packet: Packet | None = None
        self.clients: dict[web.WebSocketResponse, _Client] = {}

    def publish(self, packet: Packet) -> None:
        """Make ``packet`` the latest and wake every client's sender."""
        self.packet = packet
        for client in self.clients.values():
            client.event.set()

    def views(self) -> set[str]:
        """The union of the views the clients watch."""
        out: set[str] = set()
        for client in self.clients.values():
            out |= client.views
        return out

    def max_width(self) -> int | None:
        """The widest display of any watching client (None: some client wants full size)."""
        widths = [c.width for c in self.clients.values() if c.views]
        return None if not widths or None in widths else max(widths)

    def _tell_worker(self) -> None:
        self.session.set_views(self.views(), self.max_width())

    async def handle(self, request: web.Request) -> web.WebSocketResponse:
        """The ``/ws`` route: register the client, read its messages, stream to it."""
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        client = _Client()
        self.clients[ws] = client
        sender = asyncio.create_task(self._send_loop(ws, client))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                # anything but a well-formed message ([1,2], null, deep nesting) is ignored
                self._receive(client, client_message(msg.data))
        finally:
            sender.cancel()
            self.clients.pop(ws, None)
            self._tell_worker()
        return ws

    def _receive(self, client: _Client, data) -> None:
        watched = client_views(data, VIEWS)
        if watched is not None:
            client.views, client.width = watched
            self._tell_worker()
            client.event.set()
        elif isinstance(data, dict) and data.get("type") == "ack":
            client.acked = True
            client.event.set()

    async def _send_loop(self, ws: web.WebSocketResponse, client: _Client) -> None:
        last = 0
        loop = asyncio.get_running_loop()
        sent_at = 0.0
        while not ws.closed:
            try:
                await asyncio.wait_for(client.event.wait(), timeout=ACK_TIMEOUT)
            except asyncio.TimeoutError:
                pass
            client.event.clear()
            if not client.acked and loop.time() - sent_at >= ACK_TIMEOUT:
                # a lost ack, or a client that never acks, gets a frame every ACK_TIMEOUT
                # (new packets keep waking the loop, so the wait alone never times out)
                client.acked = True
            packet = self.packet
            if packet is None or packet.seq == last or not client.acked:
                continue
            images = [v for v in VIEWS if v in client.views and v in packet.jpegs]
            try:
                await ws.send_str(json.dumps({"type": "frame", **packet.meta, "images": images}))
                for v in images:
                    name = v.encode()
                    await ws.send_bytes(bytes([len(name)]) + name + packet.jpegs[v])
            except (ConnectionError, RuntimeError):  # the client went away mid-frame
                return
            client.acked = False
            sent_at = loop.time()
            last = packet.seq
