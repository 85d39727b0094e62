"""Telemetry over WebSocket: one hub per experiment, one bounded queue per client.

Messages are JSON text. On connect::

    {"type": "hello", "experiment": ID, "rig": …, "kind": …, "rate_hz": 1000.0,
     "decimate": 1, "channels": [{"name": "t", "unit": "s"}, …],
     "t0_monotonic": …, "replay": false}

then, every ``stream.interval_ms`` (20 ms: 50 messages/s) while samples arrive::

    {"type": "telemetry", "experiment": ID, "seq": 41, "first_cycle": 8200, "n": 20,
     "decimate": 1, "dropped_samples": 0,
     "samples": {"t": […], "theta": […], …}}       # column-wise, one list per channel

``seq`` counts the messages of the client's stream (same experiment, decimation
and channel set) without gaps: a gap means this client lost messages because
it did not keep up (its queue of ``stream.queue_messages`` was full and the
oldest were dropped). ``dropped_samples`` counts ticks the server lost before
they were streamed (ring overrun). Non-finite values (no estimate) are null.
Setpoint/gains changes, device events (a CANopen EMCY, a drive's fault code)
and the end arrive as::

    {"type": "event", "experiment": ID, "kind": "setpoint", "t": 3.2, "payload": {…}}
    {"type": "event", "experiment": ID, "kind": "emcy", "t": 4.1, "payload": {"code": 8976, "words": …}}
    {"type": "end", "experiment": ID, "reason": "stopped", "detail": ""}

after which the server closes the socket (code 1000). Each message is
serialised once per stream and shared by its clients; a slow client costs the
others nothing, and the loop (another process) never notices.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

import numpy as np

from drivers import telemetry

log = logging.getLogger(__name__)


class _Stream:
    """Clients sharing decimation and channel selection; serialises each message once."""

    def __init__(self, hub: "TelemetryHub", decimate: int, channels: tuple[str, ...]):
        self.hub, self.decimate, self.channels = hub, decimate, channels
        idx = telemetry.index(hub.kind)
        self.cols = [idx[c] for c in channels]
        self.cycle_col = idx["cycle"]
        self.seq = 0
        self.clients: set[_Client] = set()

    def message(self, rows: np.ndarray, dropped: int) -> str | None:
        if self.decimate > 1:
            rows = rows[rows[:, self.cycle_col] % self.decimate == 0]
        if not len(rows):
            return None
        sub = rows[:, self.cols]
        finite = np.isfinite(sub)
        samples = {}
        for j, name in enumerate(self.channels):
            col = sub[:, j].tolist()
            if not finite[:, j].all():
                col = [v if v == v and abs(v) != float("inf") else None for v in col]
            samples[name] = col
        self.seq += 1
        return json.dumps({"type": "telemetry", "experiment": self.hub.exp_id, "seq": self.seq,
                           "first_cycle": int(rows[0, self.cycle_col]), "n": len(rows), "decimate": self.decimate,
                           "dropped_samples": dropped, "samples": samples}, separators=(",", ":"))


class _Client:
    def __init__(self, stream: _Stream, maxsize: int):
        self.stream = stream
        self.queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize)
        self.dropped_messages = 0

    def put(self, msg: str | None) -> None:
        while True:
            try:
                self.queue.put_nowait(msg)
                return
            except asyncio.QueueFull:
                try:
                    self.queue.get_nowait()   # drop the oldest: the client sees a gap in seq
                    self.dropped_messages += 1
                except asyncio.QueueEmpty:
                    pass


class TelemetryHub:
    """The WebSocket fan-out of one experiment (a tick consumer)."""

    def __init__(self, exp: Any, queue_messages: int = 16):
        self.exp_id, self.kind, self.rig, self.rate_hz = exp.id, exp.kind, exp.rig_name, exp.rate_hz
        self._exp = exp
        self.queue_messages = queue_messages
        self.streams: dict[tuple[int, tuple[str, ...]], _Stream] = {}
        self.ended: dict[str, Any] | None = None
        self.samples_in = 0

    def hello(self, decimate: int, channels: tuple[str, ...]) -> str:
        units = {c.name: c.unit for c in telemetry.channels(self.kind)}
        ring = self._exp.ring
        from server import ring as rb

        t0 = float(ring.floats[rb.F_T0]) if ring is not None and ring.floats is not None else None
        return json.dumps({"type": "hello", "experiment": self.exp_id, "rig": self.rig, "kind": self.kind,
                           "rate_hz": self.rate_hz, "decimate": decimate,
                           "channels": [{"name": c, "unit": units[c]} for c in channels],
                           "t0_monotonic": t0 if t0 == t0 else None, "replay": False})

    def subscribe(self, decimate: int, channels: tuple[str, ...]) -> _Client:
        key = (decimate, channels)
        stream = self.streams.get(key)
        if stream is None:
            stream = self.streams[key] = _Stream(self, decimate, channels)
        client = _Client(stream, self.queue_messages)
        stream.clients.add(client)
        if self.ended is not None:
            client.put(self._end_message())
            client.put(None)
        return client

    def unsubscribe(self, client: _Client) -> None:
        s = client.stream
        s.clients.discard(client)
        if not s.clients:
            self.streams.pop((s.decimate, s.channels), None)

    # ---- tick consumer protocol
    def on_rows(self, rows: np.ndarray, first_seq: int, dropped: int) -> None:
        self.samples_in += len(rows)
        for stream in list(self.streams.values()):
            if not stream.clients:
                continue
            msg = stream.message(rows, dropped)
            if msg is not None:
                for c in stream.clients:
                    c.put(msg)

    def on_event(self, t: float | None, kind: str, payload: Any) -> None:
        from server.experiments import jsonable

        msg = json.dumps({"type": "event", "experiment": self.exp_id, "kind": kind, "t": t,
                          "payload": jsonable(payload)})
        for stream in self.streams.values():
            for c in stream.clients:
                c.put(msg)

    def _end_message(self) -> str:
        return json.dumps({"type": "end", "experiment": self.exp_id, **(self.ended or {})})

    def on_end(self, reason: str, detail: str) -> None:
        self.ended = {"reason": reason, "detail": detail}
        msg = self._end_message()
        for stream in self.streams.values():
            for c in stream.clients:
                c.put(msg)
                c.put(None)


async def serve_client(ws: Any, hub: TelemetryHub, decimate: int, channels: tuple[str, ...]) -> None:
    """Send a hub's messages to one accepted WebSocket until the end or a disconnect."""
    from starlette.websockets import WebSocketDisconnect

    client = hub.subscribe(decimate, channels)

    async def drain_incoming() -> None:
        try:
            while True:
                await ws.receive_text()
        except (WebSocketDisconnect, RuntimeError):
            return

    reader = asyncio.create_task(drain_incoming())
    try:
        await ws.send_text(hub.hello(decimate, channels))
        while True:
            get = asyncio.ensure_future(client.queue.get())
            done, _ = await asyncio.wait({get, reader}, return_when=asyncio.FIRST_COMPLETED)
            if get not in done:
                get.cancel()
                return
            msg = get.result()
            if msg is None:
                await ws.close(1000)
                return
            await ws.send_text(msg)
    except (WebSocketDisconnect, RuntimeError, OSError):
        return
    finally:
        reader.cancel()
        hub.unsubscribe(client)
