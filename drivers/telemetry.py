"""Telemetry channels: the declarative table every consumer shares.

One row per loop cycle (a *tick*). The loop writes ticks into the shared-memory
ring as float64 rows in this column order; the WebSocket broadcaster, the
session recorder, replay and the 3D view all read columns by these names.
Measurement-file names (spec §1–2) are reused where they exist, so a stored
session downloads straight into the spec's CSV format.

Columns common to every rig kind come first: the cycle's time on the loop
clock (``t``, s from the start of the experiment), the cycle index, the
actual period since the previous cycle and the lateness of this cycle's
start against its deadline (both s), so a delay in the data can be told from
a delay in the loop, and the data age the driver reports (cycles: 0 fresh,
1 one cycle old, ≥ 2 stale; :class:`drivers.base.Measurement`).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    doc: str


COMMON = (
    Channel("t", "s", "loop time since the experiment started"),
    Channel("cycle", "-", "loop cycle index"),
    Channel("period", "s", "actual period since the previous cycle"),
    Channel("lateness", "s", "start of this cycle after its deadline"),
    Channel("data_age", "cycles", "age of the measurement: 0 fresh, 1 one cycle old, >= 2 stale (drivers.base)"),
)

FLEXIBLE_ARM = COMMON + (
    Channel("torque", "N m", "commanded hub torque (after interlocks)"),
    Channel("theta", "rad", "hub angle (measured)"),
    Channel("theta_dot", "rad/s", "tachometer rate (measured)"),
    Channel("eps1", "-", "surface strain, gauge 1"),
    Channel("eps2", "-", "surface strain, gauge 2"),
    Channel("eps3", "-", "surface strain, gauge 3"),
    Channel("q1", "m", "modal coordinate 1 from the strains (least squares)"),
    Channel("q2", "m", "modal coordinate 2 from the strains (least squares)"),
    Channel("setpoint", "rad", "hub-angle setpoint"),
    Channel("theta_hat", "rad", "estimated hub angle"),
    Channel("q1_hat", "m", "estimated q1"),
    Channel("q2_hat", "m", "estimated q2"),
    Channel("theta_dot_hat", "rad/s", "estimated hub rate"),
    Channel("q1_dot_hat", "m/s", "estimated q1 rate"),
    Channel("q2_dot_hat", "m/s", "estimated q2 rate"),
)

SCARA = COMMON + (
    Channel("tau1", "N m", "joint-1 torque command"),
    Channel("tau2", "N m", "joint-2 torque command"),
    Channel("f3", "N", "joint-3 force command"),
    Channel("theta1", "rad", "joint-1 angle"),
    Channel("theta2", "rad", "joint-2 angle"),
    Channel("d3", "m", "joint-3 position (up)"),
    Channel("theta1_dot", "rad/s", "joint-1 rate"),
    Channel("theta2_dot", "rad/s", "joint-2 rate"),
    Channel("d3_dot", "m/s", "joint-3 rate"),
    Channel("sp_theta1", "rad", "joint-1 setpoint"),
    Channel("sp_theta2", "rad", "joint-2 setpoint"),
    Channel("sp_d3", "m", "joint-3 setpoint"),
    Channel("x", "m", "end-effector x (forward kinematics)"),
    Channel("y", "m", "end-effector y"),
    Channel("z", "m", "end-effector z"),
)

BY_KIND = {"flexible_arm": FLEXIBLE_ARM, "scara": SCARA}


def channels(kind: str) -> tuple[Channel, ...]:
    """The channel table of a rig kind."""
    return BY_KIND[kind]


def names(kind: str) -> list[str]:
    return [c.name for c in BY_KIND[kind]]


def index(kind: str) -> dict[str, int]:
    """name → column index in a tick row."""
    return {c.name: i for i, c in enumerate(BY_KIND[kind])}
