"""State estimators for the flexible arm: DARE observer and steady-state Kalman filter.

Model x(k+1) = A x(k) + B u(k) + w, z(k) = C x(k) + v with the seed's
measurement z = [θ, q̂₁..q̂_N, θ̇] (``controllers.armmodel``).

Both gains come from the same discrete algebraic Riccati equation (DARE)
on the dual system (seed 001 appendix D; physics-notes.md §7):

    X = A X Aᵀ − A X Cᵀ (C X Cᵀ + R)⁻¹ C X Aᵀ + Q

- observer (seed): Q, R are design weights Qo, Ro; ``control.dare(A.T, C.T, Qo, Ro)``
  returns G with L = Gᵀ = A X Cᵀ (C X Cᵀ + R)⁻¹;
- Kalman filter: Q, R are the covariances of w and v; ``control.dlqe`` returns
  the same *predictor* gain L (physics-notes.md §7: not MATLAB's filter gain M).

The seed writes the observer Riccati equation backwards in time
(physics-notes.md §6 G2) and drops the leading A of the Kalman correction
term (§6 G4); the steady state above is the corrected one.

Which recursion runs. :class:`Estimator` uses the *filter* (current) form,
so the command of cycle k already uses the measurement of cycle k:

    x̂(k|k)   = x̂(k|k−1) + M (z(k) − C x̂(k|k−1)),    M = X Cᵀ (C X Cᵀ + R)⁻¹
    x̂(k+1|k) = A x̂(k|k) + B u(k)

which is algebraically the seed's predictor x̂(k+1) = A x̂ + B u + L(z − C x̂)
(seed appendix D, hats restored: §6 G5) with L = A M. The error dynamics
are A − L C in both forms. Gains are reported in the seed's predictor form L.
"""

from __future__ import annotations

import numpy as np

from controllers.base import GainError


def _riccati_failure(field: str, exc: Exception) -> GainError:
    return GainError(field, None, f"the Riccati equation has no stabilising solution for these weights ({exc}); "
                                  "make every unstable or undamped mode visible through the weights")


def observer_gain(A: np.ndarray, C: np.ndarray, Qo: np.ndarray, Ro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predictor-form observer gain from the DARE, seed appendix D.

    Parameters
    ----------
    A : (n, n), C : (p, n) the discrete model
    Qo : (n, n) ⪰ 0, Ro : (p, p) ≻ 0 design weights

    Returns
    -------
    L : (n, p) predictor gain A X Cᵀ (C X Cᵀ + Ro)⁻¹
    X : (n, n) the DARE solution (a-priori error "covariance")
    """
    import control

    try:
        X, _, G = control.dare(A.T, C.T, Qo, Ro)
    except Exception as exc:  # python-control raises several types for an unsolvable DARE
        raise _riccati_failure("weights", exc) from None
    return np.asarray(G).T.copy(), np.asarray(X)


def kalman_gain(A: np.ndarray, C: np.ndarray, QN: np.ndarray, RN: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Kalman predictor gain, ``control.dlqe`` with G = I.

    Parameters
    ----------
    QN : (n, n) covariance of the process noise w per sample
    RN : (p, p) covariance of the measurement noise v

    Returns
    -------
    L : (n, p) predictor gain (``dlqe``'s L = A P Cᵀ (C P Cᵀ + RN)⁻¹)
    P : (n, n) a-priori error covariance
    """
    import control

    try:
        L, P, _ = control.dlqe(A, np.eye(A.shape[0]), C, QN, RN)
    except Exception as exc:
        raise _riccati_failure("weights", exc) from None
    return np.asarray(L), np.asarray(P)


def filter_gain(X: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Filter-form gain M = X Cᵀ (C X Cᵀ + R)⁻¹ (n, p), with L = A M."""
    return np.linalg.solve(C @ X @ C.T + R, C @ X).T


def torque_process_noise(B: np.ndarray, sigma_tau: float, floor: float = 1e-12) -> np.ndarray:
    """QN = σ_τ² B Bᵀ + floor·I: an unknown torque of std σ_τ (N m) held over each sample.

    The floor keeps every state slightly uncertain, so the filter never
    locks on to the model entirely (unmodelled modes, friction).
    """
    return sigma_tau**2 * (B @ B.T) + floor * np.eye(B.shape[0])


class Estimator:
    """Steady-state estimator in the filter form (see the module docstring).

    All buffers are allocated here: ``W = [F | G | A | b]`` with
    F = I − MC, G = MY (so x̂(k|k) = F x̂(k|k−1) + G y), and one state
    vector ``buf`` = [x̂(k|k−1), x̂(k|k), last y, last setpoint, last u]
    (``controllers.kernels``). The controllers run correction, control law
    and prediction as one compiled call on these buffers
    (``kernels.lqg_step``); :meth:`correct` and :meth:`predict` are the
    readable reference, and allocate nothing either.

    Parameters
    ----------
    A, B, C : the discrete model, (n, n), (n, 1), (p, n)
    Y : (p, ny) measurement map z = Y y
    M : (n, p) filter gain
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Y: np.ndarray, M: np.ndarray):
        n, ny = A.shape[0], Y.shape[1]
        self.C, self.Y, self.M = np.asarray(C), np.asarray(Y), np.asarray(M)
        self.W = np.ascontiguousarray(np.hstack([np.eye(n) - M @ C, M @ Y, A, B[:, :1]]))
        self.buf = np.zeros(2 * n + ny + 2)
        self._Cpinv = np.linalg.pinv(C)   # z → x with the unmeasured velocities at 0
        self._views()

    def _views(self) -> None:
        n, ny = self.W.shape[0], self.Y.shape[1]
        W, buf = self.W, self.buf
        self.F, self.G, self.A, self.b = W[:, :n], W[:, n:n + ny], W[:, n + ny:2 * n + ny], W[:, 2 * n + ny]
        self.x_pred = buf[:n]              # x̂(k|k−1)
        self.x = buf[n:2 * n]              # x̂(k|k), the estimate the control law uses
        self.y_last = buf[2 * n:2 * n + ny]
        self.eps_last = buf[2 * n + 2:2 * n + ny]
        self._gy = np.zeros(n)
        self._bu = np.zeros(n)

    def __getstate__(self) -> dict:
        # views would pickle as independent copies: keep the owners, rebuild the views
        return {k: self.__dict__[k] for k in ("C", "Y", "M", "W", "buf", "_Cpinv")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._views()

    def correct(self, y: np.ndarray) -> np.ndarray:
        """x̂(k|k) from the driver's y (ny,); returns the internal buffer."""
        np.dot(self.G, y, out=self._gy)
        np.dot(self.F, self.x_pred, out=self.x)
        self.x += self._gy
        return self.x

    def predict(self, u: float) -> None:
        """x̂(k+1|k) = A x̂(k|k) + B u, with u the torque actually applied (clipped)."""
        np.dot(self.A, self.x, out=self.x_pred)
        np.multiply(self.b, u, out=self._bu)
        self.x_pred += self._bu

    def reset(self, y: np.ndarray) -> None:
        """Start at the measured θ, q̂, θ̇ with q̇ = 0 (no estimate jump at the next step)."""
        y = np.asarray(y, dtype=float)
        self.x_pred[:] = self._Cpinv @ (self.Y @ y)
        self.x[:] = self.x_pred
        self.y_last[:] = y

    def load(self, other: "Estimator") -> None:
        """Continue from another estimator of the same size (x̂(k|k−1), last y, setpoint, u)."""
        self.buf[:] = other.buf
