"""Issue 4 "Must show", flexible arm: closed loop on the simulated rig with the spec's sensor noise.

The plant is ``plant.simulate.simulate_full`` (the nonlinear 2-mode arm the
simulated driver runs, encoder quantisation, tach and strain noise); the
controllers are exactly the objects the loop runs. The tip deflection is
u(L) = φ(L)·q from the true states.

Move: 1 rad by a quintic of 1 s (``plan_arm_move``); the controllers get the
position sample only, as the server's loop sends it.

"Decays faster" is measured on the residual vibration after the move ends:
the envelope e(t) = max_{s≥t} |u(L, s)| falls from its value at the end of
the move to a common level (10 % of the smaller starting value, and at
least 3× the larger noise floor, the RMS deflection of the last second);
the decay rate is ln(e(t_end)/level)/time taken.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import make_controller
from controllers.armmodel import arm_design_model
from controllers.trajectories import plan_arm_move
from plant.rig import load_rig
from plant.simulate import simulate_full

ARM = load_rig("flexarm-default")
DM = arm_design_model(ARM)
MOVE = plan_arm_move(ARM, 0.0, 1.0, t0=0.0, duration=1.0)
DURATION = 3.5


def run(ctl, duration=DURATION, seed=1, reference=None):
    """Closed loop; returns t, true θ, tip deflection u(L) (m), torque, estimates (n, 6), true states."""
    ref = MOVE if reference is None else reference
    sp = np.zeros(1)
    est = []

    def cb(k, t, y):
        ref.sample(t, sp)
        u = ctl.step(y, sp)
        e = ctl.estimate
        est.append(e.copy() if e is not None else np.full(6, np.nan))
        return u

    sim = simulate_full(ARM, cb, duration, noise=True, seed=seed)
    X = sim.states
    return sim.record.t, X[:, 0], X[:, 1:3] @ DM.tip[1:3], sim.record["torque"], np.array(est), X[:, :6]


def rise_time(t, th, target=1.0):
    return t[np.argmax(th >= 0.9 * target)] - t[np.argmax(th >= 0.1 * target)]


def pd_for_rise_time(rise, damping=0.7):
    """PD with kd = 2ζ√(kp J_T), kp bisected on the simulated rise time (same move, same noise)."""
    lo, hi = 0.1, 300.0
    for _ in range(16):
        kp = np.sqrt(lo * hi)
        kd = 2 * damping * np.sqrt(kp * DM.J_T)
        t, th, *_ = run(make_controller("pd", ARM, gains={"kp": kp, "kd": kd}), duration=1.5)
        if rise_time(t, th) > rise:
            lo = kp
        else:
            hi = kp
    return make_controller("pd", ARM, gains={"kp": hi, "kd": 2 * damping * np.sqrt(hi * DM.J_T)})


def envelope(x):
    return np.maximum.accumulate(np.abs(x)[::-1])[::-1]


def decay_rates(runs, t_end):
    """Decay rate (1/s) of each run's tip envelope from t_end to the common level (module docstring)."""
    i0 = np.searchsorted(runs[0][0], t_end)
    env = [envelope(r[2]) for r in runs]
    floors = [np.sqrt(np.mean(r[2][-1000:] ** 2)) for r in runs]
    level = max(0.1 * min(e[i0] for e in env), 3 * max(floors))
    rates = []
    for (t, *_), e in zip(runs, env):
        below = np.nonzero((e < level) & (t >= t_end))[0]
        assert below.size, "tip deflection never decayed to the level"
        rates.append(np.log(e[i0] / level) / (t[below[0]] - t_end))
    return rates, level, floors


@pytest.fixture(scope="module")
def lqr_run():
    return run(make_controller("lqr", ARM))


def test_lqr_observer_moves_one_radian_and_damps_the_tip_3x_faster_than_pd(lqr_run):
    t, th, tip, u, _, _ = lqr_run
    assert abs(th[-1] - 1.0) < 2e-3                      # arrives (encoder step 0.38 mrad)
    assert np.max(np.abs(u)) < ARM.motor.peak_torque     # a 1 s move needs no saturation
    rise = rise_time(t, th)
    pd = pd_for_rise_time(rise)
    pd_run = run(pd)
    assert abs(rise_time(pd_run[0], pd_run[1]) - rise) < 0.01
    assert abs(pd_run[1][-1] - 1.0) < 5e-3
    (r_lqr, r_pd), level, floors = decay_rates([lqr_run, pd_run], MOVE.t_end)
    print(f"rise {rise:.3f} s, PD kp {pd.kp:.2f} kd {pd.kd:.2f}; decay to {level * 1e3:.2f} mm: "
          f"LQR {r_lqr:.2f} 1/s, PD {r_pd:.2f} 1/s, ratio {r_lqr / r_pd:.2f}; floors {np.array(floors) * 1e3} mm")
    assert r_lqr >= 3.0 * r_pd


def test_kalman_estimates_the_modal_rates_better_than_the_observer(lqr_run):
    """Same move, same noise draws: RMS error of q̇₁, q̇₂ against the true states."""
    *_, est_obs, X_obs = lqr_run
    *_, est_kal, X_kal = run(make_controller("lqr-kalman", ARM))
    rms_obs = np.sqrt(np.mean((est_obs[:, 4:6] - X_obs[:, 4:6]) ** 2, axis=0))
    rms_kal = np.sqrt(np.mean((est_kal[:, 4:6] - X_kal[:, 4:6]) ** 2, axis=0))
    print(f"RMS error q̇₁, q̇₂ (mm/s): observer {rms_obs * 1e3}, Kalman {rms_kal * 1e3}")
    assert np.all(rms_kal < rms_obs)
    # both actually track the rates (the modes ring at up to ~0.2 m/s during the move)
    assert np.max(np.abs(X_kal[:, 4])) > 20 * rms_kal[0]


def test_seed_weights_are_sluggish_and_barely_damp_the_first_mode():
    """Documented in docs/controllers.md: why the seed's weights are not the default."""
    g = make_controller("lqr", ARM, weights={"preset": "seed"}).gains()
    poles = np.array(g["controller_poles"])
    flexible = poles[np.abs(poles[:, 1]) > 1.0]
    zeta = -flexible[:, 0] / np.hypot(*flexible.T)
    assert np.min(zeta) < 0.03                                   # first mode ζ ≈ 0.018
    assert np.max(poles[np.abs(poles[:, 1]) < 1e-9, 0]) > -1.5   # θ pole near −1 s⁻¹
    assert abs(g["K"][0][0]) < ARM.motor.peak_torque             # yet no saturation on a 1 rad step


def test_a_one_radian_step_saturates_but_settles():
    """A step (not a planned move) drives the default LQR into the torque limit; it must recover."""
    from controllers.trajectories import Move

    step = Move(np.array([0.0]), np.array([1.0]), 0.0, 0.0)
    t, th, tip, u, _, _ = run(make_controller("lqr-kalman", ARM), duration=3.0, reference=step)
    assert np.max(np.abs(u)) == pytest.approx(ARM.motor.peak_torque)
    assert abs(th[-1] - 1.0) < 2e-3 and np.max(np.abs(tip[-500:])) < 1e-3
