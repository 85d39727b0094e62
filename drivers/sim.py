"""``sim``: the physics core's plant as a driver.

Wraps :class:`plant.simulate.Stepper`: ``read()`` returns the spec's sensor
models applied to the true outputs (encoder quantisation, tachometer and
strain noise, spec §1 ``[sensors]``), ``write(u)`` holds u for one rig period
and advances the plant by exactly that period. Physics time therefore moves
one period per loop cycle, whatever the wall clock does: a late cycle delays
the data, it does not change the experiment.

Optional injected effects (spec §3, the CLI form ``"id:param=value"``) make
the simulated rig differ from its nominal model, for demos and teaching::

    {"effects": ["hub_coulomb_friction:torque=0.05"], "seed": 1}

The plant is the rig's nominal structure (``rig.model``, chosen once by
``plant.flexarm.structure``; an ``extra_mode`` effect adds modes to it), the
same model the controllers are designed on and the analysis compares with.

User effects (spec §3.2) are injected the same way once their file's text is
given in ``user_effects``::

    {"user_effects": ["[effect.aero_drag]\nenters = \"hub_torque\" ..."],
     "effects": ["user:aero_drag:c=0.006"]}
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from drivers.base import Command, Driver, DriverError, DriverOptions, Health, Measurement, n_outputs
from plant.rig import Rig


def warm_stepper(rig: Rig, effects, noise: bool) -> None:
    """Run a throw-away plant for one sample so its compiled kernels (numba) are loaded."""
    from plant.simulate import Stepper

    st = Stepper(rig, effects, rng=np.random.default_rng(0), noise=noise)
    st.measure()
    st.apply(0.0 if rig.kind == "flexible_arm" else np.zeros(3))


def _register(rig: Rig, options) -> None:
    """Register the user effects given as TOML texts in the options (InputError naming the bad token)."""
    if not options.user_effects:
        return
    from plant.effects import register_user
    from plant.effects.user import load_effects

    register_user([ue for i, text in enumerate(options.user_effects)
                   for ue in load_effects(text, rig.kind, f"user_effects[{i}]")])


class SimOptions(DriverOptions):
    seed: int | None = Field(None, ge=0, description="noise seed (None: a fresh one each run)")
    noise: bool = Field(True, description="apply the spec's sensor models (quantisation, white noise)")
    effects: list[str] = Field(default_factory=list, max_length=16,
                               description="hidden effects, e.g. 'hub_coulomb_friction:torque=0.05'")
    user_effects: list[str] = Field(default_factory=list, max_length=8,
                                    description="user effect files' TOML texts (spec §3.2); their effects are "
                                                "then injected as 'user:NAME:param=value' in effects")


class SimDriver(Driver):
    """The simulated rig (flexible arm or SCARA) in real time."""

    Options = SimOptions
    summary = "simulated rig: the physics core's plant with the spec's sensor models and optional effects"
    physics_clock = "cycles"   # write() advances the plant by exactly one period

    def __init__(self, rig: Rig, options: SimOptions | None = None):
        super().__init__(rig, options)
        self._m = Measurement(np.zeros(n_outputs(rig)))
        self._stepper = None
        self._arm = rig.kind == "flexible_arm"
        self._writes = 0

    @classmethod
    def check(cls, rig: Rig, options: SimOptions) -> None:
        from plant.simulate import truth_for

        _register(rig, options)
        truth_for(rig, options.effects)  # InputError naming the effect and parameter

    def _open(self) -> None:
        from plant.simulate import Stepper

        _register(self.rig, self.options)
        self._stepper = Stepper(self.rig, self.options.effects, rng=np.random.default_rng(self.options.seed),
                                noise=self.options.noise)
        warm_stepper(self.rig, self.options.effects, self.options.noise)   # kernels loaded before cycle 0

    def _close(self) -> None:
        self._stepper = None

    @property
    def stepper(self):
        """The plant (for tests and the 3D view's true state); None when closed."""
        return self._stepper

    def read(self) -> Measurement:
        s = self._stepper
        if s is None:
            raise DriverError("sim driver: read() before open()")
        np.copyto(self._m.y, s.measure())
        self._m.t = s.t
        return self._m

    def write(self, command: Command) -> None:
        s = self._stepper
        if s is None:
            raise DriverError("sim driver: write() before open()")
        s.apply(float(command.u[0]) if self._arm else command.u)
        self._writes += 1

    def health(self) -> Health:
        if self._stepper is None:
            return Health(False, "closed")
        return Health(True, "open", counters={"cycles": self._writes, "t": self._stepper.t})
