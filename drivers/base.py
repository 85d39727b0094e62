"""The driver interface: the one owner of a rig's I/O inside the loop process.

A driver turns the loop's cycle into device traffic. Its whole contract::

    with DriverCls(rig, DriverCls.Options(**options)) as drv:   # open()
        m = drv.read()          # -> Measurement, m.y is the measured vector
        drv.write(cmd)          # Command, cmd.u is the command vector
        drv.health()            # -> Health, cheap, may be called any time
    # close(): idempotent, leaves the actuators at zero torque

Shapes (the same as :class:`plant.simulate.Stepper`):

* flexible arm: ``y`` (2 + k,) = [θ, θ̇, ε₁ … ε_k] (rad, rad/s, –), ``u`` (1,) torque, N m
* SCARA: ``y`` (6,) = [θ₁, θ₂, d₃, θ̇₁, θ̇₂, ḋ₃] (rad, rad, m, rad/s, rad/s, m/s),
  ``u`` (3,) = [τ₁, τ₂, f₃] (N m, N m, N)

``read()`` returns the *same* :class:`Measurement` object every call, its
arrays updated in place (the hot path allocates nothing); copy to keep.
A driver that has no new data for this cycle (a CAN node silent, a frame
late) says so with ``fresh = False`` and keeps the last values; the loop's
watchdog decides when that becomes a ``driver-timeout``. A device fault
(amplifier in fault state, an emergency message) sets ``fault`` to a message:
the loop stops with reason ``error`` and asks :meth:`Driver.fault_report` for
the details. Device events worth keeping with the session (a CANopen EMCY)
go to the driver's ``events`` deque; the loop forwards them to the web process.

Drivers are registered through the ``armlab.drivers`` entry-point group
(:mod:`drivers.registry`); each has a typed options model with
``extra="forbid"`` (a misspelt option is an error, not silently ignored).
"""

from __future__ import annotations

import abc
import collections
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from plant.rig import Rig


class DriverOptions(BaseModel):
    """Base of every driver's options model (unknown keys are refused)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(slots=True, eq=False)
class Measurement:
    """One cycle's measurement; reused by the driver from call to call.

    Attributes
    ----------
    y : (n_y,) measured outputs, SI (see the module docstring)
    t : driver/device time of the sample, s (``nan`` if the device has none)
    fresh : False when the driver got no new data this cycle (values are the last ones)
    fault : device fault message, or None
    age : data age in cycles of the oldest value in ``y``: 0 fresh (answers this cycle's
        request), 1 one cycle old (a device answering later than the driver waits), ≥ 2
        stale (the loop's watchdog counts these cycles)
    """

    y: np.ndarray
    t: float = float("nan")
    fresh: bool = True
    fault: str | None = None
    age: int = 0


@dataclass(slots=True, eq=False)
class Command:
    """The command for one cycle: ``u`` (n_u,) in N m (arm) or [N m, N m, N] (SCARA)."""

    u: np.ndarray


@dataclass(frozen=True)
class Health:
    """A driver's state for ``/api/status``.

    ``state`` is one of ``"closed"``, ``"open"``, ``"stale"``, ``"fault"``,
    ``"bus-off"``; ``counters`` holds driver-specific numbers (frames
    received, SYNCs missed per node …).
    """

    ok: bool
    state: str
    detail: str = ""
    counters: dict[str, Any] = field(default_factory=dict)


class DriverError(RuntimeError):
    """A driver could not open, or failed while running (message says why)."""


class Driver(abc.ABC):
    """Base class of rig drivers (see the module docstring for the contract).

    Subclasses set ``Options`` to their options model and implement the
    ``_open``/``_close`` pair; :meth:`open` and :meth:`close` take care of
    idempotence and the context-manager protocol.
    """

    #: The driver's options model (a :class:`DriverOptions` subclass).
    Options: ClassVar[type[DriverOptions]] = DriverOptions
    #: One-line description for ``GET /api/drivers``.
    summary: ClassVar[str] = ""
    #: What the plant's time is measured by. ``"wall"``: a real rig (or a device
    #: emulator) moves on in real time, so a late cycle really sampled later and the
    #: recording's schedule is its time axis. ``"cycles"``: a simulator that advances
    #: its plant by exactly one period per cycle, so sample k is at k·T whatever the
    #: wall clock did (``drivers.sim``); the analysis then reads time from ``cycle``.
    physics_clock: ClassVar[str] = "wall"

    def __init__(self, rig: Rig, options: DriverOptions | None = None):
        self.rig = rig
        self.options = options if options is not None else self.Options()
        if not isinstance(self.options, self.Options):
            raise TypeError(f"{type(self).__name__} needs {self.Options.__name__}, got {type(self.options).__name__}")
        self._is_open = False
        #: device events for the session (e.g. a CANopen EMCY): dicts with a ``kind`` and a ``payload``,
        #: appended by the driver, taken by the loop between two cycles (off the hot path's budget)
        self.events: collections.deque = collections.deque(maxlen=256)

    @classmethod
    def check(cls, rig: Rig, options: DriverOptions) -> None:
        """Validate ``options`` against ``rig`` without touching hardware.

        Raises :class:`plant.errors.InputError`. Called in the web process before
        an experiment is started, so bad options are a 422, not a failed loop.
        """

    @property
    def is_open(self) -> bool:
        return self._is_open

    def open(self) -> "Driver":
        if not self._is_open:
            self._open()
            self._is_open = True
        return self

    def close(self) -> None:
        """Command zero and release the device; safe to call twice."""
        if self._is_open:
            self._is_open = False
            self._close()

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def read(self) -> Measurement:
        """This cycle's measurement (the same object each call)."""

    @abc.abstractmethod
    def write(self, command: Command) -> None:
        """Send this cycle's command (already clipped by the loop's interlocks)."""

    @abc.abstractmethod
    def health(self) -> Health: ...

    def fault_report(self) -> str:
        """After a stop with reason ``error``: what the devices say about their fault (e.g. a
        CiA 402 drive's error code 0x603F, read by SDO), or "". May talk to the devices: the loop
        calls it once, after its last cycle wrote zero, never inside a cycle's budget."""
        return ""

    def __enter__(self) -> "Driver":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def n_outputs(rig: Rig) -> int:
    """Length of the measured vector y of a rig."""
    return 2 + len(rig.gauges.positions) if rig.kind == "flexible_arm" else 6


def n_inputs(rig: Rig) -> int:
    return len(rig.input_channels)


def command_limits(rig: Rig) -> np.ndarray:
    """(n_u,) symmetric command limits: peak torque (arm) or [τ₁, τ₂, f₃] limits (SCARA)."""
    if rig.kind == "flexible_arm":
        return np.array([rig.motor.peak_torque])
    lim = rig.limits
    return np.array([lim.tau1, lim.tau2, lim.f3])
