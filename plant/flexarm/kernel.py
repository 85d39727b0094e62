"""Fixed-step simulation kernel of the flexible arm (numba).

One step advances the arm by one sample h with the command held (ZOH). The
same compiled functions serve the offline simulator (``plant.simulate``), the
simulated driver (real time, one call per loop cycle) and the analysis.

Model. The nominal arm of ``plant.flexarm.model`` plus every knob of
:class:`~plant.effects.base.ArmTruth`. Generalised coordinates
z = [θ_h, q₁..q_N, (θ_m)] — θ_m, the motor rotor, exists only when the drive
is compliant or has backlash — and velocities v = ż. The augmented state is

    x = [z (n_z), v (n_z), (τ_d: delivered torque, with an amplifier lag or a voltage amplifier), (t), u]

with the held command u as a state of zero derivative, so that the linear
part ẋ = Āx contains the input and ``expm`` integrates it *exactly*. The
clock t (s) exists only when a user term reads the time (spec §3.2 ``t``): its
row of Ā is zero and its derivative, 1, is part of the remainder, which
Lawson's RK4 integrates exactly, so every stage sees its own time:

    M_L v̇ = −K z − D v + e_act τ + f_nl(z, v),

M_L the linearised mass matrix (1.9) (block-diagonal with the rotor), K the
beam stiffness (+ the compliance spring), D modal damping and viscous
friction, e_act the joint the motor drives. Behind a voltage amplifier
(``motor.amplifier = "voltage"``) τ_d is the winding's current times K_T:
(L/R) τ̇_d = u − τ_d − (K_T K_E/R) ω_m (``rig.Motor.back_emf_damping``). The nonlinear remainder — the
configuration-dependent inertia J_T + qᵀ(N − G)q, Coriolis 2θ̇qᵀ(N − G)q̇ and
centrifugal θ̇²(N − G)q of (1.7)–(1.8), gravity of a tilted plane, the backlash
dead zone — is integrated by Lawson's integrating-factor RK4: exact when the
remainder vanishes, fourth order otherwise. The inertia term is regularised
beyond the second-order model's validity (``model.saturate_inertia``). M(q)⁻¹ differs from M_L⁻¹ by a
rank-one term (only the (0,0) entry varies), applied by Sherman–Morrison.

Coulomb friction is applied after each sub-step as an impulse (Moreau
time-stepping, ``hub_coulomb_friction.friction_impulse``), which gives exact
sticking. Outputs y = [θ, θ̇, ε₁..ε_k] are taken on the motor side.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg import expm

from plant.effects.amplifier_lag import lag_rows
from plant.effects.backlash import CONTACT_DAMPING, CONTACT_HZ, deadzone_torque
from plant.effects.base import ArmTruth
from plant.effects.base_tilt import GRAVITY, tilt_forces
from plant.effects.hub_compliance import add_spring
from plant.effects.hub_coulomb_friction import friction_impulse
from plant.effects.hub_viscous_friction import add_viscous
from plant.effects.modal_damping import modal_damping_matrix
from plant.effects.torque_saturation import clip_torque
from plant.effects.user import T_CHANNEL, T_DELIVERED, T_HUB, eval_node, pack_terms, uses_time
from plant.flexarm.model import ArmModel, arm_model, inertia_margin, saturate_inertia
from plant.rig import FlexArmRig

# The hot functions below allocate nothing and are compiled with ``_nrt=False``:
# with numba's reference counting on, passing the eleven arrays of
# ``KernelParams`` into a function too large to inline cost ~180 ns per call,
# ten times the arithmetic (measured: 1.7 µs → see bench/simulate.py).

# ip (int64) layout
I_NZ, I_N, I_TAU, I_U, I_JF, I_JMEAS, I_ROTOR, I_NSUB, I_NONLIN, I_HASNL, I_JACT, I_CLOCK = range(12)
# fp (float64) layout
F_H, F_ULIM, F_COULOMB, F_GSIN, F_PSI, F_M1, F_HALFW, F_KB, F_CB, F_DSAT = range(10)

# u*: user terms (spec §3.2, ``plant.effects.user``): packed trees, their roots and targets
KernelParams = namedtuple("KernelParams", "E_half E_full Minv Kz Dz NG w_grav C_eps offsets ip fp "
                                          "uop ua ub uval uroot utgt")


# --------------------------------------------------------------------------- compiled core
@njit(cache=True, _nrt=False)
def _matvec(A, x, out):
    n = A.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s


@njit(cache=True, _nrt=False)
def _nonlinear(x, P, out, wk):
    """Remainder ẋ − Āx, written to ``out`` (na,); ``wk`` scratch (≥ 2 n_z + N)."""
    ip, fp = P.ip, P.fp
    nz, N = ip[I_NZ], ip[I_N]
    out[:] = 0.0
    f = wk[:nz]
    f[:] = 0.0
    th, thd = x[0], x[nz]
    q = x[1:1 + N]
    qd = x[nz + 1:nz + 1 + N]
    delta = 0.0
    if ip[I_NONLIN]:
        NG = P.NG
        ngq = wk[nz:nz + N]
        cor = 0.0
        for i in range(N):
            s = 0.0
            for j in range(N):
                s += NG[i, j] * q[j]
            ngq[i] = s
            delta += q[i] * s
            cor += s * qd[i]
        delta, slope = saturate_inertia(delta, fp[F_DSAT])
        f[0] -= 2.0 * slope * thd * cor
        for i in range(N):
            f[1 + i] += slope * thd * thd * ngq[i]
    if fp[F_GSIN] != 0.0:
        qf = wk[nz + N:nz + 2 * N]
        f[0] += tilt_forces(th, q, P.w_grav, fp[F_M1], fp[F_GSIN], fp[F_PSI], qf)
        for i in range(N):
            f[1 + i] += qf[i]
    r = ip[I_ROTOR]
    if r >= 0 and fp[F_HALFW] > 0.0:
        tb = deadzone_torque(x[r] - th, x[nz + r] - thd, fp[F_HALFW], fp[F_KB], fp[F_CB])
        f[0] += tb
        f[r] -= tb
    for k in range(P.uroot.shape[0]):  # user terms entering as a hub torque (at the driven joint)
        if P.utgt[k] == T_HUB:
            f[ip[I_JACT]] += eval_node(P.uroot[k], P.uop, P.ua, P.ub, P.uval, x, nz, ip[I_JMEAS], ip[I_U], P.C_eps)
    if ip[I_CLOCK] >= 0:
        out[ip[I_CLOCK]] = 1.0  # dt/dt
    Minv = P.Minv
    g = out[nz:2 * nz]
    for i in range(nz):
        s = 0.0
        for j in range(nz):
            s += Minv[i, j] * f[j]
        g[i] = s
    if delta != 0.0:
        # Sherman–Morrison: M(q)⁻¹F = M_L⁻¹F − w δ (wᵀF)/(1 + δ w₀), w = M_L⁻¹e₀
        Kz, Dz = P.Kz, P.Dz
        s = 0.0
        for i in range(nz):
            Fi = f[i]
            for j in range(nz):
                Fi -= Kz[i, j] * x[j] + Dz[i, j] * x[nz + j]
            s += Minv[i, 0] * Fi
        s += Minv[ip[I_JACT], 0] * x[ip[I_TAU]]
        c = delta * s / (1.0 + delta * Minv[0, 0])
        for i in range(nz):
            g[i] -= Minv[i, 0] * c


@njit(cache=True, _nrt=False)
def _substep(x, P, wk):
    """One Lawson–RK4 sub-step of length h_sub, in place, then the friction impulse."""
    ip, fp = P.ip, P.fp
    h = fp[F_H]
    na = x.shape[0]
    stuck_from = -1e308
    if fp[F_COULOMB] > 0.0 and x[ip[I_NZ] + ip[I_JF]] == 0.0:
        stuck_from = x[ip[I_JF]]
    E1, E2 = P.E_half, P.E_full
    k1, k2, k3, k4 = wk[0], wk[1], wk[2], wk[3]
    a, b, c = wk[4], wk[5], wk[6]
    nl = wk[7]
    if ip[I_HASNL]:
        _nonlinear(x, P, k1, nl)
        for i in range(na):
            a[i] = x[i] + 0.5 * h * k1[i]
        _matvec(E1, a, b)                      # U2
        _nonlinear(b, P, k2, nl)
        _matvec(E1, x, c)                      # e^{Ah/2} x
        for i in range(na):
            a[i] = c[i] + 0.5 * h * k2[i]      # U3
        _nonlinear(a, P, k3, nl)
        _matvec(E1, k3, b)
        _matvec(E2, x, c)                      # e^{Ah} x
        for i in range(na):
            a[i] = c[i] + h * b[i]             # U4
        _nonlinear(a, P, k4, nl)
        for i in range(na):
            a[i] = k2[i] + k3[i]
        _matvec(E1, a, b)
        _matvec(E2, k1, a)
        for i in range(na):
            x[i] = c[i] + h / 6.0 * (a[i] + 2.0 * b[i] + k4[i])
    else:
        _matvec(E2, x, c)
        for i in range(na):
            x[i] = c[i]
    if fp[F_COULOMB] > 0.0:
        nz, jf = ip[I_NZ], ip[I_JF]
        Minv = P.Minv
        v = x[nz + jf]
        imp = friction_impulse(v, Minv[jf, jf], fp[F_COULOMB], h)
        if imp != 0.0:
            for i in range(nz):
                dv = Minv[i, jf] * imp
                x[nz + i] += dv
                x[i] += 0.5 * h * dv
            if imp == -v / Minv[jf, jf]:
                x[nz + jf] = 0.0  # stuck: exactly at rest
                if stuck_from >= -1e300:
                    x[jf] = stuck_from  # and it did not move during the step


@njit(cache=True, _nrt=False)
def advance(x, u, P, wk):
    """Advance the state x (na,) by one sample with command u (N m) held; in place."""
    iu = P.ip[I_U]
    if P.uroot.shape[0] > 0:
        # user terms on the delivered torque: evaluated with the new command, held over the sample
        x[iu] = u
        d = 0.0
        for k in range(P.uroot.shape[0]):
            if P.utgt[k] == T_DELIVERED:
                d += eval_node(P.uroot[k], P.uop, P.ua, P.ub, P.uval, x, P.ip[I_NZ], P.ip[I_JMEAS], iu, P.C_eps)
        u = u + d
    x[iu] = clip_torque(u, P.fp[F_ULIM])
    for _ in range(P.ip[I_NSUB]):
        _substep(x, P, wk)


@njit(cache=True, _nrt=False)
def outputs(x, P, y):
    """True outputs y = [θ, θ̇, ε₁..ε_k] (motor side) of state x, written into y."""
    ip = P.ip
    nz, N, jm = ip[I_NZ], ip[I_N], ip[I_JMEAS]
    y[0] = x[jm]
    y[1] = x[nz + jm]
    C = P.C_eps
    for k in range(C.shape[0]):
        s = P.offsets[k]
        for i in range(N):
            s += C[k, i] * x[1 + i]
        y[2 + k] = s
    for k in range(P.uroot.shape[0]):  # user terms on a measured channel: measured = true + term
        c = P.utgt[k] - T_CHANNEL
        if c >= 0:
            y[c] += eval_node(P.uroot[k], P.uop, P.ua, P.ub, P.uval, x, nz, jm, ip[I_U], C)


@njit(cache=True, nogil=True)   # whole records: the GIL stays free for the web process's other threads
def run_open_loop(x, U, P, wk, Y, X):
    """Simulate len(U) samples from x (modified in place).

    Y[k] (ny,) are the true outputs at t_k, before the command U[k] acts;
    X[k] the state at t_k. Returns nothing; the final state is left in x.
    """
    for k in range(U.shape[0]):
        outputs(x, P, Y[k])
        X[k, :] = x
        advance(x, U[k], P, wk)


# --------------------------------------------------------------------------- building
@dataclass(frozen=True, eq=False)
class ArmPlant:
    """A ready-to-run arm: the truth model, its kernel arrays and state layout.

    Attributes
    ----------
    model : the modal model actually simulated (N = modes + extra modes)
    params : kernel arrays (:data:`KernelParams`)
    h : sample time, s
    n_aug : length of the augmented state x
    rotor : index of θ_m in z, or −1 for a rigid drive
    clock : index of the time t in x, or −1 (no user term reads it)
    """

    rig: FlexArmRig
    truth: ArmTruth
    model: ArmModel
    params: KernelParams
    h: float
    n_aug: int
    rotor: int
    clock: int = -1

    @property
    def n_z(self) -> int:
        return int(self.params.ip[I_NZ])

    @property
    def n_outputs(self) -> int:
        return 2 + self.model.C_eps.shape[0]

    @property
    def held(self) -> tuple[int, ...]:
        """Slots of x that are inputs, not dynamics: the clock (if any) and the held command, ascending.

        A filter never corrects them and the linear part leaves them out."""
        iu = int(self.params.ip[I_U])
        return (self.clock, iu) if self.clock >= 0 else (iu,)

    def initial_state(self, theta: float = 0.0, theta_dot: float = 0.0, q=None, q_dot=None,
                      t: float = 0.0) -> np.ndarray:
        """Augmented state at hub angle θ (rad) and rate θ̇ (rad/s), beam shape q (m), at time t (s)."""
        x = np.zeros(self.n_aug)
        if self.clock >= 0:
            x[self.clock] = t
        nz, N = self.n_z, self.model.n_modes
        x[0], x[nz] = theta, theta_dot
        if self.rotor >= 0:
            x[self.rotor], x[nz + self.rotor] = theta, theta_dot
        if q is not None:
            x[1:1 + len(q)] = q
        if q_dot is not None:
            x[nz + 1:nz + 1 + len(q_dot)] = q_dot
        return x

    def workspace(self) -> np.ndarray:
        """Scratch memory for ``advance`` (allocate once, reuse every step)."""
        return np.zeros((8, max(self.n_aug, 2 * self.n_z + 2 * self.model.n_modes)))

    def hub_state(self, x: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """(θ_h, q, θ̇_h, q̇) of the beam side, for drawing and energy."""
        nz, N = self.n_z, self.model.n_modes
        return x[0], x[1:1 + N], x[nz], x[nz + 1:nz + 1 + N]


def _substeps(truth: ArmTruth, rotor_inertia: float, h: float, k_contact: float) -> int:
    n = 1
    if truth.backlash > 0.0:
        n = max(n, math.ceil(math.sqrt(k_contact / rotor_inertia) * h / 0.4))
    if truth.coulomb > 0.0 and (truth.compliance > 0.0 or truth.backlash > 0.0):
        n = max(n, 2)  # the friction impulse acts on the light rotor
    return n


def build_arm_plant(rig: FlexArmRig, truth: ArmTruth | None = None, h: float | None = None) -> ArmPlant:
    """Assemble the kernel arrays for ``rig`` with the effects in ``truth``.

    ``h`` defaults to the rig's sample period.
    """
    truth = ArmTruth() if truth is None else truth
    h = rig.sampling.period if h is None else h
    drive = truth.compliance > 0.0 or truth.backlash > 0.0
    J_m = rig.motor.rotor_inertia_or_default(rig.hub.inertia) if drive else 0.0
    m = arm_model(rig, modes=rig.model.modes + truth.extra_modes, extra_tip_mass=truth.payload,
                  hub_inertia=rig.hub.inertia - J_m, geometric=truth.foreshortening)
    N = m.n_modes
    nz = N + 1 + (1 if drive else 0)
    rotor = N + 1 if drive else -1
    # behind a voltage amplifier the winding lags the torque by T_e = L/R and the back-EMF damps the motor
    # shaft: T τ̇_d = u − τ_d − b ω_m. An amplifier lag as well is folded into one pole, T = T_a + T_e (two
    # small poles in series have that sum as their low-frequency delay)
    T_lag = truth.amp_time_constant + rig.motor.electrical_time_constant
    b_emf = rig.motor.back_emf_damping
    lag = T_lag > 0.0
    clock = 2 * nz + (1 if lag else 0) if uses_time(truth.user_terms) else -1
    na = 2 * nz + (1 if lag else 0) + (1 if clock >= 0 else 0) + 1
    i_u = na - 1
    i_tau = 2 * nz if lag else i_u
    j_act = rotor if drive else 0

    M = np.zeros((nz, nz))
    M[:N + 1, :N + 1] = m.ML
    K = np.zeros((nz, nz))
    K[:N + 1, :N + 1] = m.KL
    D = np.zeros((nz, nz))
    if truth.damping_ratio > 0.0:
        ML = m.ML
        ML[0, 0] += J_m     # ζ refers to the released arm: the rotor turns with the hub
        D[:N + 1, :N + 1] = modal_damping_matrix(ML, m.KL, truth.damping_ratio, rig.arm.damping_law)
    if drive:
        M[rotor, rotor] = J_m
    if truth.viscous > 0.0:
        add_viscous(D, j_act, truth.viscous)
    k_contact = truth.compliance if truth.compliance > 0.0 else J_m * (2 * math.pi * CONTACT_HZ) ** 2
    if truth.compliance > 0.0 and truth.backlash == 0.0:
        add_spring(K, 0, rotor, truth.compliance)
    Minv = np.linalg.inv(M)

    A = np.zeros((na, na))
    A[:nz, nz:2 * nz] = np.eye(nz)
    A[nz:2 * nz, :nz] = -Minv @ K
    A[nz:2 * nz, nz:2 * nz] = -Minv @ D
    A[nz:2 * nz, i_tau] = Minv[:, j_act]
    if lag:
        lag_rows(A, i_tau, i_u, T_lag)
        A[i_tau, nz + j_act] = -b_emf / T_lag

    nsub = _substeps(truth, max(J_m, 1e-12), h, k_contact)
    # the linear part is exact at any step, but the remainder is sampled through
    # e^{Ah/2}: keep the fastest linear mode below ωh = 2 per sub-step
    w_max = float(np.sqrt(max(np.max(np.abs(np.linalg.eigvals(Minv @ K))), 0.0)))
    nsub = max(nsub, math.ceil(w_max * h / 2.0))
    hs = h / nsub
    E_half = expm(A * hs / 2)
    E_full = E_half @ E_half
    u_lim = rig.motor.peak_torque if truth.torque_limit is None else min(truth.torque_limit, rig.motor.peak_torque)
    n_g = m.C_eps.shape[0]
    offsets = np.zeros(n_g)
    if truth.gauge_offsets:
        offsets[:] = truth.gauge_offsets
    g_sin = GRAVITY * math.sin(truth.tilt_angle)
    c_b = 2.0 * CONTACT_DAMPING * math.sqrt(k_contact * J_m) if drive else 0.0
    uop, ua, ub, uval, uroot, utgt = pack_terms(truth.user_terms, clock)
    has_nl = (truth.nonlinear or g_sin != 0.0 or truth.backlash > 0.0 or bool(np.any(utgt == T_HUB))
              or clock >= 0)
    ip = np.array([nz, N, i_tau, i_u, j_act, j_act, rotor, nsub, int(truth.nonlinear), int(has_nl), j_act, clock],
                  dtype=np.int64)
    fp = np.array([hs, u_lim, truth.coulomb, g_sin, truth.tilt_azimuth, m.m1, 0.5 * truth.backlash,
                   k_contact, c_b, inertia_margin(m)], dtype=np.float64)
    P = KernelParams(E_half, E_full, Minv, K, D, np.ascontiguousarray(m.NG), m.w.copy(),
                     np.ascontiguousarray(m.C_eps), offsets, ip, fp, uop, ua, ub, uval, uroot, utgt)
    return ArmPlant(rig=rig, truth=truth, model=m, params=P, h=h, n_aug=na, rotor=rotor, clock=clock)
