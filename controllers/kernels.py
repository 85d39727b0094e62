"""Compiled hot paths of the controllers (numba): one call per control cycle.

Each kernel works on buffers its controller allocated at construction and
allocates nothing. The math is documented where the controllers are
(``controllers.lqg``, ``controllers.scara``); these are the same formulas
written as loops, because a numpy expression per line costs ~1 µs of call
overhead each, which is most of a 1 kHz budget's share. ``cache=True``
keeps the compiled code between processes (``NUMBA_CACHE_DIR``); the server
warms the step on a throw-away copy before the loop starts.
"""

from __future__ import annotations

import math

from numba import njit


# Estimator buffer layout (``controllers.estimators.Estimator.buf``), n states, ny outputs:
# [x̂(k|k−1) (n) | x̂(k|k) (n) | last y (ny) | last setpoint | last u]
# Weights W = [F | G | A | b], shape (n, n + ny + n + 1).


@njit(cache=True)
def lqg_step(W, k, kv, umax, y, sp, buf):
    """One LQG cycle, filter form; returns the clipped torque u (N m).

    x = F x_pred + G y;  u = clip(k₀ r + k_kv ṙ − k·x, ±umax);  x_pred = A x + b u,
    with ``sp`` = [r] or [r, ṙ, …]; buffers as laid out above, updated in place.
    """
    n = W.shape[0]
    ny = y.shape[0]
    if ny != buf.shape[0] - 2 * n - 2 or sp.shape[0] < 1:
        raise ValueError("lqg_step: y must be [theta, theta_dot, eps_1..eps_k] and setpoint [theta_ref, ...]")
    g0 = n              # column of G in W
    a0 = n + ny         # column of A
    b0 = n + ny + n     # column of b
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += W[i, j] * buf[j]
        for j in range(ny):
            s += W[i, g0 + j] * y[j]
        buf[n + i] = s
    u = k[0] * sp[0]
    if sp.shape[0] > 1:
        u += k[kv] * sp[1]
    for i in range(n):
        u -= k[i] * buf[n + i]
    if u > umax:
        u = umax
    elif u < -umax:
        u = -umax
    for i in range(n):
        s = W[i, b0] * u
        for j in range(n):
            s += W[i, a0 + j] * buf[n + j]
        buf[i] = s
    for j in range(ny):
        buf[2 * n + j] = y[j]
    buf[2 * n + ny] = sp[0]
    buf[2 * n + ny + 1] = u
    return u


# SCARA state layout S (25,):
# [r(k−1) (3) | r(k−2) (3) | samples since the last jump | reference used [q_r, q̇_r, q̈_r] (9)
#  | joint state used [q, q̇] (6) | ∫e dt (3, PID only)]
S_PREV, S_PREV2, S_HIST, S_REF, S_X, S_INT, S_LEN = 0, 3, 6, 7, 16, 22, 25
# Gains G rows: computed torque [kp, kd, lim, acc_jump]; PID [kp, ki, kd, gff, lim, acc_jump].
# Parameters P = [A, B, C, m₃, g, h].


@njit(cache=True)
def _reference(sp, S, h, acc_jump):
    """Reference [q_r, q̇_r, q̈_r] into S[S_REF:] from sp (3,) or (9,).

    From (3,): backward differences once two earlier samples exist; an
    acceleration beyond ``acc_jump`` on any joint is a jump: no feed-forward,
    and the history restarts.
    """
    r = S_REF
    if sp.shape[0] != 3 and sp.shape[0] != 9:
        raise ValueError("SCARA setpoint must be [theta1, theta2, d3] (3,) or with rates and accelerations (9,)")
    if sp.shape[0] == 9:
        for i in range(9):
            S[r + i] = sp[i]
        return
    jump = False
    for j in range(3):
        v = 0.0
        a = 0.0
        if S[S_HIST] >= 2.0:
            v = (sp[j] - S[S_PREV + j]) / h
            a = (sp[j] - 2.0 * S[S_PREV + j] + S[S_PREV2 + j]) / (h * h)
            if abs(a) > acc_jump[j]:
                jump = True
        S[r + j] = sp[j]
        S[r + 3 + j] = v
        S[r + 6 + j] = a
    if jump:
        for i in range(3, 9):
            S[r + i] = 0.0
        S[S_HIST] = 0.0
    for j in range(3):
        S[S_PREV2 + j] = S[S_PREV + j]
        S[S_PREV + j] = sp[j]
    S[S_HIST] += 1.0


@njit(cache=True)
def _clip3(u, lim):
    for j in range(3):
        if u[j] > lim[j]:
            u[j] = lim[j]
        elif u[j] < -lim[j]:
            u[j] = -lim[j]


@njit(cache=True)
def computed_torque_step(P, G, y, sp, S, u):
    """u = D(q)(q̈_r + kd(q̇_r − q̇) + kp(q_r − q)) + h(q, q̇) + g, clipped (physics-notes.md §5 (5.3))."""
    if y.shape[0] < 6:
        raise ValueError("SCARA measurement must be [theta1, theta2, d3, theta1_dot, theta2_dot, d3_dot]")
    _reference(sp, S, P[5], G[3])
    r, x = S_REF, S_X
    for i in range(6):
        S[x + i] = y[i]
    kp, kd = G[0], G[1]
    v1 = S[r + 6] + kd[0] * (S[r + 3] - y[3]) + kp[0] * (S[r] - y[0])
    v2 = S[r + 7] + kd[1] * (S[r + 4] - y[4]) + kp[1] * (S[r + 1] - y[1])
    v3 = S[r + 8] + kd[2] * (S[r + 5] - y[5]) + kp[2] * (S[r + 2] - y[2])
    A, B, C, m3, g = P[0], P[1], P[2], P[3], P[4]
    c2 = math.cos(y[1])
    s2 = math.sin(y[1])
    d12 = C + B * c2
    w1 = y[3]
    w2 = y[4]
    u[0] = (A + C + 2.0 * B * c2) * v1 + d12 * v2 - B * s2 * (2.0 * w1 * w2 + w2 * w2)
    u[1] = d12 * v1 + C * v2 + B * s2 * w1 * w1
    u[2] = m3 * (v3 + g)
    _clip3(u, G[2])


@njit(cache=True)
def joint_pid_step(P, G, y, sp, S, u):
    """u_j = kp e + ki ∫e + kd(q̇_r − q̇) + gff_j, clipped; conditional integration (anti-windup)."""
    if y.shape[0] < 6:
        raise ValueError("SCARA measurement must be [theta1, theta2, d3, theta1_dot, theta2_dot, d3_dot]")
    h = P[5]
    _reference(sp, S, h, G[5])
    r = S_REF
    for i in range(6):
        S[S_X + i] = y[i]
    kp, ki, kd, gff, lim = G[0], G[1], G[2], G[3], G[4]
    for j in range(3):
        e = S[r + j] - y[j]
        I = S_INT + j
        uj = kp[j] * e + ki[j] * S[I] + kd[j] * (S[r + 3 + j] - y[3 + j]) + gff[j]
        L = lim[j]
        if ki[j] > 0.0 and ((-L < uj < L) or ((uj > 0.0) != (e > 0.0))):
            S[I] += e * h
            bound = L / ki[j]
            if S[I] > bound:
                S[I] = bound
            elif S[I] < -bound:
                S[I] = -bound
        u[j] = uj
    _clip3(u, lim)
