"""Prediction-error machinery: a steady-state Kalman filter on a candidate model and
piecewise k-step-ahead predictions restarted from the filtered state.

Why not only a free run: the hub is a double integrator, so a free run driven
by the measured torque drifts away from the measurement for any small
error — in closed loop the controller hides the drift in the data but not in
the model. A k-step prediction (MATLAB ``compare(data, sys, k)``) starts every
window from the filter's estimate x̂(s|s) and runs the model open loop over k
samples; its error measures what the model gets wrong over that horizon, and
a missing effect (friction, delay, damping …) accumulates inside each window.

Both rig kinds share this module. The flexible arm's model is the plant
kernel ``plant.flexarm.kernel`` (the very code the simulator and the
simulated driver run); the SCARA's is ``plant.scara.kernel``, whose state is
measured directly, so its windows start from the measured state.

Notation: y (n, n_y) measured outputs, u (n, n_u) commanded inputs, K (n_x,
n_y) the filter gain (filtered form, x̂(k|k) = x̂(k|k−1) + K(y − ŷ)).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from scipy.linalg import solve_discrete_are

from plant.flexarm import kernel as ak
from plant.scara.kernel import step as scara_step

# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class Evaluation:
    """One model run over a record (either rig kind).

    cost : mean squared normalised k-step error over scored samples and channels
    cost_channels : (n_y,) the same per channel
    cost_halves : (2,) first and second half of the scored samples
    residual : (m,) normalised errors, flattened (for least squares)
    halves_channels : (2, n_y) cost per half and channel
    pred : (n, n_y) piecewise k-step predictions
    innov : (n, n_y) one-step innovations (the SCARA: measured − predicted)
    states : (n, n_x) filtered states (the SCARA: the measured ones)
    truth : the truth description the model ran with
    """

    cost: float
    cost_channels: np.ndarray
    cost_halves: np.ndarray
    residual: np.ndarray
    halves_channels: np.ndarray
    pred: np.ndarray
    innov: np.ndarray
    states: np.ndarray
    truth: object
    pred_states: np.ndarray | None = None  # (n, n_x) the model's own (k-step) trajectory
    nrmse: np.ndarray | None = None        # (n_y,) ‖y − ŷ‖/‖y − ȳ‖ over the scored samples (inf: a flat channel)

    @property
    def light(self) -> bool:
        return self.pred is None

    def lightened(self) -> "Evaluation":
        """The same without the time series (kept for decisions: costs, the residual and the NRMSE)."""
        return replace(self, pred=None, innov=None, states=None, pred_states=None)

    @classmethod
    def from_errors(cls, r: np.ndarray, half: int, pred, innov, states, truth, pred_states,
                    y: np.ndarray, scale: np.ndarray) -> "Evaluation":
        """From normalised errors r = (y − ŷ)/scale (m, n_y) of the scored samples ``y``;
        ``half`` splits them in two. Keeps the per-channel NRMSE of MATLAB's ``compare``."""
        if not np.all(np.isfinite(r)):  # a model that blows up on this record is infinitely wrong
            r = np.full_like(r, 1e150)
        den = np.sqrt(((y - y.mean(axis=0)) ** 2).sum(axis=0))
        with np.errstate(divide="ignore"):
            nrmse = np.where(den > 0, np.sqrt((r * r).sum(axis=0)) * scale / den, np.inf)
        r2 = r * r
        ch = r2.mean(axis=0)
        hc = np.vstack([r2[:half].mean(axis=0), r2[half:].mean(axis=0)])
        return cls(float(ch.mean()), ch, hc.mean(axis=1), r.ravel(), hc, pred, innov, states, truth, pred_states,
                   nrmse)


# --------------------------------------------------------------------------- arm kernels


@njit(cache=True, nogil=True, _nrt=False)
def _correct(P, K, x, yh, Y, s, innov):
    """Measurement update at row s: innov[s] = y − ŷ(s|s−1), x += K innov[s]."""
    ny = Y.shape[1]
    ak.outputs(x, P, yh)
    for c in range(ny):
        innov[s, c] = Y[s, c] - yh[c]
    for i in range(x.shape[0]):
        acc = 0.0
        for c in range(ny):
            acc += K[i, c] * innov[s, c]
        x[i] += acc


@njit(cache=True, nogil=True, _nrt=False)
def _filter_predict(P, K, x, xp, wk, wk2, yh, yp, U, Y, horizon, burn, pred, innov, xlog, xplog):
    n, ny = Y.shape
    nx = x.shape[0]
    for s in range(n):
        _correct(P, K, x, yh, Y, s, innov)
        for i in range(nx):
            xlog[s, i] = x[i]
        if s < burn or (s - burn) % horizon == 0:
            for i in range(nx):
                xp[i] = x[i]
        ak.outputs(xp, P, yp)
        for c in range(ny):
            pred[s, c] = yp[c]
        for i in range(nx):
            xplog[s, i] = xp[i]
        ak.advance(x, U[s], P, wk)
        ak.advance(xp, U[s], P, wk2)


def arm_filter_predict(P, K, x0, U, Y, horizon, burn, pred, innov, xlog, xplog=None):
    """Run the filter and the piecewise predictor over a record.

    pred[s] = ŷ(s | s0) with s0 the start of the window containing s (windows
    of ``horizon`` samples from ``burn`` on); innov[s] = y(s) − ŷ(s|s−1).
    ``xlog`` (n, n_x) receives the filtered states, ``xplog`` the predictor's
    (the model's own trajectory, for the 3D ghost). Before ``burn`` the
    prediction equals the filtered output (no error counted there).
    """
    ny = Y.shape[1]
    if xplog is None:
        xplog = np.empty_like(xlog)
    width = max(x0.shape[0], 2 * int(P.ip[0]) + 2 * int(P.ip[1]))
    _filter_predict(P, np.ascontiguousarray(K), x0.copy(), x0.copy(), np.zeros((8, width)), np.zeros((8, width)),
                    np.zeros(ny), np.zeros(ny), U, Y, horizon, burn, pred, innov, xlog, xplog)


@njit(cache=True, nogil=True, _nrt=False)
def _free_run(P, x, wk, yp, U, start, pred):
    for s in range(start, U.shape[0]):
        ak.outputs(x, P, yp)
        for c in range(yp.shape[0]):
            pred[s, c] = yp[c]
        ak.advance(x, U[s], P, wk)


def arm_free_run(P, x0, U, start, pred):
    """Open-loop simulation from x0 at sample ``start`` driven by U; pred[s] for s ≥ start."""
    width = max(x0.shape[0], 2 * int(P.ip[0]) + 2 * int(P.ip[1]))
    _free_run(P, x0.copy(), np.zeros((8, width)), np.zeros(pred.shape[1]), U, start, pred)


def arm_linear_system(plant) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Discrete (A, B, C, G) of a built arm plant's linear part, the held slots (command, clock) removed.

    A, B for one sample (sub-steps composed); C maps the state to y = [θ, θ̇, ε];
    G (n_x,) is how a torque disturbance at the driven joint enters over one sample.
    """
    P = plant.params
    nsub = int(P.ip[ak.I_NSUB])
    E = np.linalg.matrix_power(P.E_full, nsub)
    iu = int(P.ip[ak.I_U])
    keep = [i for i in range(plant.n_aug) if i not in plant.held]
    A = E[np.ix_(keep, keep)]
    B = E[keep, iu]
    nz, N = int(P.ip[ak.I_NZ]), int(P.ip[ak.I_N])
    jm = int(P.ip[ak.I_JMEAS])
    ny = 2 + P.C_eps.shape[0]
    C = np.zeros((ny, plant.n_aug))
    C[0, jm] = 1.0
    C[1, nz + jm] = 1.0
    C[2:, 1:1 + N] = P.C_eps
    C = C[:, keep]
    # a torque disturbance acts where the motor does, bypassing any amplifier lag
    jact = int(P.ip[ak.I_JACT])
    Gc = np.zeros(plant.n_aug)
    Gc[nz:2 * nz] = P.Minv[:, jact]
    h = plant.h
    G = (E @ Gc)[keep] * h
    return A, B, C, G


def kalman_gain(A: np.ndarray, C: np.ndarray, G: np.ndarray, sigma_y: np.ndarray,
                sigma_tau: float, sigma_x: np.ndarray | None = None) -> np.ndarray:
    """Steady-state filtered-form gain K = P Cᵀ(CPCᵀ + R)⁻¹ (P a priori, DARE).

    Process noise: a white torque disturbance of std ``sigma_tau`` (N m) entering
    through G, plus optional white noise ``sigma_x`` on every state; R = diag(σ_y²).
    """
    Q = sigma_tau**2 * np.outer(G, G)
    if sigma_x is not None:
        Q = Q + np.diag(sigma_x**2)
    Q = Q + 1e-18 * np.eye(A.shape[0])
    R = np.diag(np.maximum(sigma_y, 1e-12) ** 2)
    Pm = solve_discrete_are(A.T, C.T, Q, R)
    S = C @ Pm @ C.T + R
    return np.linalg.solve(S, C @ Pm).T


def with_slot(K: np.ndarray, n_aug: int, slot) -> np.ndarray:
    """Re-insert zero rows for the held slots (an index or several: ``ArmPlant.held``) of the augmented state."""
    out = np.zeros((n_aug, K.shape[1]))
    held = {int(slot)} if np.ndim(slot) == 0 else {int(i) for i in slot}
    keep = [i for i in range(n_aug) if i not in held]
    out[keep] = K
    return out


# --------------------------------------------------------------------------- SCARA kernels
@njit(cache=True, nogil=True)
def scara_predict(params, Y, U, h, nsub, horizon, burn, pred):
    """Piecewise k-step predictions of the SCARA from the measured state.

    The SCARA measures its full state (joint positions and rates), so each
    window starts at the measured state; pred[s] for s < burn is the measurement.
    """
    n = Y.shape[0]
    x = np.zeros(6)
    xn = np.zeros(6)
    for s in range(n):
        if s < burn or (s - burn) % horizon == 0:
            x[:] = Y[s, :6]
        pred[s, :] = x
        scara_step(params, x, U[s], h, nsub, xn)
        x[:] = xn


@njit(cache=True, nogil=True, _nrt=False)
def arm_filter_block(P, K, x, wk, yh, U, Y, innov):
    """Advance a running filter over a block of rows (the live model monitor).

    For each row: innov = y − ŷ(k|k−1), correct x, then advance with the row's
    command. ``x`` (the filter state) and the scratch ``wk``, ``yh`` persist
    between calls.
    """
    for s in range(Y.shape[0]):
        _correct(P, K, x, yh, Y, s, innov)
        ak.advance(x, U[s], P, wk)


def innovation_covariance(A: np.ndarray, C: np.ndarray, G: np.ndarray, sigma_y: np.ndarray,
                          sigma_tau: float) -> np.ndarray:
    """S = C P Cᵀ + R of the steady-state filter of :func:`kalman_gain` (the innovations' covariance)."""
    Q = sigma_tau**2 * np.outer(G, G) + 1e-18 * np.eye(A.shape[0])
    R = np.diag(np.maximum(sigma_y, 1e-12) ** 2)
    Pm = solve_discrete_are(A.T, C.T, Q, R)
    return C @ Pm @ C.T + R
