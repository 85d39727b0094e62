"""One contract suite on every built-in driver: sim, and canopen ↔ emulator on the virtual bus."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import Command, Driver, Measurement, n_inputs, n_outputs
from drivers.registry import OptionsError, driver_class, driver_names, make_driver, parse_options
from plant.errors import InputError
from plant.rig import load_rig

RIGS = ["flexarm-default", "chula2-default"]


def options(name: str, channel: str) -> dict:
    if name == "sim":
        return {"seed": 3}
    return {"channel": channel, "emulator": {"seed": 3}, "response_timeout_ms": 50}


@pytest.fixture(params=["sim", "canopen"])
def driver_name(request):
    return request.param


def test_builtins_are_registered_through_entry_points():
    assert {"sim", "canopen"} <= set(driver_names())
    assert issubclass(driver_class("sim"), Driver)


def test_unknown_driver_lists_the_installed_ones():
    with pytest.raises(InputError, match=r"driver = 'nope'.*canopen.*sim"):
        driver_class("nope")


def test_options_are_typed_and_closed(driver_name):
    with pytest.raises(OptionsError) as exc:
        parse_options(driver_name, {"bogus": 1})
    assert exc.value.errors[0]["loc"] == ["bogus"]
    assert "bogus" in str(exc.value)


def test_bad_effect_is_refused_before_opening():
    rig = load_rig("flexarm-default")
    with pytest.raises(InputError, match="hub_coulomb_friction"):
        make_driver("sim", rig, {"effects": ["hub_coulomb_friction:torque=-1"]})
    with pytest.raises(InputError, match="nope"):
        make_driver("canopen", rig, {"emulator": {"effects": ["nope:x=1"]}})


def test_unknown_can_interface_is_an_option_error():
    with pytest.raises(OptionsError, match="interface"):
        parse_options("canopen", {"interface": "carrier-pigeon"})


@pytest.mark.parametrize("rig_name", RIGS)
def test_lifecycle_read_write(driver_name, rig_name, channel):
    rig = load_rig(rig_name)
    drv = make_driver(driver_name, rig, options(driver_name, channel))
    assert not drv.is_open and drv.health().state == "closed"
    with drv:
        assert drv.is_open and drv.health().ok
        m = drv.read()
        assert isinstance(m, Measurement) and m.y.shape == (n_outputs(rig),)
        assert m.fresh and m.fault is None
        cmd = Command(np.zeros(n_inputs(rig)))
        if rig.kind == "flexible_arm":
            cmd.u[0] = 0.5
        else:
            cmd.u[:] = [20.0, 5.0, rig.link3.mass * rig.gravity + 10.0]
        drv.write(cmd)
        fresh = 0
        hub_rate = 0.0
        for _ in range(200):
            m2 = drv.read()
            fresh += m2.fresh
            hub_rate += m2.y[1] / 200
            drv.write(cmd)
        assert m2 is m, "read() reuses its Measurement"
        assert fresh >= 190
        if rig.kind == "flexible_arm":
            # positive torque turns the hub positively. Reference: the rigid body, J_T = I_h + rho*A*L^3/3
            # + M*L^2 + J_p = 0.1819 kg m^2 for this rig, theta(T) = tau*T^2/(2 J_T) = 0.055 rad and mean
            # hub rate over [0, T] tau*T/(2 J_T) = 0.275 rad/s at T = 0.2 s (measured 0.058 rad, 0.29 rad/s;
            # tach noise on the mean 0.15/sqrt(200) = 0.011 rad/s). The rate is checked as a mean: the light
            # hub (I_h/J_T = 1.4 %) swings by about +-1 rad/s at the 9.4 Hz mode about that ramp, so a single
            # sample of theta_dot(T) is an arbitrary phase of it (0.04 rad/s converged, 0.14 with 2 pinned-free
            # modes, 0.63 with 2 clamped-free: the old 'theta_dot(T) > 0.5' held only by that truncation error).
            a = rig.arm
            J_T = rig.hub.inertia + a.rho_a * a.length**3 / 3 + rig.tip.mass * a.length**2 + rig.tip.inertia
            T = 200 * rig.sampling.period
            assert m.y[0] > 0.5 * cmd.u[0] * T**2 / (2 * J_T)
            assert hub_rate > 0.5 * cmd.u[0] * T / (2 * J_T)
        else:
            assert m.y[0] > 0.001 and m.y[2] > 0.5 * rig.link3.stroke   # joint 1 turns, the quill rises
    assert not drv.is_open
    drv.close()   # idempotent
    assert drv.health().state == "closed"


@pytest.mark.parametrize("rig_name", RIGS)
def test_canopen_path_reproduces_the_sim_driver(rig_name, channel):
    """Same plant, same noise-free inputs: over CAN the measurements differ only by the codec's quantum."""
    rig = load_rig(rig_name)
    sim = make_driver("sim", rig, {"noise": False})
    can_ = make_driver("canopen", rig, {"channel": channel, "response_timeout_ms": 50,
                                        "emulator": {"noise": False}})
    rng = np.random.default_rng(0)
    n_u = n_inputs(rig)
    lim = np.array([0.8]) if n_u == 1 else np.array([40.0, 10.0, 30.0])
    bias = np.zeros(n_u) if n_u == 1 else np.array([0.0, 0.0, rig.link3.mass * rig.gravity])
    step = {"theta": 2 * np.pi / 16384, "theta_dot": 0.005, "eps": 2.5e-7} if n_u == 1 else None
    with sim, can_:
        # the driver's bring-up SYNC (drivers.canopen: the start of the data-age count) moved the emulated
        # plant by one period at zero command: the reference takes the same step
        sim.read()
        sim.write(Command(np.zeros(n_u)))
        worst = np.zeros(n_outputs(rig))
        for k in range(300):
            a, b = sim.read().y.copy(), can_.read()
            assert b.fresh
            worst = np.maximum(worst, np.abs(a - b.y))
            u = Command(bias + lim * rng.uniform(-1, 1, n_u))
            u.u[:] = np.round(u.u / (0.001096 if n_u == 1 else np.array([0.3, 0.1, 0.5]))) \
                * (0.001096 if n_u == 1 else np.array([0.3, 0.1, 0.5]))   # commands on the CAN grid
            sim.write(u)
            can_.write(u)
    if step is not None:
        assert worst[0] <= step["theta"] * 0.5 + 1e-12
        assert worst[1] <= step["theta_dot"] * 0.5 + 1e-9
        assert (worst[2:] <= step["eps"] * 0.5 + 1e-12).all()
    else:
        assert (worst[:2] <= 2 * np.pi / 2**20 * 0.5 + 1e-12).all() and worst[2] <= 0.5e-6 + 1e-12
        assert (worst[3:5] <= 0.5e-5 + 1e-12).all() and worst[5] <= 0.5e-6 + 1e-12
