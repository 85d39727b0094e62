"""The effect library on the plant side: each effect's physics does what its physics says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import eigh

from plant.effects import BUILTIN, REGISTRY, apply_effects, effects_for, get_effect, parse_effect
from plant.effects.base import ArmTruth, Effect
from plant.effects.base_tilt import potential
from plant.effects.modal_damping import modal_damping_matrix
from plant.errors import InputError
from plant.flexarm.kernel import advance, build_arm_plant, outputs, run_open_loop
from plant.flexarm.model import arm_model, energy, system_frequencies_hz
from plant.rig import load_rig
from plant.simulate import simulate, simulate_full

RIG = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")
SPEC_ARM = {"hub_coulomb_friction", "hub_viscous_friction", "modal_damping", "extra_mode", "tip_payload",
            "amplifier_lag", "torque_saturation", "sensor_delay", "gauge_offset", "base_tilt",
            "hub_compliance", "backlash"}
SPEC_SCARA = {"joint_viscous_friction", "joint_coulomb_friction", "payload", "sensor_delay"}


def run(truth, U, x0=None, **kw):
    p = build_arm_plant(RIG, truth)
    x = p.initial_state(**kw) if x0 is None else x0
    n = len(U)
    X, Y = np.zeros((n, p.n_aug)), np.zeros((n, p.n_outputs))
    run_open_loop(x, np.asarray(U, float), p.params, p.workspace(), Y, X)
    return p, X, Y


def test_library_has_every_spec_id():
    assert {e.id for e in effects_for("flexible_arm")} == SPEC_ARM
    assert {e.id for e in effects_for("scara")} == SPEC_SCARA
    # user effects and plugins registered by other tests come on top of the built-ins
    assert {k for k in REGISTRY if not k.startswith("user:") and k in BUILTIN} == SPEC_ARM | SPEC_SCARA
    assert set(BUILTIN) == SPEC_ARM | SPEC_SCARA


def test_parse_and_validate():
    e = parse_effect("gauge_offset:offsets=[1e-5;0;-2e-5]")
    assert e.params["offsets"] == (1e-5, 0.0, -2e-5)
    assert parse_effect("hub_coulomb_friction:torque=0.05").params == {"torque": 0.05}
    with pytest.raises(InputError, match="torque = 9.0.*physical range"):
        apply_effects(RIG, [parse_effect("hub_coulomb_friction:torque=9")])
    with pytest.raises(InputError, match="unknown parameter 'mass'"):
        apply_effects(RIG, [Effect("hub_coulomb_friction", {"mass": 1.0})])
    with pytest.raises(InputError, match="unknown for a flexible_arm rig"):
        get_effect("payload", "flexible_arm")
    with pytest.raises(InputError, match="list of 3 values"):
        apply_effects(RIG, [parse_effect("gauge_offset:offsets=[1e-5;0]")])
    with pytest.raises(InputError, match="must be an integer"):
        apply_effects(RIG, [parse_effect("extra_mode:count=1.5")])
    with pytest.raises(InputError, match="given twice"):
        apply_effects(RIG, [parse_effect("modal_damping:ratio=0.01")] * 2)
    with pytest.raises(InputError, match="not a number"):
        parse_effect("modal_damping:ratio=abc")


def test_coulomb_friction_sticks_below_and_slips_above():
    T = 0.05
    _, X, _ = run(ArmTruth(coulomb=T), np.full(500, 0.8 * T))
    assert np.all(X[:, 3] == 0.0) and np.all(X[:, 0] == 0.0)  # stuck: exactly zero
    _, X, _ = run(ArmTruth(coulomb=T), np.full(4000, 2.0 * T))
    m = arm_model(RIG)
    # angular momentum H = J_T θ̇ + hᵀq̇ obeys dH/dt = τ − T sign(θ̇) while the hub slides forward
    H = m.J_T * X[:, 3] + X[:, 4:6] @ m.h
    sliding = slice(2000, 4000)
    assert X[sliding, 3].min() > 0
    assert np.polyfit(np.arange(2000, 4000) * 1e-3, H[sliding], 1)[0] == pytest.approx(T, rel=0.01)


def test_viscous_friction_terminal_velocity():
    b, tau = 0.2, 0.1
    _, X, _ = run(ArmTruth(viscous=b), np.full(8000, tau))
    assert X[-1, 3] == pytest.approx(tau / b, rel=1e-3)


def test_modal_damping_matrix_is_modal_in_the_released_modes():
    m = arm_model(RIG, modes=3)
    D = modal_damping_matrix(m.ML, m.KL, 0.02)
    lam, V = eigh(m.KL, m.ML)
    assert np.all(D[0] == 0.0) and np.all(D[:, 0] == 0.0)      # no damping of the rigid rotation
    assert V.T @ D @ V == pytest.approx(np.diag(2 * 0.02 * np.sqrt(np.r_[0.0, lam[1:]])), abs=1e-9)
    _, X, _ = run(ArmTruth(damping_ratio=0.02), np.zeros(3000), q=[5e-3, 0])
    E = [energy(x[:6], arm_model(RIG)) for x in X[::100]]
    assert np.all(np.diff(E) <= 1e-12) and E[-1] < 0.2 * E[0]


def log_decrement_ratio(y: np.ndarray) -> float:
    """ζ from the decay of a ring-down's positive peaks (δ over all cycles), as a lab measures it."""
    i = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]) & (y[1:-1] > 0)) + 1
    n = len(i) - 1
    delta = math.log(y[i[0]] / y[i[-1]]) / n
    return delta / math.sqrt(4 * math.pi**2 + delta**2)


@pytest.mark.parametrize("extra", [0, 4])
@pytest.mark.parametrize("mode", [1, 2])
def test_a_ring_down_of_the_released_arm_measures_the_ratio_typed_in(mode, extra):
    """modal_damping:ratio=0.005, the arm released (zero torque) from its mode's shape: the strain's log
    decrement gives 0.005, for each mode and whatever the number of modes the simulator keeps. (Defined on
    the hub-locked modes it read 1.72 % and 2.34 %.)"""
    p = build_arm_plant(RIG, ArmTruth(damping_ratio=0.005, extra_modes=extra, nonlinear=False))
    lam, V = eigh(p.model.KL, p.model.ML)
    shape = V[:, mode] / np.max(np.abs(V[1:, mode])) * 2e-3       # 2 mm of modal coordinate
    x0 = p.initial_state(theta=shape[0], q=shape[1:])
    n = 4000
    X, Y = np.zeros((n, p.n_aug)), np.zeros((n, p.n_outputs))
    run_open_loop(x0, np.zeros(n), p.params, p.workspace(), Y, X)
    assert log_decrement_ratio(Y[:, 2]) == pytest.approx(0.005, rel=0.01)


def test_extra_mode_adds_strain_content_beyond_the_nominal_modes():
    p, X, Y = run(ArmTruth(extra_modes=1), 0.3 * np.sin(2 * np.pi * 50 * np.arange(2000) * 1e-3))
    assert p.model.n_modes == 3
    nominal = arm_model(RIG)
    from plant.flexarm.strain import strain_inverse
    res = Y[:, 2:] @ strain_inverse(nominal.C_eps).residual.T
    assert np.abs(res).max() > 50 * 1.5e-6  # far above the gauge noise: a 3rd mode the 2-mode model cannot explain


def test_tip_payload_lowers_the_frequencies():
    f0 = system_frequencies_hz(arm_model(RIG))
    p = build_arm_plant(RIG, ArmTruth(payload=0.05))
    f1 = system_frequencies_hz(p.model)
    assert np.all(f1 < f0)
    assert p.model.tip_mass == pytest.approx(0.15)


def test_amplifier_lag_delivers_a_first_order_response():
    T = 0.01
    p = build_arm_plant(RIG, ArmTruth(amp_time_constant=T))
    x = p.initial_state()
    wk = p.workspace()
    i_tau = int(p.params.ip[2])
    tau = []
    for _ in range(50):
        advance(x, 1.0, p.params, wk)
        tau.append(x[i_tau])
    t = np.arange(1, 51) * 1e-3
    assert np.array(tau) == pytest.approx(1 - np.exp(-t / T), abs=1e-10)


def test_torque_saturation_clips_the_delivered_torque():
    _, Xa, _ = run(ArmTruth(torque_limit=0.2), np.full(300, 1.0))
    _, Xb, _ = run(ArmTruth(), np.full(300, 0.2))
    assert Xa[:, :6] == pytest.approx(Xb[:, :6], abs=1e-14)


def test_sensor_delay_shifts_every_channel():
    U = 0.5 * np.sin(2 * np.pi * 2 * np.arange(3000) * 1e-3)
    d = 0.0125  # 12.5 samples: fractional
    a = simulate_full(RIG, U, 3.0, ["sensor_delay:delay=0.0125"], noise=False)
    k = np.arange(20, 3000)
    t = a.record.t
    for j, c in enumerate(["theta", "theta_dot", "eps1", "eps2", "eps3"]):
        expect = np.interp(t[k] - d, t, a.outputs_true[:, j])
        assert a.record[c][k] == pytest.approx(expect, abs=1e-12 + 1e-9 * np.abs(expect).max())


def test_gauge_offsets_bias_the_strains():
    U = np.zeros(100)
    a = simulate(RIG, U, 0.1, ["gauge_offset:offsets=[1e-5;-2e-5;3e-5]"], noise=False)
    assert a["eps1"] == pytest.approx(1e-5) and a["eps2"] == pytest.approx(-2e-5) and a["eps3"] == pytest.approx(3e-5)


def test_base_tilt_pulls_the_arm_downhill_and_conserves_energy():
    alpha, psi = 0.1, -math.pi / 2
    truth = ArmTruth(tilt_angle=alpha, tilt_azimuth=psi)
    p, X, _ = run(truth, np.zeros(5000), theta=psi + 0.3)
    th = X[:, 0]
    assert th.min() < psi - 0.25 and th.max() <= psi + 0.3 + 1e-6  # swings through the bottom
    m = p.model
    g_sin = 9.81 * math.sin(alpha)
    E = [energy(x[:6], m) + potential(x[0], x[1:3], m.w, m.m1, g_sin, psi) for x in X[::50]]
    assert np.ptp(E) < 1e-6 * abs(E[0] - potential(psi, np.zeros(2), m.w, m.m1, g_sin, psi))
    # the pendulum period: ω² = g sinα m₁ / J_eff on the slow (rigid) mode
    from plant.flexarm.model import linearize
    zero_crossings = np.flatnonzero(np.diff(np.sign(th - psi)) != 0)
    period = 2 * np.mean(np.diff(zero_crossings)) * 1e-3
    A, _ = linearize(m)
    assert period > 0.5  # slow swing, far below the beam modes


def test_hub_compliance_measures_on_the_motor_side_and_converges_to_rigid():
    soft = build_arm_plant(RIG, ArmTruth(compliance=30.0))
    assert soft.rotor >= 0 and soft.n_z == 4
    stiff = build_arm_plant(RIG, ArmTruth(compliance=1e6))
    # with a very stiff spring the slow dynamics are the rigid drive's: compare a slow move
    U = 0.2 * np.sin(2 * np.pi * 1.0 * np.arange(2000) * 1e-3)
    _, _, Yr = run(ArmTruth(), U)
    p = stiff
    X, Y = np.zeros((2000, p.n_aug)), np.zeros((2000, p.n_outputs))
    run_open_loop(p.initial_state(), U, p.params, p.workspace(), Y, X)
    assert np.abs(Y[:, 0] - Yr[:, 0]).max() < 1e-3 * np.abs(Yr[:, 0]).max()
    # soft spring: the motor angle (measured) leads the hub under torque
    X, Y = np.zeros((500, soft.n_aug)), np.zeros((500, soft.n_outputs))
    run_open_loop(soft.initial_state(), np.full(500, 0.5), soft.params, soft.workspace(), Y, X)
    assert np.all(Y[50:, 0] > X[50:, 0])  # θ_measured (rotor) > θ_hub


def test_backlash_dead_band_transmits_nothing_inside_the_gap():
    b = 0.02
    p = build_arm_plant(RIG, ArmTruth(backlash=b))
    x = p.initial_state()
    wk = p.workspace()
    r, nz = p.rotor, p.n_z
    steps = 0
    while x[r] - x[0] < b / 2:  # the rotor crosses the half gap; the hub feels nothing
        assert x[0] == 0.0 and x[nz] == 0.0
        advance(x, 0.01, p.params, wk)
        steps += 1
    # the gap takes √(2·(b/2)·J_m/τ) to cross
    J_m = RIG.motor.rotor_inertia_or_default(RIG.hub.inertia)
    assert steps * 1e-3 == pytest.approx(math.sqrt(2 * (b / 2) * J_m / 0.01), abs=2e-3)
    for _ in range(2000):
        advance(x, 0.01, p.params, wk)
    y = np.zeros(p.n_outputs)
    outputs(x, p.params, y)
    assert x[0] > 0 and x[nz] > 0  # in contact, driving the hub
    assert y[0] == x[r]  # measured on the motor side


def test_every_effect_simulates_finite_in_closed_loop():
    effects = {
        "hub_coulomb_friction": "torque=0.05", "hub_viscous_friction": "coefficient=0.02",
        "modal_damping": "ratio=0.01", "extra_mode": "count=1", "tip_payload": "mass=0.05",
        "amplifier_lag": "time_constant=0.005", "torque_saturation": "limit=1.0",
        "sensor_delay": "delay=0.004", "gauge_offset": "offsets=[1e-5;0;-1e-5]",
        "base_tilt": "angle=0.05", "hub_compliance": "stiffness=60", "backlash": "width=0.005",
    }

    def pd(k, t, y):
        return float(np.clip(3.0 * (0.5 - y[0]) - 0.5 * y[1], -5.08, 5.08))

    for eid, p in effects.items():
        rec = simulate(RIG, pd, 2.0, [f"{eid}:{p}"], seed=3)
        assert all(np.all(np.isfinite(v)) for v in rec.columns.values()), eid
        assert abs(rec["theta"][-1] - 0.5) < 0.4, eid


def test_scara_effects():
    from plant.excitation import excitation
    U = excitation(SCARA, "chirp", 2.0)
    base = simulate(SCARA, U, 2.0, noise=False)
    for eff in ["joint_viscous_friction:coefficients=[5;2;10]", "joint_coulomb_friction:torques=[2;1;5]",
                "payload:mass=2.0", "sensor_delay:delay=0.01"]:
        rec = simulate(SCARA, U, 2.0, [eff], noise=False)
        assert np.abs(rec["theta1"] - base["theta1"]).max() > 1e-6, eff


# --------------------------------------------------------------------------- user effects (spec §3.2)
from plant.effects import register_user  # noqa: E402
from plant.effects.user import load_effects  # noqa: E402

USER = load_effects('''
[effect.visc]
enters = "hub_torque"
expression = "-b * theta_dot"
params = { b = 0.01 }
bounds = { b = [0.0, 1.0] }

[effect.drag]
enters = "hub_torque"
expression = "-c * theta_dot * abs(theta_dot)"
params = { c = 0.001 }
bounds = { c = [0.0, 1.0] }

[effect.kgain]
enters = "delivered_torque"
expression = "-k * torque"
params = { k = 0.0 }
bounds = { k = [-0.9, 0.9] }

[effect.g2]
enters = "eps2"
expression = "g * eps2"
params = { g = 0.0 }
bounds = { g = [-0.5, 0.5] }
''')
register_user(USER)


def test_user_viscous_term_reproduces_the_library_viscous_friction():
    """−b θ̇ written by the user (Lawson RK4 remainder) = the library's (exact linear part), to integration error."""
    U = 0.4 * np.sin(2 * np.pi * 0.8 * np.arange(3000) * RIG.sampling.period)
    _, _, Yu = run(apply_effects(RIG, [parse_effect("user:visc:b=0.05")]), U)
    _, _, Yl = run(apply_effects(RIG, [parse_effect("hub_viscous_friction:coefficient=0.05")]), U)
    _, _, Y0 = run(ArmTruth(), U)
    span = np.abs(Yl).max(axis=0)
    assert np.abs(Yl - Y0).max(axis=0)[1] > 0.05 * span[1]  # the friction matters in this run
    np.testing.assert_array_less(np.abs(Yu - Yl).max(axis=0), 1e-7 * span)


def test_user_quadratic_drag_against_the_analytic_decay():
    """Rigid hub, J θ̈ = −c θ̇|θ̇|: θ̇(t) = ω₀ / (1 + c ω₀ t / J) (linear model, no bending excited at rest)."""
    rigid = load_rig("flexarm-default")
    from dataclasses import replace
    rigid = replace(rigid, arm=replace(rigid.arm, youngs_modulus=rigid.arm.youngs_modulus * 1e6))
    truth = apply_effects(rigid, [parse_effect("user:drag:c=0.006")], ArmTruth(nonlinear=False))
    p = build_arm_plant(rigid, truth)
    n, w0 = 2000, 8.0
    x = p.initial_state(theta_dot=w0)
    X, Y = np.zeros((n, p.n_aug)), np.zeros((n, p.n_outputs))
    run_open_loop(x, np.zeros(n), p.params, p.workspace(), Y, X)
    J = p.model.J_T
    t = np.arange(n) * rigid.sampling.period
    exact = w0 / (1.0 + 0.006 * w0 * t / J)
    assert exact[-1] < 0.7 * w0
    # the drag at the hub rings the (very stiff) beam a little: the hub rate follows the rigid body's
    # decay to 5e-4, and its mean over the last 50 ms to 1e-4
    np.testing.assert_allclose(Y[:, 1], exact, rtol=5e-4)
    assert np.mean(Y[-50:, 1]) == pytest.approx(np.mean(exact[-50:]), rel=1e-4)


def test_user_torque_gain_and_gauge_gain():
    U = 0.3 * np.sin(2 * np.pi * 0.7 * np.arange(2000) * RIG.sampling.period)
    _, _, Yg = run(apply_effects(RIG, [parse_effect("user:kgain:k=0.2")]), U)
    _, _, Y8 = run(ArmTruth(), 0.8 * U)
    np.testing.assert_allclose(Yg, Y8, rtol=1e-9, atol=1e-14)
    _, _, Ye = run(apply_effects(RIG, [parse_effect("user:g2:g=0.1")]), U)
    _, _, Y0 = run(ArmTruth(), U)
    np.testing.assert_allclose(Ye[:, 3], 1.1 * Y0[:, 3], rtol=1e-12, atol=1e-18)
    np.testing.assert_array_equal(np.delete(Ye, 3, axis=1), np.delete(Y0, 3, axis=1))


def test_user_effect_errors_name_the_problem():
    with pytest.raises(InputError, match="user:nope"):
        apply_effects(RIG, [parse_effect("user:nope:c=1")])
    with pytest.raises(InputError, match=r"outside the physical range"):
        apply_effects(RIG, [parse_effect("user:drag:c=5")])
    with pytest.raises(InputError, match="q3"):
        bad = load_effects('[effect.x]\nenters = "hub_torque"\nexpression = "q3"\n')
        apply_effects(RIG, [Effect(bad[0].id, {})], None) if register_user(bad) else None
    with pytest.raises(InputError, match="enters"):
        load_effects('[effect.x]\nenters = "elbow"\nexpression = "theta"\n')
    with pytest.raises(InputError, match="bounds.c"):
        load_effects('[effect.x]\nenters = "hub_torque"\nexpression = "c*theta"\nparams = {c = 1}\n')


def test_simulate_and_sim_driver_inject_a_user_effect():
    from drivers.sim import SimDriver, SimOptions
    text = '[effect.drv]\nenters = "hub_torque"\nexpression = "-c * theta_dot * abs(theta_dot)"\n' \
           'params = { c = 0.001 }\nbounds = { c = [0.0, 1.0] }\n'
    opts = SimOptions(user_effects=[text], effects=["user:drv:c=0.1"], noise=False, seed=0)
    SimDriver.check(RIG, opts)
    drv = SimDriver(RIG, opts)
    drv._open()
    assert len(drv.stepper.truth.user_terms) == 1
    drv._close()
    n = 300
    U = np.full(n, 0.5)
    rec = simulate(RIG, U, n * RIG.sampling.period, ["user:drv:c=0.1"], noise=False)
    from plant.simulate import Stepper
    st = Stepper(RIG, ["user:drv:c=0.1"], noise=False)
    ys = []
    for k in range(n):
        ys.append(st.measure().copy())
        st.apply(0.5)
    np.testing.assert_allclose(np.array(ys)[:, 1], rec["theta_dot"], rtol=1e-12, atol=1e-15)
    nominal = simulate(RIG, U, n * RIG.sampling.period, [], noise=False)
    assert rec["theta"][-1] < nominal["theta"][-1] - 1e-3  # the drag slows the hub
