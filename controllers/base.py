"""What every controller shares: the object contract and the input checks.

A controller is a small object the loop calls once per cycle,
``step(y, setpoint) -> command``: pure (no I/O, no clock), with every buffer
allocated at construction. Changing gains never mutates a running object:
``with_gains`` / ``with_weights`` validate, design (python-control, off the
hot path) and return a *new* controller; the loop swaps objects between two
cycles and calls ``new.transfer_state(old)`` so the estimator state and the
integrators carry over (no bump).

Measurements y and commands u follow ``plant.simulate``:

- flexible arm: y = [θ, θ̇, ε₁..ε_k] (rad, rad/s, –), u = τ (N m, float);
- SCARA: y = [θ₁, θ₂, d₃, θ̇₁, θ̇₂, ḋ₃], u = [τ₁, τ₂, f₃] (N m, N m, N).

Every refusal is a :class:`GainError` (an ``InputError``, HTTP 422) naming
the field, the value and what was expected.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Iterable, Mapping

import numpy as np

from plant.errors import InputError

# Relative tolerance of the symmetry and semidefiniteness checks: weights
# typed in JSON come back from a round trip with ~1e-16 relative noise.
_SYM_TOL = 1e-9


class GainError(InputError):
    """Refused gains or weights.

    Attributes
    ----------
    field : e.g. ``"gains.K"`` or ``"weights.R"``
    value : the offending value, shortened for the message
    rule : what was expected
    """

    def __init__(self, field: str, value: object, rule: str):
        self.field, self.value, self.rule = field, value, rule
        text = _short(value)
        super().__init__(f"{field} = {text}: {rule}" if text is not None else f"{field}: {rule}")


def _short(value: object) -> str | None:
    if value is None:
        return None
    r = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return r if len(r) <= 120 else r[:117] + "..."


class Controller(ABC):
    """Base of every controller (see the module docstring for the contract).

    Attributes
    ----------
    name : registry name (``"lqr"``, ``"pid"`` …)
    kind : rig kind it runs on, ``"flexible_arm"`` or ``"scara"``
    rig : the rig it was built for
    """

    name: str = ""
    kind: str = ""

    def __init__(self, rig: Any):
        self.rig = rig

    @abstractmethod
    def step(self, y: np.ndarray, setpoint: np.ndarray) -> float | np.ndarray:
        """One control cycle: measurement y and the current reference sample → command."""

    @abstractmethod
    def reset(self, y: np.ndarray) -> None:
        """Initialise estimator and integrators at measurement y (no bump)."""

    @abstractmethod
    def gains(self) -> dict[str, Any]:
        """The gains in force (and the weights they came from), JSON-able."""

    @abstractmethod
    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "Controller":
        """A new controller with these gains, validated; this one is left untouched."""

    def with_weights(self, weights: Mapping[str, Any]) -> "Controller":
        """A new controller designed from weights; this one is left untouched."""
        raise GainError("weights", None, f"the {self.name} controller is not designed from weights; set gains")

    @abstractmethod
    def transfer_state(self, old: "Controller") -> None:
        """Carry estimator state and integrators over from ``old`` (being replaced)."""

    @property
    def estimate(self) -> np.ndarray | None:
        """Latest state estimate (a view overwritten by the next step), or None."""
        return None

    @property
    def q_measured(self) -> np.ndarray | None:
        """Strain-derived modal coordinates of the last step (arm), or None."""
        return None

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} on {getattr(self.rig, 'name', '?')!r}>"


# --------------------------------------------------------------------------- checks
def check_keys(where: str, given: Mapping[str, Any], allowed: Iterable[str]) -> None:
    """Refuse keys outside ``allowed`` (a typo must not be silently ignored)."""
    if not isinstance(given, Mapping):
        raise GainError(where, given, "must be an object of named values")
    allowed = list(allowed)
    for k in given:
        if k not in allowed:
            raise GainError(f"{where}.{k}", None, f"unknown key; expected one of {', '.join(allowed)}")


def matrix(field: str, value: Any, shape: tuple[int, ...], *, diag_ok: bool = False) -> np.ndarray:
    """``value`` as a finite float array of ``shape``.

    A flat list of the right total size is reshaped; with ``diag_ok`` a
    square matrix may also be given as its diagonal (n,), and a 1×1 one as a
    bare number.
    """
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise GainError(field, value, f"must be numbers in shape {_shape(shape)}") from None
    square = len(shape) == 2 and shape[0] == shape[1]
    if diag_ok and square and a.shape in ((shape[0],), ()) and (a.ndim == 1 or shape[0] == 1):
        a = np.diag(np.atleast_1d(a))
    elif a.shape != shape and a.size == math.prod(shape) and a.ndim <= 2 and (len(shape) == 1 or 1 in shape):
        a = a.reshape(shape)  # a row or column vector given flat: unambiguous
    if a.shape != shape:
        hint = f" (or its diagonal, {shape[0]} numbers)" if diag_ok and square else ""
        raise GainError(field, value, f"wrong shape {_shape(a.shape)}; expected {_shape(shape)}{hint}")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise GainError(field, value, f"entry {list(idx)} is {float(a[idx])!r}; every entry must be a finite number")
    return a


def _shape(s: tuple[int, ...]) -> str:
    return "(" + ", ".join(map(str, s)) + ")" if len(s) != 1 else f"({s[0]},)"


def symmetric_psd(field: str, M: np.ndarray, *, definite: bool = False) -> np.ndarray:
    """Check M = Mᵀ and M ⪰ 0 (M ≻ 0 with ``definite``); return the symmetrised M."""
    scale = max(float(np.max(np.abs(M))), 1e-300)
    if np.max(np.abs(M - M.T)) > _SYM_TOL * scale:
        raise GainError(field, M, "must be symmetric")
    M = 0.5 * (M + M.T)
    lam = float(np.min(np.linalg.eigvalsh(M))) if M.size else 0.0
    if definite and lam <= _SYM_TOL * scale * 1e-3:
        raise GainError(field, M, f"must be positive definite (≻ 0); smallest eigenvalue {lam:.3g}")
    if not definite and lam < -_SYM_TOL * scale:
        raise GainError(field, M, f"must be positive semidefinite (⪰ 0); smallest eigenvalue {lam:.3g}")
    return M


def positive(field: str, value: Any, *, integer: bool = False, allow_zero: bool = False) -> float:
    """A finite number > 0 (≥ 0 with ``allow_zero``)."""
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    v = float(value) if ok else math.nan
    if not ok or not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise GainError(field, value, "must be a finite number " + (">= 0" if allow_zero else "> 0"))
    if integer and v != int(v):
        raise GainError(field, value, "must be a whole number")
    return v


def stability_margin(field: str, eigs: np.ndarray, force: bool) -> float:
    """Largest |λ| of a discrete closed loop; refuse ≥ 1 unless ``force``."""
    rho = float(np.max(np.abs(eigs)))
    if not math.isfinite(rho) or (rho >= 1.0 and not force):
        raise GainError(field, None, f"closed loop unstable on the linear model: largest closed-loop eigenvalue "
                                     f"magnitude {rho:.6g} (must be < 1); set force=true to apply anyway")
    return rho


def jsonable(a: Any) -> Any:
    """Nested lists of floats (complex → [re, im]) for a JSON response."""
    a = np.asarray(a)
    if np.iscomplexobj(a):
        return [[float(z.real), float(z.imag)] for z in a.ravel()]
    return a.astype(float).tolist()
