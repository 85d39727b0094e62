"""Controller names → classes, and the one constructor the server and the CLI use.

``make_controller(name, rig, gains=, weights=)`` builds the default design of
``name`` for ``rig``, then applies ``weights`` (a new design) and ``gains``
(set directly) with the same validation as a change while running.
"""

from __future__ import annotations

from typing import Any, Mapping

from controllers.base import Controller, GainError
from plant.rig import Rig

#: (name, rig kind, module, class, one-line description) — the REST listing too.
CONTROLLERS = (
    ("pd", "flexible_arm", "controllers.pd", "ArmPd", "PD on the hub angle (baseline)"),
    ("lqr", "flexible_arm", "controllers.lqg", "ArmLqg", "steady-state discrete LQR + DARE observer"),
    ("lqr-kalman", "flexible_arm", "controllers.lqg", "ArmLqgKalman", "steady-state discrete LQR + Kalman filter"),
    ("lqr-finite", "flexible_arm", "controllers.lqg", "ArmLqgFinite",
     "finite-horizon LQR (seed recursion, final weight S) + DARE observer"),
    ("open-loop", "flexible_arm", "controllers.openloop", "ArmOpenLoop",
     "open-loop torque programme (chirp, PRBS, pulses) with a weak centring spring, for identification"),
    ("computed-torque", "scara", "controllers.scara", "ComputedTorque",
     "computed torque: inverse dynamics + PD on the joint error"),
    ("pid", "scara", "controllers.scara", "JointPid", "independent-joint PID, gravity compensation on d3"),
)
KINDS = ("flexible_arm", "scara")


def controller_names(kind: str) -> list[str]:
    """Names of the controllers for a rig kind (``"flexible_arm"`` or ``"scara"``)."""
    if kind not in KINDS:
        raise GainError("kind", kind, f"unknown rig kind; expected one of {', '.join(KINDS)}")
    return [c[0] for c in CONTROLLERS if c[1] == kind]


def describe_controllers(kind: str | None = None) -> list[dict[str, str]]:
    """[{name, kind, description}] for a listing, optionally of one kind."""
    return [{"name": n, "kind": k, "description": d} for n, k, _, _, d in CONTROLLERS if kind in (None, k)]


def controller_class(name: str, kind: str) -> type[Controller]:
    import importlib

    for n, k, module, cls, _ in CONTROLLERS:
        if n == name:
            if k != kind:
                raise GainError("controller", name, f"is for a {k} rig, not a {kind} rig; "
                                                    f"for {kind} use one of: {', '.join(controller_names(kind))}")
            return getattr(importlib.import_module(module), cls)
    raise GainError("controller", name, f"unknown controller; for a {kind} rig use one of: "
                                        f"{', '.join(controller_names(kind))}")


def make_controller(name: str, rig: Rig, *, gains: Mapping[str, Any] | None = None,
                    weights: Mapping[str, Any] | None = None) -> Controller:
    """A ready controller ``name`` for ``rig``.

    Parameters
    ----------
    name : one of :func:`controller_names` for the rig's kind
    rig : the rig (``plant.rig.load_rig``)
    gains : gains set directly (see docs/controllers.md for each controller's keys)
    weights : design weights (``preset``, Q, R …); applied before ``gains``

    Raises
    ------
    GainError (an InputError)
        Unknown name or wrong rig kind (listing the valid names), or invalid
        gains/weights (naming the field, the value and the rule).
    """
    kind = getattr(rig, "kind", None)
    if kind not in KINDS:
        raise GainError("rig", getattr(rig, "name", rig), "is not a rig (load one with plant.rig.load_rig)")
    ctl = controller_class(name, kind)(rig)
    if weights:
        ctl = ctl.with_weights(weights)
    if gains:
        ctl = ctl.with_gains(gains)
    return ctl
