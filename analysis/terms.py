"""The form of the missing term (spec §3.1 ``unexplained.terms``).

When the model with the verdict does not predict the record within its noise,
a dictionary of candidate terms (below) is searched:

1. *Sensitivities.* Each term c·f(x), entering where it may (``enters``), is
   added to the model with the verdict at a probe value c₀ and the record is
   re-run through the Kalman filter and k-step predictor: the column
   J_f = (r(c₀) − r₀)/c₀ is how the normalised prediction residual r moves with
   c. This is the residual of the Kalman-filtered model linearised in each
   coefficient, exact for terms that are small (``discover.screen`` does the
   same for library effects).
2. *Sparse regression.* The verdict's own smooth parameters get columns too
   and are projected out (a library effect that stood in for the missing term,
   viscous friction for air drag, must be free to give way). Then sequentially
   thresholded ridge least squares (the algorithm of pysindy's ``STLSQ``; our own
   implementation — pysindy is not installed) on r₀ ≈ −J ξ with unit-norm
   columns: coefficients whose contribution is below ``THRESHOLD`` of ‖r₀‖ are
   zeroed and the rest refitted, until the support stops changing.
3. *Confirmation.* Up to ``MAX_CONFIRM`` terms — the support, strongest alone
   first, and the two strongest single forms — are each fitted as a
   one-parameter user effect by the library's fitting (``discover.refine`` on
   the re-simulated record), then jointly with the verdict's effects
   (``discover._joint_refit``), and kept only if the model with them passes the
   library's significance rule against the model with the verdict
   (``discover.significant``, both halves of the record) and the term is not
   negligible. ``replaces`` names verdict effects that collapse once it is in.

The dictionary holds no library effect: viscous (θ̇) and Coulomb (sign θ̇)
friction, a tilted base (sin θ, cos θ of the first harmonic) and strain offsets
are effects of the library and are left to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis import discover
from analysis.usersig import user_signature
from plant.effects import register_user
from plant.effects.user import evaluate, term_effect

THRESHOLD = 0.15       # STLSQ: a term must carry this fraction of ‖r₀‖
MAX_CONFIRM = 3        # surviving terms re-fitted one by one
RIDGE = 0.05           # STLSQ ridge on unit-norm columns
GIVES_WAY = 0.2        # a verdict effect below this fraction of its value once the term is in: replaced
COGGING_K = (2, 3, 4, 6, 8, 12, 16, 18, 24, 36)  # periods per revolution: pole-pair and slot counts


@dataclass(frozen=True)
class Candidate:
    key: str          # id-safe name
    expression: str   # grammar of §3.2, without the coefficient
    enters: str
    words: str        # the physics that would produce this form
    kind: str         # "torque" (scaled to the record's torque), "gain" (dimensionless)
    sign: float = 1.0  # sign of the probe: −1 for forms that are dissipative or restoring with c < 0


def dictionary(rig) -> list[Candidate]:
    """The candidate terms for a flexible-arm rig (spec §3.1: functions of the hub state, the command, sensors)."""
    out = [
        Candidate("drag", "theta_dot*abs(theta_dot)", "hub_torque",
                  "quadratic in rate: aerodynamic drag on the beam", "torque", -1.0),
        Candidate("cubic_rate", "theta_dot**3", "hub_torque",
                  "cubic in rate: a damper or drag stiffening with speed", "torque", -1.0),
        Candidate("spring", "theta", "hub_torque",
                  "linear in angle: a spring to the base (a cable harness, a return spring)", "torque", -1.0),
        Candidate("cubic_spring", "theta**3", "hub_torque",
                  "cubic in angle: a hardening spring (a cable pulled taut)", "torque", -1.0),
        Candidate("stribeck", "sign(theta_dot)*exp(-abs(theta_dot)/0.1)", "hub_torque",
                  "friction that falls off with speed (Stribeck): stiction above the Coulomb level", "torque", -1.0),
        Candidate("torque_gain", "torque", "delivered_torque",
                  "proportional to the command: a torque constant (or amplifier gain) off its datasheet value",
                  "gain"),
    ]
    for k in COGGING_K:
        for fn in ("sin", "cos"):
            out.append(Candidate(f"cog_{fn}{k}", f"{fn}({k}*theta)", "hub_torque",
                                 f"periodic in angle, {k} per revolution: cogging (detent) torque of the motor's "
                                 "poles and slots, or a rotating part's imbalance", "torque"))
    out.append(Candidate("theta_gain", "theta", "theta", "a gain error of the angle sensor (encoder scaling)",
                         "gain"))
    out.append(Candidate("rate_gain", "theta_dot", "theta_dot",
                         "a gain error of the tachometer (its constant off)", "gain"))
    for k in range(len(rig.gauges.positions)):
        out.append(Candidate(f"eps{k + 1}_gain", f"eps{k + 1}", f"eps{k + 1}",
                             f"a gain error of strain gauge {k + 1} (gauge factor or bridge amplifier)", "gain"))
    return out


def _probe(c: Candidate, data, family) -> tuple[float, float]:
    """(probe coefficient, bound): a term clearly visible in this record, and a wide physical range."""
    if c.kind == "gain":
        return 0.05 * c.sign, 1.0
    env = {"theta": data.Y[:, 0], "theta_dot": data.Y[:, 1], "torque": data.U[:, 0]}
    from plant.effects.user import parse_expression
    f = np.asarray(evaluate(parse_expression(c.expression), env), float)
    rms = float(np.sqrt(np.mean(f[np.isfinite(f)] ** 2))) if np.any(np.isfinite(f)) else 0.0
    tau = max(float(np.std(data.U[:, 0])), 0.01 * family.rig.motor.peak_torque)
    p = 0.05 * tau / max(rms, 1e-12)
    return c.sign * p, 200.0 * p


def stlsq(J: np.ndarray, r: np.ndarray, threshold: float = THRESHOLD, max_iter: int = 10,
          alpha: float = 0.0) -> np.ndarray:
    """Sequentially thresholded (ridge) least squares for r ≈ J ξ (columns of J any scale); returns ξ.

    A coefficient is dropped when its column's contribution ‖J_j ξ_j‖ is below
    ``threshold``·‖r‖; the others are refitted by least squares (with a ridge
    ``alpha`` on the unit-norm columns, as pysindy's STLSQ: nearly collinear forms —
    θ and sin 2θ over a small swing — must not buy a fit with huge cancelling
    coefficients), until the support is stable.
    """
    norms = np.linalg.norm(J, axis=0)
    ok = norms > 0
    Jn = np.where(ok, J / np.where(ok, norms, 1.0), 0.0)
    rn = float(np.linalg.norm(r))
    keep = ok.copy()
    xi = np.zeros(J.shape[1])
    for _ in range(max_iter):
        xi[:] = 0.0
        if not keep.any():
            break
        A = Jn[:, keep]
        if alpha > 0.0:
            sol = np.linalg.solve(A.T @ A + alpha * np.eye(A.shape[1]), A.T @ r)
        else:
            sol, *_ = np.linalg.lstsq(A, r, rcond=None)
        xi[keep] = sol
        new = keep & (np.abs(xi) >= threshold * rn)
        if np.array_equal(new, keep):
            break
        keep = new
    xi[~keep] = 0.0
    return np.where(ok, xi / np.where(ok, norms, 1.0), 0.0)


def search(family, engine, verdict, cur_ev, baseline_ev, noise_floor, windows_fn=None) -> list[dict]:
    """Candidate terms the data supports, best first (spec §3.1 ``terms``); see the module docstring.

    ``verdict``: the library's fits (``discover.Fit``) of the model ``cur_ev``. Each term's
    ``replaces`` lists the verdict's effects that collapse (below ``GIVES_WAY`` of their value)
    once the term is fitted with them: the library effect stood in for the term.
    """
    base_effects = [f.effect for f in verdict]
    data = family.data
    cands = dictionary(family.rig)
    ues = []
    for c in cands:
        p, bound = _probe(c, data, family)
        ues.append(term_effect(f"term_{c.key}", c.expression, c.enters, c.words, p, bound))
    register_user(ues)
    sigs = [user_signature(u) for u in ues]
    ctx = discover.make_context(family, cur_ev, windows_fn)
    r0 = cur_ev.residual

    def column(i):
        u = ues[i]
        c0 = u.params["c"]
        ev = engine.evaluate([*base_effects, discover.Effect(u.id, {"c": c0})])
        if not np.isfinite(ev.cost) or ev.cost > 1e6 * max(cur_ev.cost, 1e-12):
            return np.zeros_like(r0)  # the probe made the model blow up: no linear information
        return (ev.residual - r0) / c0

    cols = engine.map(column, range(len(ues)))
    J = np.column_stack(cols)
    J[:, ~np.all(np.isfinite(J), axis=0)] = 0.0
    # the verdict's own (smooth) parameters are free too: a library effect that stood in for the missing
    # term (viscous friction for drag) must be able to give way, or the term's column looks useless
    L = _library_columns(engine, verdict, ctx, r0)
    if L.shape[1]:
        Q, _ = np.linalg.qr(L)
        r_p = r0 - Q @ (Q.T @ r0)
        J_p = J - Q @ (Q.T @ J)
    else:
        r_p, J_p = r0, J
    xi = stlsq(J_p, -r_p, alpha=RIDGE)
    nrm = np.maximum(np.linalg.norm(J_p, axis=0), 1e-300)
    alone = (J_p.T @ r_p) ** 2 / (nrm**2 * max(float(r_p @ r_p), 1e-300))  # partial R² of each term alone
    # the sparse fit's support, strongest alone first, and the strongest single forms beside it (a form
    # the verdict's columns nearly mimic may lose its place in the support to a cousin that mixes with them)
    support = sorted((i for i in range(len(ues)) if xi[i] != 0.0), key=lambda i: -alone[i])
    top = [int(i) for i in np.argsort(-alone)[:2]]
    order = list(dict.fromkeys(support[:2] + top + support[2:]))[:MAX_CONFIRM]
    search.last = {"keys": [c.key for c in cands], "xi": xi, "alone": alone, "order": order}

    def confirm(i):
        sig = sigs[i]
        c1 = float(-(J_p[:, i] @ r_p) / nrm[i] ** 2)  # the term's coefficient alone (beside the verdict)
        lo, hi = sig.bounds(ctx)
        f0 = discover.finalize(discover.Fit(sig, np.clip([c1], lo, hi), np.inf, np.zeros(2), None), ctx)
        ev0 = engine.evaluate([*base_effects, f0.effect])
        start = discover.finalize(discover.Fit(sig, f0.vector, ev0.cost, ev0.cost_halves, ev0), ctx)
        fit = discover.finalize(discover.refine(engine, base_effects, start, ctx, r0), ctx)
        joint = [fit]
        if verdict and all(f.sig.smooth for f in verdict):
            joint = discover._joint_refit(engine, [*verdict, fit], ctx)
            jev = engine.evaluate([g.effect for g in joint])
            if jev.cost < fit.cost:
                fit = joint[-1]
                fit.cost, fit.halves, fit.evaluation = jev.cost, jev.cost_halves, jev
            else:
                joint = [*verdict, fit]
        return i, fit, joint

    out = []
    for i, fit, joint in engine.map(confirm, order):
        ok = discover.significant(cur_ev, fit.evaluation, noise_floor) and not discover.negligible(fit, ctx)
        if not ok:
            continue
        c = cands[i]
        sd = None if fit.vector_sigma is None else float(fit.vector_sigma[0])
        gives_way = []
        for old, new in zip(verdict, joint[:-1]):
            if old.sig.smooth and np.linalg.norm(new.vector) < GIVES_WAY * np.linalg.norm(old.vector):
                gives_way.append(old.sig.id)
        out.append({"expression": c.expression, "enters": c.enters, "coefficient": float(fit.vector[0]),
                    "uncertainty": sd, "error_reduction": round(discover.error_reduction(cur_ev.cost, fit.cost), 4),
                    "error_reduction_of_baseline": round(discover.error_reduction(baseline_ev.cost, fit.cost), 4),
                    "physics": c.words, "regression_coefficient": float(xi[i]),
                    "replaces": gives_way,
                    "effect_file": _effect_text(c, float(fit.vector[0]), ues[i].bounds["c"])})
    out.sort(key=lambda d: -d["error_reduction"])
    return out


def _library_columns(engine, verdict, ctx, r0) -> np.ndarray:
    """Sensitivity columns of the verdict's smooth parameters at their fitted values."""
    cols = []
    effects = [f.effect for f in verdict]
    for k, f in enumerate(verdict):
        if not f.sig.smooth:
            continue
        lo, hi = f.sig.bounds(ctx)
        probe = np.abs(f.sig.probe(ctx))
        for j in range(f.vector.size):
            h = max(0.05 * abs(f.vector[j]), 0.05 * probe[j], 1e-12)
            w = f.vector.copy()
            w[j] = w[j] + h if w[j] + h <= hi[j] else w[j] - h
            e = discover.Effect(f.sig.id, f.sig.to_params(w, ctx))
            ev = engine.evaluate([*effects[:k], e, *effects[k + 1:]])
            cols.append((ev.residual - r0) / (w[j] - f.vector[j]))
    return np.column_stack(cols) if cols else np.zeros((r0.size, 0))


def _effect_text(c: Candidate, value: float, bounds) -> str:
    """The term as a user effect file (spec §3.2) the user can load, edit and fit."""
    lo, hi = bounds
    return (f"[effect.{c.key}]\nphysics = \"{c.words}\"\nenters = \"{c.enters}\"\n"
            f"expression = \"c * ({c.expression})\"\nparams = {{ c = {value:.6g} }}\n"
            f"bounds = {{ c = [{lo:.6g}, {hi:.6g}] }}\n")
