"""CANopen emergency (EMCY) frames: a pure codec, no bus, no threads.

An EMCY (CiA 301 §7.2.7) is sent by a device when an internal error occurs or
is cleared, on COB-ID ``0x80 + node id``, 8 data bytes::

    bytes 0-1  error code, u16 little-endian (CiA 301 table 21, CiA 402 §8: 0x2310 …)
    byte  2    error register (object 0x1001): bit 0 generic, 1 current, 2 voltage,
               3 temperature, 4 communication, 5 device profile, 7 manufacturer
    bytes 3-7  manufacturer-specific error field

An error code of the class 0x00xx ("error reset / no error", normally 0x0000)
says the device's errors are cleared. The same code is held by a CiA 402 drive in 0x603F (error code) while
it is in the *fault* state; :func:`describe` gives words for either.

The classes follow ``canopen.emcy.EmcyError.DESCRIPTIONS`` (mask, value,
words), refined by the specific codes a servo amplifier or a DAQ reports; where
the library's class is narrower (0x50xx device hardware, 0x70xx additional
modules) ours is CiA 402's whole group (0x5xxx, e.g. 0x5441 drive enable
input; 0x7xxx, e.g. 0x7305 incremental sensor), which the library leaves
without words (``tests/drivers/test_driver_emcy.py`` checks the agreement).
Decoding never raises: a frame shorter than 3 bytes (not a valid EMCY) decodes
with the missing bytes as zero and ``valid = False``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

#: EMCY COB-ID of node n is EMCY_BASE + n (CiA 301 pre-defined connection set)
EMCY_BASE = 0x80

#: error code → words, specific codes first (CiA 301 table 21, CiA 402-2 annex)
CODES: dict[int, str] = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2100: "current on the device input side",
    0x2200: "current inside the device",
    0x2300: "current on the device output side",
    0x2310: "continuous over-current",
    0x2311: "continuous over-current (device internal)",
    0x2320: "short circuit / earth leakage",
    0x2330: "earth leakage",
    0x2340: "short circuit",
    0x3100: "mains voltage",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3130: "phase failure",
    0x3200: "DC-link voltage",
    0x3210: "DC-link over-voltage",
    0x3220: "DC-link under-voltage",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x4210: "device over-temperature",
    0x4300: "drive temperature",
    0x4310: "drive temperature too high",
    0x4320: "drive temperature too low",
    0x5000: "device hardware",
    0x5400: "power section",
    0x5410: "output stages",
    0x5440: "drive enable / safety inputs",
    0x5441: "drive enable input 1 (on many drives: safe torque off, STO channel 1)",
    0x5442: "drive enable input 2 (on many drives: safe torque off, STO channel 2)",
    0x5500: "data storage",
    0x5530: "EEPROM / flash fault",
    0x6000: "device software",
    0x6100: "internal software",
    0x6320: "parameter error",
    0x7000: "additional modules",
    0x7120: "motor",
    0x7121: "motor blocked",
    0x7300: "sensor",
    0x7305: "incremental sensor 1 fault",
    0x7310: "speed sensor",
    0x7320: "position sensor",
    0x8000: "monitoring",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8210: "PDO not processed: length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8400: "velocity / speed controller",
    0x8500: "position controller",
    0x8600: "positioning controller",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific (vendor)",
}

#: (mask, value, words) of the error classes, as canopen.emcy.EmcyError.DESCRIPTIONS
CLASSES: tuple[tuple[int, int, str], ...] = (
    (0xFF00, 0x0000, "error reset / no error"),
    (0xFF00, 0x1000, "generic error"),
    (0xF000, 0x2000, "current"),
    (0xF000, 0x3000, "voltage"),
    (0xF000, 0x4000, "temperature"),
    (0xF000, 0x5000, "device hardware"),
    (0xF000, 0x6000, "device software"),
    (0xF000, 0x7000, "additional modules"),
    (0xF000, 0x8000, "monitoring"),
    (0xFF00, 0x9000, "external error"),
    (0xFF00, 0xF000, "additional functions"),
    (0xFF00, 0xFF00, "device specific (vendor)"),
)

#: error register (0x1001) bit → words; bit 6 is reserved
REGISTER_BITS: tuple[tuple[int, str], ...] = (
    (0, "generic"), (1, "current"), (2, "voltage"), (3, "temperature"),
    (4, "communication"), (5, "device profile"), (7, "manufacturer"),
)

_FRAME = struct.Struct("<HB5s")


def describe(code: int) -> str:
    """Words for an error code (EMCY bytes 0-1, or 0x603F): the specific code's, else its class's,
    with the class in parentheses when only the code's group is known; unknown codes say so."""
    code &= 0xFFFF
    if code in CODES:
        return CODES[code]
    for mask, value, words in CLASSES:
        if code & mask == value:
            sub = CODES.get(code & 0xFFF0) or CODES.get(code & 0xFF00)
            group = f"{words}: {sub}" if sub and sub != words else words
            return f"{group} (0x{code:04X} is not in the table)"
    return f"unknown error code 0x{code:04X}"


def register_words(register: int) -> list[str]:
    """The error register's set bits in words, lowest bit first (reserved bit 6 as 'bit 6')."""
    out = [w for bit, w in REGISTER_BITS if register >> bit & 1]
    if register & 0x40:
        out.append("bit 6")
    return out


def register_for(code: int) -> int:
    """The error register a device sets with ``code``: generic, plus the class's bit (for the emulator)."""
    if code == 0:
        return 0
    bit = {0x2: 1, 0x3: 2, 0x4: 3}.get(code >> 12)
    if code & 0xFF00 in (0x8100, 0x8200):
        bit = 4
    elif code & 0xFF00 == 0xFF00:
        bit = 7
    elif bit is None and code >> 12 in (0x7, 0x8):
        bit = 5
    return 1 | (1 << bit if bit is not None else 0)


@dataclass(frozen=True)
class Emcy:
    """One decoded EMCY frame (``code`` and ``register`` raw, ``vendor`` the 5 manufacturer bytes)."""

    code: int
    register: int
    vendor: bytes
    valid: bool = True

    @property
    def reset(self) -> bool:
        """True for the class 'error reset / no error' (CiA 301 table 21: codes 0x00xx, usually 0x0000):
        the device's errors are cleared (as ``canopen.emcy.EmcyConsumer`` takes it)."""
        return self.code & 0xFF00 == 0

    @property
    def words(self) -> str:
        return describe(self.code)

    def text(self) -> str:
        """E.g. ``EMCY 0x2310 continuous over-current, error register 0x03 (generic, current)``."""
        reg = register_words(self.register)
        return (f"EMCY 0x{self.code:04X} {self.words}, error register 0x{self.register:02X}"
                + (f" ({', '.join(reg)})" if reg else "")
                + ("" if self.valid else " [short frame: not a valid EMCY]"))

    def as_dict(self) -> dict:
        """JSON-ready: the event payload the loop sends to the web process."""
        return {"code": self.code, "code_hex": f"0x{self.code:04X}", "words": self.words,
                "register": self.register, "register_words": register_words(self.register),
                "vendor": self.vendor.hex(), "reset": self.reset, "valid": self.valid}


def decode(data: bytes | bytearray | memoryview) -> Emcy:
    """Decode EMCY data (never raises; see the module docstring for short frames)."""
    raw = bytes(data[:8])
    valid = len(raw) >= 3
    code, register, vendor = _FRAME.unpack(raw.ljust(8, b"\0"))
    return Emcy(code, register, vendor, valid)


def encode(code: int, register: int | None = None, vendor: bytes = b"") -> bytes:
    """The 8 data bytes of an EMCY (``register`` None: :func:`register_for` the code)."""
    if not 0 <= code <= 0xFFFF:
        raise ValueError(f"EMCY error code {code!r}: must be in [0x0000, 0xFFFF]")
    if len(vendor) > 5:
        raise ValueError(f"EMCY vendor field of {len(vendor)} bytes: at most 5")
    reg = register_for(code) if register is None else register
    if not 0 <= reg <= 0xFF:
        raise ValueError(f"EMCY error register {reg!r}: must be in [0, 255]")
    return _FRAME.pack(code, reg, bytes(vendor).ljust(5, b"\0"))
