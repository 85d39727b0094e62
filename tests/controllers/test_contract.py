"""The contract the server's loop codes against, checked on every controller."""

from __future__ import annotations

import copy
import copyreg
import json
import pickle
import subprocess
import sys
import tracemalloc
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import controller_names, make_controller
from plant.errors import InputError
from plant.rig import load_rig

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")
ALL = [(n, ARM) for n in controller_names("flexible_arm")] + [(n, SCARA) for n in controller_names("scara")]
IDS = [n for n, _ in ALL]


def _mappingproxy(d):
    return types.MappingProxyType(d)


# rigs keep their extra TOML keys in mappingproxies; the server registers the same reducer
copyreg.pickle(types.MappingProxyType, lambda m: (_mappingproxy, (dict(m),)))


def _io(rig, rng):
    if rig.kind == "flexible_arm":
        return rng.normal(size=5) * [0.5, 2.0, 1e-4, 1e-4, 1e-4], np.array([rng.uniform(-1, 1)])
    y = np.concatenate([[rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(0, 0.5)], rng.normal(size=3)])
    return y, np.array([rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(0, 0.5)])


def test_names():
    assert controller_names("flexible_arm") == ["pd", "lqr", "lqr-kalman", "lqr-finite", "open-loop"]
    assert controller_names("scara") == ["computed-torque", "pid"]
    with pytest.raises(InputError, match="pd, lqr, lqr-kalman, lqr-finite, open-loop"):
        make_controller("mpc", ARM)
    with pytest.raises(InputError, match="is for a flexible_arm rig, not a scara rig; for scara use one of: "
                                         "computed-torque, pid"):
        make_controller("lqr", SCARA)
    with pytest.raises(InputError, match="is for a scara rig, not a flexible_arm rig"):
        make_controller("pid", ARM)


@pytest.mark.parametrize("name, rig", ALL, ids=IDS)
def test_step_clips_to_the_limits_and_reuses_its_buffers(name, rig):
    ctl = make_controller(name, rig)
    assert ctl.name == name and ctl.kind == rig.kind
    rng = np.random.default_rng(0)
    lim = np.array([rig.motor.peak_torque] if rig.kind == "flexible_arm" else
                   [rig.limits.tau1, rig.limits.tau2, rig.limits.f3])
    first = None
    for _ in range(300):
        y, sp = _io(rig, rng)
        u = ctl.step(y, sp * 20)        # far targets: saturation
        if rig.kind == "flexible_arm":
            assert isinstance(u, float)
        else:
            assert u.shape == (3,) and (first is None or u is first)
            first = u
        assert np.all(np.abs(u) <= lim) and np.all(np.isfinite(u))
    est = ctl.estimate
    if name in ("pd", "open-loop"):
        assert est is None
    else:
        assert est.shape == (6,) and est is ctl.estimate


@pytest.mark.parametrize("name, rig", ALL, ids=IDS)
def test_step_does_not_grow_memory(name, rig):
    """tracemalloc sees numpy's buffers: after warm-up, 20 000 steps must not add any.

    (An allocation freed within the same step would not show here; the
    buffer-identity checks above and the compiled kernels cover that.)
    """
    ctl = make_controller(name, rig)
    rng = np.random.default_rng(1)
    data = [_io(rig, rng) for _ in range(64)]
    for y, sp in data:
        ctl.step(y, sp)
        _ = ctl.estimate, ctl.q_measured
    tracemalloc.start()
    for k in range(1000):            # the live attributes (last u, setpoint) now traced too
        y, sp = data[k % 64]
        ctl.step(y, sp)
    before = tracemalloc.take_snapshot()
    for k in range(20000):
        y, sp = data[k % 64]
        ctl.step(y, sp)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if "controllers" in str(s.traceback))
    assert grown <= 0


@pytest.mark.parametrize("name, rig", ALL, ids=IDS)
def test_pickled_and_copied_controllers_continue_identically(name, rig):
    rng = np.random.default_rng(2)
    data = [_io(rig, rng) for _ in range(100)]
    a = make_controller(name, rig)
    for y, sp in data[:50]:
        a.step(y, sp)
    b, c = pickle.loads(pickle.dumps(a)), copy.deepcopy(a)
    for y, sp in data[50:]:
        ua = np.copy(a.step(y, sp))
        np.testing.assert_array_equal(ua, b.step(y, sp))
        np.testing.assert_array_equal(ua, c.step(y, sp))


@pytest.mark.parametrize("name", ["lqr", "lqr-kalman", "lqr-finite"])
def test_reset_starts_the_estimate_at_the_measurement_without_a_bump(name):
    ctl = make_controller(name, ARM)
    from controllers.armmodel import arm_design_model

    dm = arm_design_model(ARM)
    q = np.array([2e-3, -1e-4])
    y = np.concatenate([[0.4, 0.0], np.linalg.pinv(dm.pinv) @ q])   # strains of that beam shape
    ctl.reset(y)
    np.testing.assert_allclose(ctl.estimate, [0.4, *q, 0.0, 0.0, 0.0], atol=1e-12)
    u = ctl.step(y, np.array([0.4]))       # at rest at the setpoint: only the beam shape is acted on
    K = np.array(ctl.gains()["K"])[0]
    assert abs(u) <= abs(K[1:3] @ q) * 1.5 + 1e-9
    np.testing.assert_allclose(ctl.q_measured, q, rtol=1e-9)


def test_a_measurement_or_setpoint_of_the_wrong_size_is_an_error_not_garbage():
    with pytest.raises(ValueError, match="theta_dot"):
        make_controller("lqr", ARM).step(np.zeros(6), np.array([0.1]))
    with pytest.raises(ValueError, match="setpoint"):
        make_controller("lqr-kalman", ARM).step(np.zeros(5), np.zeros(0))
    with pytest.raises(ValueError, match="setpoint"):
        make_controller("computed-torque", SCARA).step(np.zeros(6), np.zeros(2))
    with pytest.raises(ValueError, match="measurement"):
        make_controller("pid", SCARA).step(np.zeros(3), np.zeros(3))


def test_finite_horizon_gain_follows_the_setpoint_changes():
    ctl = make_controller("lqr-finite", ARM, weights={"horizon": 0.2})
    Ks = ctl.design.Ks
    y = np.zeros(5)
    ctl.step(y, np.array([0.1]))
    assert ctl.k == 1
    for _ in range(400):
        ctl.step(y, np.array([0.1]))
    assert ctl.k == 401                          # beyond the 200-step horizon: the steady-state gain
    ctl.step(y, np.array([0.2]))                 # a new target restarts the horizon
    assert ctl.k == 1
    g = ctl.gains()
    assert g["horizon_steps"] == 200 and np.allclose(g["K"], Ks[0]) and np.allclose(g["K_final"], Ks[-1])


@settings(max_examples=40, deadline=None)
@given(st.floats(-3, 3), st.floats(-20, 20), st.floats(-1e-3, 1e-3), st.floats(-5, 5))
def test_arm_commands_never_exceed_the_peak_torque(theta, rate, strain, sp):
    for name in ("pd", "lqr-kalman"):
        ctl = make_controller(name, ARM) if name == "pd" else _KAL
        u = ctl.step(np.array([theta, rate, strain, -strain, strain]), np.array([sp]))
        assert abs(u) <= ARM.motor.peak_torque


_KAL = make_controller("lqr-kalman", ARM)


def test_importing_controllers_is_light_and_the_loop_never_needs_python_control(tmp_path):
    code = ("import sys, controllers, controllers.cli; "
            "print(int('numpy' in sys.modules), int('control' in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0"]
    # as the server does: design in one process, pickle, step in another (the loop process)
    (tmp_path / "mpreduce.py").write_text("import copyreg, types\n"
                                          "def mp(d):\n    return types.MappingProxyType(d)\n"
                                          "copyreg.pickle(types.MappingProxyType, lambda m: (mp, (dict(m),)))\n")
    blob = tmp_path / "ctl.pickle"
    env_path = f"import sys; sys.path.insert(0, {str(tmp_path)!r}); import mpreduce, pickle\n"
    subprocess.run([sys.executable, "-c", env_path + "from controllers import make_controller\n"
                    "from plant.rig import load_rig\n"
                    f"open({str(blob)!r}, 'wb').write(pickle.dumps(make_controller('lqr-kalman', "
                    "load_rig('flexarm-default'))))"], check=True)
    code = env_path + (f"import numpy as np\nc = pickle.loads(open({str(blob)!r}, 'rb').read())\n"
                       "u = c.step(np.zeros(5), np.array([0.1]))\n"
                       "print(int('control' in sys.modules), u > 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "True"]


def test_design_cli_prints_gains_and_poles(capsys):
    from armlab.cli import main

    assert main(["design", "--rig", "flexarm-default", "--controller", "lqr", "--json"]) == 0
    g = json.loads(capsys.readouterr().out)
    assert np.array(g["K"]).shape == (1, 6) and len(g["controller_poles"]) == 6
    assert main(["design", "--rig", "flexarm-default", "--controller", "lqr-kalman",
                 "--weights", '{"preset": "seed"}']) == 0
    text = capsys.readouterr().out
    assert "K =" in text and "estimator poles" in text
    assert main(["design", "--rig", "chula2-default", "--controller", "lqr"]) == 2
    assert "for scara use one of: computed-torque, pid" in capsys.readouterr().err
    assert main(["design", "--rig", "flexarm-default", "--controller", "lqr", "--gains", '{"K": [[1, 2]]}']) == 2
    assert "gains.K" in capsys.readouterr().err
