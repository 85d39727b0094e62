"""The three experiments, each turned into plot-ready JSON, observations and suggested effects.

Every runner takes the rig and the record and returns ``(section, observations,
effects, warnings)``: ``section`` the method's JSON (see docs/identify.md),
``observations`` the identified quantities the rig file's model predicts
(``corrections.Observation``), ``effects`` physics the rig file has no key for
in the analysis engine's effect form.
"""

from __future__ import annotations

import math

import numpy as np

from analysis.identify import corrections as corr
from analysis.identify.common import IdentifyError, db, plot_indices, require_columns
from analysis.identify.frf import (MIN_COHERENCE, Spectra, excited_part, fit_theta_dot, model_response,
                                   motor_interpretation, welch)
from analysis.identify.ramp import PARAMS, UNITS, ramp_fit
from analysis.identify.shapes import match_modes, model_modes, shapes
from analysis.identify.spectral import free_spectrum, prepared_segment
from plant.flexarm.model import arm_model
from plant.measurement import Record
from plant.motor import motor_params
from plant.rig import FlexArmRig

HUB_SNR = 10.0  # θ̇ rings this far (amplitude ratio) above its noise: the hub turns in the modes
# A braked hub's θ̇ is noise alone: the fitted ring's amplitude over its sd is then Rayleigh-distributed
# (P(> 5) = exp(-5²/2) ≈ 4e-6), so a ring of 5× its noise is a hub that turns, however weakly a free hub
# would ring (a heavy hub: 8.5× measured where a free hub would ring 9.6× is a free hub, not "cannot tell")
HUB_SNR_MOVING = 5.0


# --------------------------------------------------------------------------- free vibration
def _hub_state(rec: Record, spec, hub: str, rig: FlexArmRig) -> tuple[str, str]:
    if hub != "auto":
        return hub, "as requested"
    best = max(spec.modes, key=lambda md: md.best().snr_db)
    if "theta_dot" in rec:
        y = prepared_segment(rec["theta_dot"][:, None], spec.segment)[: best.fit.length, 0]
        k = np.arange(len(y))
        e = np.exp((-best.fit.sigma + 2j * math.pi * best.fit.f_damped) * spec.h * k)
        X = np.column_stack([e.real, e.imag])
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        res = y - X @ coef
        sd = math.sqrt(float(res @ res) / max(1, len(y) - 2) * np.trace(np.linalg.inv(X.T @ X)) / 2)
        snr = float(np.hypot(*coef)) / max(sd, 1e-300)
        if snr >= HUB_SNR:
            return "free", f"the hub rate rings with the strongest mode ({snr:.0f}× its noise)"
        if snr >= HUB_SNR_MOVING:
            return "free", (f"the hub rate rings with the strongest mode ({snr:.1f}× its noise; "
                            "a braked hub would show noise alone)")
        # Would a free hub ring visibly at all? A heavy hub turns little in the hub-free modes: from the
        # exact hub-free mode nearest the peak, the hub rate a free hub would show beside the measured strain.
        ch = best.best().channel
        ys = prepared_segment(rec[ch][:, None], spec.segment)[: best.fit.length, 0]
        cs, *_ = np.linalg.lstsq(X, ys, rcond=None)
        mf = arm_model(rig, modes=max(2, len(spec.modes)), boundary="pinned-free")
        f_mf, V = model_modes(mf, "free")
        k = int(np.argmin(np.abs(np.log(f_mf / best.fit.f_n))))
        gauge = mf.C_eps[list(spec.names).index(ch)] @ V[1:, k]
        ratio = 2 * math.pi * f_mf[k] * abs(V[0, k]) / max(abs(gauge), 1e-300)
        expected = ratio * float(np.hypot(*cs)) / max(sd, 1e-300)
        if expected >= HUB_SNR:
            return "locked", (f"the hub rate does not ring with the strongest mode ({snr:.1f}× its noise; "
                              f"a free hub would ring {expected:.0f}×)")
        why = (f"the hub rate cannot tell (it rings {snr:.1f}× its noise, a free hub would ring only "
               f"{expected:.1f}×): the exact frequency set nearest the peaks")
    else:
        why = "no theta_dot column: the exact frequency set nearest the peaks"
    f = np.array([md.fit.f_n for md in spec.modes])
    d = {h_: np.nanmin(np.abs(np.log(f[:, None] / corr.exact_frequencies(rig, len(f) + 1, h_)[None, :])),
                       axis=1).sum() for h_ in ("free", "locked")}
    h_ = min(d, key=d.get)
    return h_, why


def run_free(rig: FlexArmRig, rec: Record, hub: str = "auto", max_modes: int = 6):
    require_columns(rec, ["eps1"], "a free-vibration analysis (strain channels eps1, eps2, …)")
    names = tuple(rec.strain_columns())
    spec = free_spectrum(rec.t, rec.matrix(names), names, rec["torque"] if "torque" in rec else None,
                         max_modes=max_modes)
    m = arm_model(rig)
    hub, hub_reason = _hub_state(rec, spec, hub, rig)
    f_model, _ = model_modes(m, hub)
    f_meas = np.array([md.fit.f_n for md in spec.modes])
    # measured modes are matched to, and judged against, the continuum's exact frequencies (converged in the
    # number of modes); the nominal model's value stands beside them with its own error
    f_exact = corr.exact_frequencies(rig, max(m.n_modes, len(f_meas)) + 1, hub)
    idx = match_modes(f_meas, f_exact)
    warnings = []
    modes, obs = [], []
    kind = "f_free" if hub == "free" else "f_locked"
    for k, (md, j) in enumerate(zip(spec.modes, idx)):
        b = md.best()
        fn = md.fit.f_n
        per = [{"channel": c.channel, "f_peak_hz": c.f_peak, "snr_db": c.snr_db,
                "zeta_half_power": c.sigma_hp / (2 * math.pi * fn),
                "zeta_log_decrement": c.decrement["sigma"] / (2 * math.pi * fn),
                "zeta_log_decrement_ci95": c.decrement["sigma_ci"] / (2 * math.pi * fn),
                "log_decrement": c.decrement["delta"], "f_damped_decay_hz": c.decrement["f_damped"],
                "extrema": c.decrement["n"]} for c in md.channels]
        modes.append({
            "index": k + 1, "model_mode": None if j is None else j + 1,
            "f_hz": fn, "f_sd_hz": md.fit.f_damped_sd, "f_damped_hz": md.fit.f_damped,
            "zeta": md.fit.zeta, "zeta_sd": md.fit.zeta_sd,
            "f_peak_hz": b.f_peak, "zeta_half_power": b.sigma_hp / (2 * math.pi * fn),
            "zeta_log_decrement": b.decrement["sigma"] / (2 * math.pi * fn),
            "zeta_log_decrement_ci95": b.decrement["sigma_ci"] / (2 * math.pi * fn),
            "log_decrement": b.decrement["delta"], "channel": b.channel, "snr_db": b.snr_db,
            "fit_seconds": md.fit.length * spec.h, "fit_rms_ratio": md.fit.rms_ratio,
            "model_f_hz": None if j is None or j >= len(f_model) else float(f_model[j]),
            "exact_f_hz": None if j is None else float(f_exact[j]),
            "model_error_percent": (None if j is None or j >= len(f_model)
                                    else 100.0 * (f_model[j] / f_exact[j] - 1.0)),
            "error_percent": None if j is None else 100.0 * (fn / f_exact[j] - 1.0),
            "channels": per,
            "decay": {"channel": b.channel, "t_s": b.decrement["t"], "amplitude": b.decrement["amplitude"],
                      "fit": b.decrement["line"]},
        })
        if j is not None:
            obs.append(corr.Observation(kind, fn, md.fit.f_damped_sd, j + 1, "free vibration"))
        if b.decrement["n"] and b.decrement["filter_decay"] < 5 * md.fit.sigma:
            warnings.append(f"mode {k + 1}: damped too heavily for a clean logarithmic decrement "
                            f"(its band-pass rings down at {b.decrement['filter_decay']:.3g}/s, the mode at "
                            f"{md.fit.sigma:.3g}/s); use the fitted ζ")
    if hub == "locked" and "torque" in rec:
        seg_tq = rec["torque"][spec.segment.start:spec.segment.stop]
        if np.ptp(seg_tq) > 1e-3 * rig.motor.peak_torque:
            warnings.append(f"the hub was held by the torque itself (it moved by {np.ptp(seg_tq):.3g} N m during the "
                            "vibration): a controller's hold is a spring, not a lock, so the frequencies lie between "
                            "the hub-locked and hub-free ones; compare with the locked model only for a stiff hold")
    if "theta_dot" in rec and hub == "free":
        seg = rec["theta_dot"][spec.segment.start:spec.segment.stop]
        rate = float(np.sqrt(np.mean(seg**2)))
        if rate > 1.0:
            warnings.append(f"the hub turned at {rate:.2g} rad/s rms during the free vibration: centrifugal "
                            "stiffening shifts the frequencies (physics-notes §1); use a smaller move")
    eff = corr.damping_effect(m, hub, [mo["model_mode"] for mo in modes], [mo["zeta"] for mo in modes],
                              rig.arm.damping_law)
    keep = plot_indices(spec.f, spec.peaks)
    keep = keep[(spec.f[keep] > 0) & (spec.f[keep] <= 0.5 / spec.h)]
    norm = 2.0 / spec.window_sum
    nb = spec.noise_var * float(np.sum(np.exp(-2 * spec.window_decay * np.arange(spec.segment.stop - spec.segment.start)
                                              * spec.h)))
    section = {
        "segment": {"t_start": spec.segment.t_start, "t_end": spec.segment.t_end,
                    "samples": spec.segment.stop - spec.segment.start, "reason": spec.segment.reason},
        "hub": hub, "hub_reason": hub_reason,
        "resolution_hz": spec.resolution_hz, "bin_hz": spec.bin_hz,
        "window": {"type": "exponential", "decay_per_s": spec.window_decay,
                   "note": "x(t)·e^(−decay·t); the fitted ζ and the half-power ζ have the window's decay removed"},
        "spectrum": {"f_hz": spec.f[keep], "unit": "strain amplitude, dB re 1",
                     "channels": {c: db(norm * spec.X[keep, j]) for j, c in enumerate(spec.names)},
                     "noise_floor_db": {c: float(db(norm * math.sqrt(nb[j]))) for j, c in enumerate(spec.names)},
                     "peaks_hz": [md.fit.f_n for md in spec.modes]},
        "modes": modes,
        "model": {"hub": hub, "f_hz": f_model, "exact_hz": f_exact[:len(f_model)],
                  "error_percent": 100.0 * (f_model / f_exact[:len(f_model)] - 1.0),
                  "modes": rig.model.modes, "boundary": rig.model.boundary},
        # the shapes against the exact eigenfunctions of the hub state (hub free: the pinned-free set, hub
        # locked: the clamped-free set), as many as were measured: a Ritz shape of the other set is not a reference
        "shapes": shapes(spec, arm_model(rig, modes=max(m.n_modes, len(f_meas)),
                                         boundary="pinned-free" if hub == "free" else "clamped-free"), hub, rig),
    }
    return section, obs, ([eff] if eff else []), warnings


# --------------------------------------------------------------------------- sweep
def _n_seg(n: int, parts: int) -> int:
    return int(min(2 ** 15, max(256, 2 ** int(round(math.log2(max(n / parts, 256)))))))


def _frf_json(sp: Spectra, names: list[str], model: np.ndarray, fit_resp: np.ndarray | None) -> dict:
    keep = plot_indices(sp.f)
    keep = keep[sp.f[keep] > 0]
    H, g = sp.H, sp.coherence
    out = {"f_hz": sp.f[keep], "resolution_hz": sp.resolution_hz, "averages": sp.n_avg, "segment_samples": sp.n_seg,
           "channels": {}}
    for j, c in enumerate(names):
        if c == "theta_rate":  # the model's θ through the same difference (θ_k − θ_{k−1})/h
            mod = model[keep, 0] * (1 - np.exp(-2j * math.pi * sp.f[keep] * sp.h)) / sp.h
        else:
            mod = model[keep, 1 if c == "theta_dot" else 2 + int(c[3:]) - 1]
        ch = {"magnitude_db": db(H[keep, j]), "phase_deg": np.degrees(np.angle(H[keep, j])),
              "coherence": g[keep, j], "model_magnitude_db": db(mod), "model_phase_deg": np.degrees(np.angle(mod)),
              "unit": "rad/s per N m" if c in ("theta_dot", "theta_rate") else "strain per N m"}
        if c == "theta_dot" and fit_resp is not None:
            ch["fit_magnitude_db"] = db(fit_resp[keep])
            ch["fit_phase_deg"] = np.degrees(np.angle(fit_resp[keep]))
        out["channels"][c] = ch
    return out


def _derived(fit, fn) -> tuple[float, float]:
    """A derived quantity and its sd by the delta method (numeric gradient, diagonal covariance)."""
    p = fit.params
    v = fn(p)
    g = np.zeros(len(p))
    for i in range(len(p)):
        dp = np.zeros(len(p))
        dp[i] = 1e-6 * max(1.0, abs(p[i]))
        g[i] = (fn(p + dp) - v) / dp[i]
    return float(v), float(math.sqrt(np.sum((g * fit.params_sd) ** 2)))


def run_sweep(rig: FlexArmRig, rec: Record, structure: str = "auto"):
    require_columns(rec, ["torque", "theta_dot"], "a frequency response (torque in, theta_dot out)")
    h = rec.period
    start, stop = excited_part(rec["torque"], 512)
    names = ["theta_dot"] + rec.strain_columns()
    start = max(start, 1)
    u = rec["torque"][start:stop]
    Y = rec.matrix(names)[start:stop]
    if "theta" in rec:
        # the encoder's rate (θ_k − θ_{k−1})/h: stationary, and far quieter than the tachometer at low frequency
        Y = np.column_stack([Y, np.diff(rec["theta"][start - 1:stop]) / h])
        names = names + ["theta_rate"]
    n = stop - start
    short = welch(u, Y, h, _n_seg(n, 20))    # many averages: the broad poles of a motor
    long_ = welch(u, Y, h, _n_seg(n, 4))     # fine lines: the sharp modes of an arm
    m = arm_model(rig)
    rule = ""
    if structure == "auto":
        # The phase tells an integrating free hub (±90°) from a motor's finite DC gain (0°/180°) only
        # below an arm's first zero (its first hub-locked frequency, where the phase flips by 180°).
        # The short segments' lines may all lie above it on a short record: look there in the fine
        # lines first (below 0.8 of the rig file's first hub-locked frequency), else at the lowest
        # coherent lines of the averaged spectrum.
        sp_rule, ok = short, np.flatnonzero((short.coherence[:, 0] >= MIN_COHERENCE)
                                            & (short.f > 2 * short.resolution_hz))
        if m.n_modes:
            f_zero = float(corr.exact_frequencies(rig, 1, "locked")[0])
            fine = np.flatnonzero((long_.coherence[:, 0] >= MIN_COHERENCE) & (long_.f > 1.5 * long_.resolution_hz)
                                  & (long_.f < 0.8 * f_zero))
            if fine.size >= 2:
                sp_rule, ok = long_, fine
        if ok.size < 2:
            raise IdentifyError("theta_dot", f"{ok.size} coherent frequencies", "the sweep excited nothing coherent")
        Hr = sp_rule.H[ok[:3], 0]
        ph = float(np.degrees(np.angle(np.mean(Hr / np.abs(Hr)))))
        structure = "motor" if abs(ph) < 45 or abs(ph) > 135 else "arm"
        rule = (f"phase of theta_dot/torque at the lowest coherent lines is {ph:.0f}°: "
                + ("a finite DC gain (back-EMF damping): the motor structure" if structure == "motor"
                   else "an integrating free inertia: the arm structure"))
    sp = short if structure == "motor" else long_
    best, _, fitted = fit_theta_dot(sp, 0, structure, m, names.index("theta_rate") if "theta_rate" in names else None)
    used = fitted["index"]
    model = model_response(m, h, sp.f)
    resp = np.full(len(sp.f), np.nan + 0j)
    pos = sp.f > 0
    resp[pos] = best.structure.response(best.params, best.sign, h, sp.f[pos])
    Hu = fitted["H"]
    fu = sp.f[used]
    Gu = np.where(fitted["integrate"], best.structure.response(best.params, best.sign, h, fu, integrate=True)
                  * (1 - np.exp(-2j * math.pi * fu * h)) / h, resp[used])
    e = np.log(Gu / Hu)
    poles, zeros = best.structure.poles_zeros(best.params)
    par_names = (["gain", "p1", "p2", "p3", "resonance", "resonance_zeta", "delay"] if best.structure.name == "motor"
                 else ["inv_J", "viscous_pole", "delay"] + [f"{q}{k + 1}" for k in range(best.structure.modes)
                                                           for q in ("zero_pos", "zeta_z", "pole_step", "zeta_p")])
    fit = {"structure": best.structure.name, "structure_rule": rule or "as requested", "sign": best.sign,
           "poles": [{"re": q["s"].real, "im": q["s"].imag, "f_hz": q["f_hz"], "zeta": q["zeta"], "label": q["label"]}
                     for q in poles],
           "zeros": [{"re": q["s"].real, "im": q["s"].imag, "f_hz": q["f_hz"], "zeta": q["zeta"], "label": q["label"]}
                     for q in zeros],
           "gain": best.structure.pzk(best.params)[2] * best.sign, "delay_s": best.structure.pzk(best.params)[3],
           "fit_percent": 100.0 * (1.0 - np.linalg.norm((Gu - Hu) / np.abs(Hu)) / math.sqrt(len(Hu))),
           "rms_db": float(np.sqrt(np.mean((20 / math.log(10) * e.real) ** 2))),
           "rms_deg": float(np.degrees(np.sqrt(np.mean(e.imag**2)))),
           "aic": best.aic, "frequencies_used": int(len(used)),
           "frequencies_from_encoder": int(np.count_nonzero(fitted["integrate"])),
           "at_bounds": [par_names[i] for i in best.at_bounds]}
    obs = []
    if best.structure.name == "motor":
        fit["motor"] = motor_interpretation(best, motor_params(rig))
    else:
        J, J_sd = _derived(best, lambda p: math.exp(-p[0]))
        fit["arm"] = {"J_T": J, "J_T_sd": J_sd, "model_J_T": m.J_T,
                      "viscous": J * math.exp(best.params[1]), "modes": []}
        f_first = float(corr.exact_frequencies(rig, 1, "free")[0])
        if best.structure.modes == 0 and fu.min() < f_first < fu.max():
            # the fit has no mode although the first hub-free mode lies in its band: its 1/(J s) is the
            # inertia above that mode (the hub's effective inertia), not J_T, and must not be compared
            jt_note = (f"the fit has no bending mode although the first hub-free mode ({f_first:.3g} Hz) lies in its "
                       f"band ({fu.min():.3g}–{fu.max():.3g} Hz): its J_T is not compared with the rig file")
        else:
            jt_note = ""
            obs.append(corr.Observation("J_T", J, J_sd, 0, "sweep"))
        # matched to the continuum's exact modes (the nominal model's values stand beside them)
        f_free_model, _ = model_modes(m, "free")
        f_lock_model = corr.locked_frequencies(m)
        f_free_exact = corr.exact_frequencies(rig, max(m.n_modes, best.structure.modes) + 1, "free")
        f_lock_exact = corr.exact_frequencies(rig, max(m.n_modes, best.structure.modes) + 1, "locked")
        for k in range(best.structure.modes):
            fz, fz_sd = _derived(best, lambda p, k=k: best.structure.arm_modes(p)[k][0] / (2 * math.pi))
            fp, fp_sd = _derived(best, lambda p, k=k: best.structure.arm_modes(p)[k][2] / (2 * math.pi))
            q = best.structure.arm_modes(best.params)[k]
            jf = match_modes(np.array([fp]), f_free_exact)[0]
            jl = match_modes(np.array([fz]), f_lock_exact)[0]
            fit["arm"]["modes"].append({"f_free_hz": fp, "f_free_sd_hz": fp_sd, "zeta_free": q[3],
                                        "f_locked_hz": fz, "f_locked_sd_hz": fz_sd, "zeta_locked": q[1],
                                        "model_mode_free": None if jf is None else jf + 1,
                                        "model_mode_locked": None if jl is None else jl + 1,
                                        "exact_f_free_hz": None if jf is None else float(f_free_exact[jf]),
                                        "exact_f_locked_hz": None if jl is None else float(f_lock_exact[jl]),
                                        "model_f_free_hz": (None if jf is None or jf >= len(f_free_model)
                                                            else float(f_free_model[jf])),
                                        "model_f_locked_hz": (None if jl is None or jl >= len(f_lock_model)
                                                              else float(f_lock_model[jl]))})
            if jf is not None:
                obs.append(corr.Observation("f_free", fp, fp_sd, jf + 1, "sweep"))
            if jl is not None:
                obs.append(corr.Observation("f_locked", fz, fz_sd, jl + 1, "sweep"))
    section = {"segment": {"t_start": float(rec.t[start]), "t_end": float(rec.t[stop - 1]), "samples": n},
               "frf": _frf_json(sp, names, model, resp), "fit": fit}
    warn = [f"the fit sits at the bound of {', '.join(fit['at_bounds'])}: outside what the sweep resolves"] \
        if fit["at_bounds"] else []
    if best.structure.name != "motor" and jt_note:
        warn.append(jt_note)
    if fit["fit_percent"] < 0.0:
        # the fitted response misses the measured one by more than the response itself: its poles, zeros
        # and J_T are not identified, so they must not be read as rig-file errors
        warn.append(f"the transfer-function fit does not describe the measured response (fit {fit['fit_percent']:.0f} %, "
                    f"{fit['rms_deg']:.0f}° rms): its frequencies and J_T are not compared with the rig file")
        obs = []
    return section, obs, [], warn


# --------------------------------------------------------------------------- ramp
def run_ramp(rig: FlexArmRig, rec: Record):
    require_columns(rec, ["torque", "theta"], "a ramp fit (torque and the hub angle theta)")
    m = arm_model(rig)
    # the lowest frequency the arm could ring at, with margin for a wrong rig file (see ramp.py)
    f1 = 0.8 * float(corr.exact_frequencies(rig, 1, "locked")[0])
    fit = ramp_fit(rec.t, rec["torque"], rec["theta"], f1)
    params = {p: {"value": float(v), "ci95": float(c), "unit": u} for p, v, c, u in zip(PARAMS, fit.values, fit.ci95, UNITS)}
    J, J_ci = fit.get("J_T")
    params["J_T"]["model"] = m.J_T
    params["J_T"]["error_percent"] = 100.0 * (J / m.J_T - 1.0)
    params["coulomb"]["datasheet_max"] = rig.motor.friction_torque_max
    idx = np.linspace(0, fit.velocity.size - 1, min(1500, fit.velocity.size)).astype(int)
    vg = np.linspace(float(fit.velocity.min()), float(fit.velocity.max()), 201)
    Tc, b, off = fit.values[1], fit.values[2], fit.values[3]
    section = {"parameters": params, "samples_used": fit.n_used, "samples": fit.n_total,
               "kernel_sigma_s": fit.kernel_s, "fit_percent": fit.fit_percent,
               "hub_inertia": J - (m.J_T - rig.hub.inertia),
               "friction_plot": {"velocity": fit.velocity[idx], "torque": fit.friction[idx],
                                 "model_velocity": vg, "model_torque": Tc * np.sign(vg) + b * vg + off}}
    effects = []
    if Tc > fit.ci95[1]:
        effects.append({"effect": f"hub_coulomb_friction:torque={Tc:.3g}", "id": "hub_coulomb_friction",
                        "params": {"torque": float(Tc)}, "text": f"Coulomb friction {Tc:.3g} ± {fit.ci95[1]:.2g} N m"})
    if b > fit.ci95[2]:
        effects.append({"effect": f"hub_viscous_friction:coefficient={b:.3g}", "id": "hub_viscous_friction",
                        "params": {"coefficient": float(b)},
                        "text": f"viscous friction {b:.3g} ± {fit.ci95[2]:.2g} N m s/rad"})
    warn = []
    if abs(off) > max(fit.ci95[3], 0.05 * max(Tc, 1e-9)):
        warn.append(f"a torque offset of {off:.3g} N m (the amplifier's zero?)")
    return section, [corr.Observation("J_T", J, J_ci / 1.96, 0, "ramp")], effects, warn
