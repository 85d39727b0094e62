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


@njit(cache=True)
def lqg_step(F, G, A, b, k, kv, y, sp, umax, x_pred, x):
    """One LQG cycle, filter form; returns the clipped torque u (N m).

    x = F x_pred + G y;  u = clip(k₀ r + k_kv ṙ − k·x, ±umax);  x_pred = A x + b u.
    ``sp`` is [r] or [r, ṙ, …]; x (n,), x_pred (n,) are updated in place.
    """
    n = x.shape[0]
    ny = y.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += F[i, j] * x_pred[j]
        for j in range(ny):
            s += G[i, j] * y[j]
        x[i] = s
    u = k[0] * sp[0]
    if sp.shape[0] > 1:
        u += k[kv] * sp[1]
    for i in range(n):
        u -= k[i] * x[i]
    if u > umax:
        u = umax
    elif u < -umax:
        u = -umax
    for i in range(n):
        s = b[i] * u
        for j in range(n):
            s += A[i, j] * x[j]
        x_pred[i] = s
    return u


@njit(cache=True)
def joint_reference(sp, prev, prev2, hist, h, acc_jump, r):
    """Reference [q_r, q̇_r, q̈_r] (9,) into r from sp (3,) or (9,).

    From (3,): backward differences once two earlier samples exist
    (``hist[0]`` counts them); an acceleration beyond ``acc_jump`` on any
    joint is a jump: no feed-forward, and the history restarts.
    """
    if sp.shape[0] >= 9:
        for i in range(9):
            r[i] = sp[i]
        return
    jump = False
    for j in range(3):
        v = 0.0
        a = 0.0
        if hist[0] >= 2:
            v = (sp[j] - prev[j]) / h
            a = (sp[j] - 2.0 * prev[j] + prev2[j]) / (h * h)
            if abs(a) > acc_jump[j]:
                jump = True
        r[j] = sp[j]
        r[3 + j] = v
        r[6 + j] = a
    if jump:
        for i in range(3, 9):
            r[i] = 0.0
        hist[0] = 0
    for j in range(3):
        prev2[j] = prev[j]
        prev[j] = sp[j]
    hist[0] += 1


@njit(cache=True)
def _clip3(u, lim):
    for j in range(3):
        if u[j] > lim[j]:
            u[j] = lim[j]
        elif u[j] < -lim[j]:
            u[j] = -lim[j]


@njit(cache=True)
def computed_torque(P, kp, kd, lim, y, r, x, u):
    """u = D(q)(q̈_r + kd(q̇_r − q̇) + kp(q_r − q)) + h(q, q̇) + g, clipped; P = [A, B, C, m₃, g].

    physics-notes.md §5 (5.3). x (6,) receives the joint state used.
    """
    for i in range(6):
        x[i] = y[i]
    v1 = r[6] + kd[0] * (r[3] - x[3]) + kp[0] * (r[0] - x[0])
    v2 = r[7] + kd[1] * (r[4] - x[4]) + kp[1] * (r[1] - x[1])
    v3 = r[8] + kd[2] * (r[5] - x[5]) + kp[2] * (r[2] - x[2])
    A, B, C, m3, g = P[0], P[1], P[2], P[3], P[4]
    c2 = math.cos(x[1])
    s2 = math.sin(x[1])
    d12 = C + B * c2
    w1 = x[3]
    w2 = x[4]
    u[0] = (A + C + 2.0 * B * c2) * v1 + d12 * v2 - B * s2 * (2.0 * w1 * w2 + w2 * w2)
    u[1] = d12 * v1 + C * v2 + B * s2 * w1 * w1
    u[2] = m3 * (v3 + g)
    _clip3(u, lim)


@njit(cache=True)
def joint_pid(kp, ki, kd, gff, lim, h, y, r, x, integral, u):
    """u_j = kp e + ki ∫e + kd(q̇_r − q̇) + gff_j, clipped; conditional integration (anti-windup)."""
    for i in range(6):
        x[i] = y[i]
    for j in range(3):
        e = r[j] - x[j]
        uj = kp[j] * e + ki[j] * integral[j] + kd[j] * (r[3 + j] - x[3 + j]) + gff[j]
        L = lim[j]
        if ki[j] > 0.0 and ((-L < uj < L) or ((uj > 0.0) != (e > 0.0))):
            integral[j] += e * h
            bound = L / ki[j]
            if integral[j] > bound:
                integral[j] = bound
            elif integral[j] < -bound:
                integral[j] = -bound
        u[j] = uj
    _clip3(u, lim)
