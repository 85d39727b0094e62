"""An independent, finer simulator of the flexible arm for testing the analysis.

Deliberately NOT the plant code: a Hermite-cubic finite-element beam (default
24 elements, so every mode up to ~200 Hz is right) on a hub, linear dynamics
in the rotating frame, the tip body as a point mass with rotary inertia,
integrated exactly per sample (ZOH) with ``expm``. Its effects use laws of
its own: Coulomb friction as a smooth tanh with a stiction velocity (not the
plant's time-stepping), viscous friction, a sensor delay by whole samples plus
linear interpolation, gauge offsets, and noise with a configurable level and
colour. The analysis never sees this code: it only gets the CSV-like record.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from plant.measurement import Record


class FEArm:
    def __init__(self, rig, n_el: int = 24, damping_ratio: float = 0.0):
        L, rho_a, ei = rig.arm.length, rig.arm.rho_a, rig.arm.ei
        self.rig, self.L, self.n_el = rig, L, n_el
        h = L / n_el
        ke = ei / h**3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                   [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
        me = rho_a * h / 420 * np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                         [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
        nd = 2 * (n_el + 1)
        Kb, Mb = np.zeros((nd, nd)), np.zeros((nd, nd))
        # coupling ∫ρA x N(x) dx per element (Hermite shape functions, by 6-point Gauss)
        g, wg = np.polynomial.legendre.leggauss(6)
        hb = np.zeros(nd)
        for e in range(n_el):
            s = slice(2 * e, 2 * e + 4)
            Kb[s, s] += ke
            Mb[s, s] += me
            xi = 0.5 * (g + 1)
            N = np.array([1 - 3 * xi**2 + 2 * xi**3, h * (xi - 2 * xi**2 + xi**3),
                          3 * xi**2 - 2 * xi**3, h * (-xi**2 + xi**3)])
            x = (e + xi) * h
            hb[s] += rho_a * (N * x) @ (0.5 * wg * h)
        M_tip, J_tip = rig.tip.mass, rig.tip.inertia
        Mb[-2, -2] += M_tip
        Mb[-1, -1] += J_tip
        hb[-2] += M_tip * L
        hb[-1] += J_tip
        keep = np.arange(2, nd)  # clamped in the rotating frame
        Mb, Kb, hb = Mb[np.ix_(keep, keep)], Kb[np.ix_(keep, keep)], hb[keep]
        J_T = rig.hub.inertia + rho_a * L**3 / 3 + M_tip * L**2 + J_tip
        n = 1 + len(keep)
        M = np.zeros((n, n))
        M[0, 0], M[0, 1:], M[1:, 0], M[1:, 1:] = J_T, hb, hb, Mb
        K = np.zeros((n, n))
        K[1:, 1:] = Kb
        D = np.zeros((n, n))
        if damping_ratio > 0:
            # classical damping with ratio ζ on every mode of the released FE arm (hub free), none on the
            # rigid rotation: the definition of the simulator's modal_damping, on this discretisation
            from scipy.linalg import eigh
            lam, V = eigh(K, M)
            w = np.sqrt(np.maximum(lam, 0))
            w[0] = 0.0
            MV = M @ V
            D = MV @ np.diag(2 * damping_ratio * w) @ MV.T
            D[0, :] = D[:, 0] = 0.0
        self.n, self.M, self.K, self.D = n, M, K, D
        Minv = np.linalg.inv(M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -Minv @ K
        A[n:, n:] = -Minv @ D
        B = np.zeros(2 * n)
        B[n:] = Minv[:, 0]
        self.A, self.B, self.Minv = A, B, Minv
        # strain at the gauges: (t/2) w''(x_k) from the element holding x_k
        C = np.zeros((len(rig.gauges.positions), 2 * n))
        for k, xk in enumerate(rig.gauges.positions):
            e = min(int(xk / h), n_el - 1)
            xi = xk / h - e
            d2 = np.array([(-6 + 12 * xi) / h**2, (-4 + 6 * xi) / h, (6 - 12 * xi) / h**2, (-2 + 6 * xi) / h])
            for a in range(4):
                dof = 2 * e + a  # in the full nodal numbering
                if dof >= 2:
                    C[k, 1 + dof - 2] = 0.5 * rig.arm.thickness * d2[a]
        self.C_eps = C

    def frequencies_hz(self) -> np.ndarray:
        lam = np.linalg.eigvals(-self.A)
        w = np.sort(np.abs(lam.imag))
        return np.unique(np.round(w[w > 1e-6], 8))[:5] / (2 * np.pi)

    def simulate(self, controller, duration: float, *, coulomb: float = 0.0, v_stiction: float = 0.02,
                 viscous: float = 0.0, delay: float = 0.0, offsets=None, noise_scale: float = 1.0,
                 colored: bool = False, seed: int = 0, substeps: int = 4) -> Record:
        """Run closed loop with ``controller(k, t, y) -> torque`` (y = [θ, θ̇, ε…] measured)."""
        rig = self.rig
        hs = rig.sampling.period / substeps
        nA = 2 * self.n
        aug = np.zeros((nA + 1, nA + 1))
        aug[:nA, :nA], aug[:nA, nA] = self.A, self.B
        E = expm(aug * hs)
        Ad, Bd = E[:nA, :nA], E[:nA, nA]
        n_s = int(round(duration * rig.sampling.rate))
        rng = np.random.default_rng(seed)
        ng = self.C_eps.shape[0]
        x = np.zeros(nA)
        ytrue = np.zeros((n_s, 2 + ng))
        ymeas = np.zeros((n_s, 2 + ng))
        U = np.zeros(n_s)
        noise = rng.standard_normal((n_s, 2 + ng))
        if colored:  # first-order low-pass noise of the same variance
            a = 0.7
            for k in range(1, n_s):
                noise[k] = a * noise[k - 1] + np.sqrt(1 - a * a) * noise[k]
        off = np.zeros(ng) if offsets is None else np.asarray(offsets, float)
        dsamp = delay * rig.sampling.rate
        step = rig.sensors.encoder_step
        for k in range(n_s):
            ytrue[k, 0], ytrue[k, 1] = x[0], x[self.n]
            ytrue[k, 2:] = self.C_eps @ x + off
            if dsamp > 0:
                back = min(dsamp, k)
                i0 = int(np.floor(back))
                fr = back - i0
                a_ = ytrue[k - i0]
                b_ = ytrue[k - i0 - 1] if k - i0 - 1 >= 0 else a_
                yd = (1 - fr) * a_ + fr * b_
            else:
                yd = ytrue[k]
            y = yd.copy()
            y[0] = np.round(y[0] / step) * step
            y[1] += noise_scale * rig.sensors.tach_noise * noise[k, 1]
            y[2:] += noise_scale * rig.sensors.strain_noise * noise[k, 2:]
            ymeas[k] = y
            u = float(np.clip(controller(k, k * rig.sampling.period, y), -rig.motor.peak_torque, rig.motor.peak_torque))
            U[k] = u
            for _ in range(substeps):
                tq = u
                if coulomb > 0 or viscous > 0:
                    om = x[self.n]
                    tq = u - coulomb * np.tanh(om / v_stiction) - viscous * om
                x = Ad @ x + Bd * tq
        cols = {"torque": U, "theta": ymeas[:, 0], "theta_dot": ymeas[:, 1]}
        for j in range(ng):
            cols[f"eps{j + 1}"] = ymeas[:, 2 + j]
        t = np.arange(n_s) * rig.sampling.period
        return Record(t, cols, {"source": f"FE arm, {self.n_el} elements"})
