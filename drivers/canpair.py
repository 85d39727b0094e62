"""A two-ended python-can bus that crosses processes: one CAN frame per datagram
on a Unix ``SOCK_SEQPACKET`` socket pair.

Why this and not python-can's own interfaces: ``virtual`` exists only inside
one process (the device emulator would have to share the loop's GIL), the
``udp_multicast`` interface sends IP multicast (network traffic here stays on
loopback addresses) and a SocketCAN ``vcan`` needs root to create. A socket
pair needs nothing: :func:`pair` returns two connected buses, one end is
handed to a child process (its file descriptor is inherited), and every frame
one end sends the other receives, in order, exactly once.

``SOCK_SEQPACKET`` rather than ``SOCK_DGRAM``: datagram boundaries and order
are kept the same way, and in addition the receiver sees end-of-file when the
other process exits (a ``SOCK_DGRAM`` pair just stays silent), so an
orphaned emulator ends itself.

Wire format of one datagram (little-endian): ``f64`` send timestamp
(``time.time()``), ``u32`` arbitration id, ``u8`` flags (bit 0 extended id,
bit 1 remote frame, bit 2 error frame), ``u8`` DLC, then the data bytes
(0 … 8). A bus on this pair is CAN 2.0, no FD. It has no bit timing: frames
arrive as fast as the kernel delivers them (the driver's bus-load check uses
the configured bit rate, not this transport).
"""

from __future__ import annotations

import errno
import select
import socket
import struct
import time
from typing import Any

from can import BusABC, CanOperationError, Message

_HEAD = struct.Struct("<dIBB")
_EXT, _RTR, _ERR = 1, 2, 4


def encode_frame(msg: Message) -> bytes:
    """One datagram for ``msg`` (see the module docstring)."""
    data = bytes(msg.data or b"")
    if len(data) > 8:
        raise ValueError(f"CAN frame 0x{msg.arbitration_id:X}: {len(data)} data bytes; CAN 2.0 carries at most 8")
    flags = (_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0) | \
        (_ERR if msg.is_error_frame else 0)
    dlc = msg.dlc if msg.is_remote_frame else len(data)
    return _HEAD.pack(time.time(), msg.arbitration_id, flags, dlc) + data


def decode_frame(buf: bytes, channel: str | None = None) -> Message:
    """The message of one datagram; its timestamp is the time of reception."""
    if len(buf) < _HEAD.size:
        raise CanOperationError(f"canpair: datagram of {len(buf)} bytes is shorter than the {_HEAD.size}-byte header")
    _, can_id, flags, dlc = _HEAD.unpack_from(buf)
    return Message(timestamp=time.time(), arbitration_id=can_id, is_extended_id=bool(flags & _EXT),
                   is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR), dlc=dlc,
                   data=buf[_HEAD.size:], channel=channel, check=False)


class PairBus(BusABC):
    """One end of a socket-pair CAN bus (see the module docstring).

    Parameters
    ----------
    sock : a connected ``AF_UNIX``/``SOCK_SEQPACKET`` socket (one of :func:`pair`'s),
        or ``fd``: its file descriptor number (in the child process that inherited it)
    channel : a name for logs and ``channel_info``
    """

    def __init__(self, channel: str = "canpair", sock: socket.socket | None = None, fd: int | None = None,
                 can_filters: Any = None, **kwargs: object):
        if (sock is None) == (fd is None):
            raise ValueError("PairBus needs exactly one of sock (a socket) or fd (its file descriptor)")
        self._sock = sock if sock is not None else socket.socket(fileno=fd)
        if self._sock.type != socket.SOCK_SEQPACKET:
            raise ValueError(f"PairBus needs a SOCK_SEQPACKET socket, got {self._sock.type!r}")
        self._sock.setblocking(False)
        self.channel = channel
        self.channel_info = f"socket pair {channel!r} (fd {self._sock.fileno()})"
        self.peer_closed = False
        super().__init__(channel, can_filters=can_filters, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        sock = self._sock
        try:
            buf = sock.recv(64)
        except BlockingIOError:
            if timeout is not None and timeout <= 0:
                return None, False
            r, _, _ = select.select((sock,), (), (), timeout)
            if not r:
                return None, False
            try:
                buf = sock.recv(64)
            except BlockingIOError:
                return None, False
            except ConnectionResetError:
                buf = b""
        except ConnectionResetError:
            buf = b""
        except OSError as exc:
            raise CanOperationError(f"canpair {self.channel!r}: receive failed: {exc}") from exc
        if not buf:                  # the other end closed: nothing will ever arrive again
            self.peer_closed = True
            if timeout:
                time.sleep(min(timeout, 0.05))   # a closed socket is always readable: do not spin the caller
            return None, False
        return decode_frame(buf, self.channel), False

    def send(self, msg: Message, timeout: float | None = None) -> None:
        data = encode_frame(msg)
        try:
            self._sock.send(data)
            return
        except BlockingIOError:
            pass
        except OSError as exc:
            raise CanOperationError(f"canpair {self.channel!r}: send failed: {exc}", exc.errno) from exc
        # the receiver's queue is full (it is not reading): wait as a CAN controller's TX queue would
        _, w, _ = select.select((), (self._sock,), (), timeout)
        if not w:
            raise CanOperationError(f"canpair {self.channel!r}: transmit buffer full (the other end is not "
                                    "reading)", errno.ENOBUFS)
        try:
            self._sock.send(data)
        except OSError as exc:
            raise CanOperationError(f"canpair {self.channel!r}: send failed: {exc}", exc.errno) from exc

    def shutdown(self) -> None:
        if not self._is_shutdown:
            super().shutdown()
            self._sock.close()


def pair(channel: str = "canpair") -> tuple[PairBus, socket.socket]:
    """A bus for this process and the other end's socket (for a child: pass its ``fileno()``
    in ``pass_fds`` and open it there with ``PairBus(fd=…)``; close it here afterwards)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    return PairBus(channel, sock=a), b

