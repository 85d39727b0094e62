"""Replay: a stored session streamed as the live telemetry messages, at 0.25×–8×, with pause and seek.

:func:`replay_messages` is an async generator of the messages the live
``/ws/telemetry`` sends (``server/stream.py``): a ``hello``, then
``telemetry`` messages (``seq`` from 1, ``first_cycle``, ``n``,
``decimate``, ``dropped_samples``, ``samples`` column-wise, non-finite values
as null), ``event`` messages when the position passes a recorded event, and
an ``end``. Every message carries ``"replay": true``; telemetry messages add
the replay's ``position`` (s, session clock), ``speed`` and ``paused``, and a
``{"type": "replay", …}`` state message follows every command and repeats
while paused. So the dashboard and the 3D view need no second code path.

:func:`serve_replay` runs one accepted WebSocket: it reads client commands
(``{"speed": 2}``, ``{"pause": true}``, ``{"seek": 12.5}``) into a
:class:`ReplayControl` and sends the generator's messages. Each replay has its
own generator, so a slow client slows only its own replay.

Pacing: every ``interval`` seconds of wall clock the position advances by
``speed × elapsed`` seconds of session time and the samples in between are
sent. The clock and the sleep are parameters, so tests move a fake clock.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from typing import Any, AsyncIterator, Awaitable, Callable

import numpy as np

from sessions.store import SessionStore

MIN_SPEED, MAX_SPEED = 0.25, 8.0
WINDOW_S = 2.0        # session seconds read from the store at a time (× speed)
PAUSED_EVERY = 0.25   # s between state messages while paused


class ReplayControl:
    """Speed, pause and seek of one replay; thread-safe, set from the WebSocket's receive side."""

    def __init__(self, speed: float = 1.0):
        self._lock = threading.Lock()
        self.speed = check_speed(speed)
        self.paused = False
        self._seek: float | None = None
        self.changed = True   # a state message is due

    def set_speed(self, speed: float) -> None:
        s = check_speed(speed)
        with self._lock:
            self.speed, self.changed = s, True

    def pause(self, paused: bool = True) -> None:
        with self._lock:
            self.paused, self.changed = bool(paused), True

    def seek(self, t: float) -> None:
        """Jump to session time ``t`` (s; clamped to the session)."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"seek = {t!r}: must be a finite time in seconds")
        with self._lock:
            self._seek, self.changed = t, True

    def apply(self, command: Any) -> None:
        """A client command: any of ``speed`` (0.25–8), ``pause`` (bool), ``seek`` (s). Raises ValueError."""
        if not isinstance(command, dict) or not set(command) & {"speed", "pause", "seek"}:
            raise ValueError(f"replay command {command!r}: expected an object with speed, pause or seek")
        if "pause" in command and not isinstance(command["pause"], bool):
            raise ValueError(f"pause = {command['pause']!r}: must be true or false")
        if "seek" in command and (isinstance(command["seek"], bool)
                                  or not isinstance(command["seek"], (int, float))):
            raise ValueError(f"seek = {command['seek']!r}: must be a time in seconds")
        if "speed" in command:
            if isinstance(command["speed"], bool):
                raise ValueError(f"speed = {command['speed']!r}: must be a number")
            self.set_speed(command["speed"])
        if "pause" in command:
            self.pause(command["pause"])
        if "seek" in command:
            self.seek(command["seek"])

    def _take(self) -> tuple[float | None, bool]:
        with self._lock:
            s, c = self._seek, self.changed
            self._seek, self.changed = None, False
            return s, c


def check_speed(speed: Any) -> float:
    try:
        s = float(speed)
    except (TypeError, ValueError):
        raise ValueError(f"speed = {speed!r}: must be a number from {MIN_SPEED} to {MAX_SPEED}") from None
    if not (MIN_SPEED <= s <= MAX_SPEED):
        raise ValueError(f"speed = {speed!r}: must be from {MIN_SPEED} to {MAX_SPEED}")
    return s


async def replay_messages(store: SessionStore, session_id: str, speed: float = 1.0,
                          control: ReplayControl | None = None, *, decimate: int = 1,
                          channels: list[str] | None = None, interval: float = 0.02,
                          clock: Callable[[], float] = time.monotonic,
                          sleep: Callable[[float], Awaitable[Any]] = asyncio.sleep) -> AsyncIterator[dict]:
    """The messages of one replay (see the module docstring), ending with ``{"type": "end", …}``.

    Parameters
    ----------
    store, session_id : the session (``SessionNotFound`` if unknown)
    speed : initial speed, 0.25–8 (ignored when ``control`` is given)
    control : the client's pause/seek/speed
    decimate : every k-th cycle, as the live stream (``cycle % k == 0``)
    channels : a subset of the session's channels (default all)
    interval : wall-clock seconds between telemetry messages
    """
    from drivers.telemetry import BY_KIND

    if control is None:
        control = ReplayControl(speed)
    if not isinstance(decimate, int) or decimate < 1:
        raise ValueError(f"decimate = {decimate!r}: must be an integer >= 1")
    info = store.get_session(session_id)
    names = list(info["channels"] or [])
    want = list(channels) if channels else names
    bad = [c for c in want if c not in names]
    if bad:
        raise ValueError(f"channel {bad[0]!r}: not in the session ({', '.join(names)})")
    cols = [names.index(c) for c in want]
    ci = names.index("cycle") if "cycle" in names else None
    units = {c.name: c.unit for c in BY_KIND.get(info.get("rig_kind") or "", ())}
    meta = info.get("meta") or {}
    exp = meta.get("experiment_id", meta.get("experiment"))   # the experiment it recorded, if live
    t_start = info["t_first"] if info["t_first"] is not None else 0.0
    t_end = info["t_last"] if info["t_last"] is not None else t_start
    events = sorted((e for e in store.events(session_id) if e["t"] is not None), key=lambda e: e["t"])
    base = {"experiment": exp, "session": session_id, "replay": True}

    def state(pos: float, seek: bool = False) -> dict:
        return {"type": "replay", **base, "position": pos, "t_start": t_start, "t_end": t_end,
                "speed": control.speed, "paused": control.paused, "seek": seek}

    yield {"type": "hello", **base, "rig": info["rig"], "kind": info.get("rig_kind"), "rate_hz": info["rate_hz"],
           "decimate": decimate, "channels": [{"name": c, "unit": units.get(c, "")} for c in want],
           "t0_monotonic": None, "t_start": t_start, "t_end": t_end, "speed": control.speed}
    loop = asyncio.get_running_loop()
    win = _Window(store, session_id, len(names))
    pos, seq, k_ev = t_start, 0, 0
    last = last_state = clock()
    while True:
        sought, changed = control._take()
        if sought is not None:
            pos = min(max(sought, t_start), t_end)
            k_ev = int(np.searchsorted([e["t"] for e in events], pos, "left"))
        if changed:
            yield state(pos, sought is not None)
        now = clock()
        elapsed, last = now - last, now
        paused, spd = control.paused, control.speed
        target = pos if paused else pos + elapsed * spd
        done = target > t_end
        if done:
            target = math.nextafter(t_end, math.inf)
        rows = await win.rows(loop, pos, target, WINDOW_S * spd)
        if decimate > 1 and len(rows):
            sel = rows[:, ci] % decimate == 0 if ci is not None else np.arange(len(rows)) % decimate == 0
            rows = rows[sel]
        while k_ev < len(events) and events[k_ev]["t"] < target:
            e = events[k_ev]
            yield {"type": "event", **base, "kind": e["kind"], "t": e["t"], "payload": e["payload"]}
            k_ev += 1
        if len(rows):
            seq += 1
            sub = rows[:, cols]
            yield {"type": "telemetry", **base, "seq": seq,
                   "first_cycle": int(rows[0, ci]) if ci is not None else None, "n": len(rows),
                   "decimate": decimate, "dropped_samples": 0, "samples": _columns(want, sub),
                   "position": min(target, t_end), "speed": spd, "paused": paused}
        elif paused and now - last_state >= PAUSED_EVERY:
            last_state = now
            yield state(pos)
        if done:
            yield {"type": "end", **base, "reason": "replay-finished", "detail": ""}
            return
        pos = target
        await sleep(interval)


def _columns(names: list[str], sub: np.ndarray) -> dict[str, list]:
    finite = np.isfinite(sub)
    out = {}
    for j, c in enumerate(names):
        col = sub[:, j].tolist()
        if not finite[:, j].all():
            col = [v if math.isfinite(v) else None for v in col]
        out[c] = col
    return out


class _Window:
    """Samples of [w0, w1] read from the store ahead of the replay position."""

    def __init__(self, store: SessionStore, session_id: str, ncols: int):
        self.store, self.sid = store, session_id
        self.w0 = self.w1 = -math.inf
        self.data = np.empty((0, ncols))

    async def rows(self, loop, t0: float, t1: float, ahead: float) -> np.ndarray:
        """Rows with t0 <= t < t1."""
        if t1 <= t0:
            return self.data[:0]
        if not (self.w0 <= t0 and t1 <= self.w1):
            w1 = max(t1, t0 + ahead)
            # the store is blocking I/O: off the event loop
            _, d = await loop.run_in_executor(None, self.store.read_samples, self.sid, t0, w1)
            self.data, self.w0, self.w1 = d, t0, w1
        t = self.data[:, 0]
        return self.data[np.searchsorted(t, t0, "left"):np.searchsorted(t, t1, "left")]


async def serve_replay(ws: Any, store: SessionStore, session_id: str, *, speed: float = 1.0,
                       decimate: int = 1, channels: list[str] | None = None) -> None:
    """Replay a session to one accepted WebSocket until the end or a disconnect.

    Client text messages are JSON commands for :meth:`ReplayControl.apply`; a
    bad one is answered with ``{"type": "error", "msg": …}`` and changes
    nothing. Raises ValueError (before sending anything) for a bad speed,
    decimation or channel, and SessionNotFound for an unknown id.
    """
    from starlette.websockets import WebSocketDisconnect

    control = ReplayControl(speed)
    gen = replay_messages(store, session_id, control=control, decimate=decimate, channels=channels)
    first = await gen.__anext__()     # validates before the socket sees anything

    async def receive() -> None:
        try:
            while True:
                text = await ws.receive_text()
                try:
                    control.apply(json.loads(text))
                except ValueError as exc:
                    await ws.send_text(json.dumps({"type": "error", "replay": True, "msg": str(exc)}))
        except (WebSocketDisconnect, RuntimeError):
            return

    reader = asyncio.create_task(receive())
    try:
        await ws.send_text(json.dumps(first))
        async for msg in gen:
            if reader.done():
                return
            await ws.send_text(json.dumps(msg, separators=(",", ":")))
        await ws.close(1000)
    except (WebSocketDisconnect, RuntimeError, OSError):
        return
    finally:
        reader.cancel()
        await gen.aclose()
