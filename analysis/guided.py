"""Guided experiments: for each suspected effect, the run that exposes it best.

Each programme is a timed list of setpoints for a closed-loop run (the server
sends them at their times, then stops the run and analyses it). Why each
exposes its effect:

* friction (Coulomb, viscous) and backlash — slow back-and-forth moves at two
  speeds: long stretches at constant rate show a torque that depends on the
  sign (Coulomb) and on the size (viscous) of θ̇; many reversals show a dead band;
* damping, an extra mode, a tip payload — sharp setpoint steps with quiet
  rests after them: each torque jump rings the beam, each rest shows how the
  ringing decays and at which frequencies;
* sensor delay, amplifier lag, a compliant hub — short sharp steps: the
  timing of the response to a torque edge is what they change;
* torque saturation — large fast steps that ask for more torque than the
  amplifier may deliver;
* gauge offsets — rest first (a bridge offset is a strain reading at rest), then move;
* a tilted base — a slow sweep over a wide range of θ (gravity varies as sin θ).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from plant.errors import InputError
from plant.rig import FlexArmRig, Rig


@dataclass(frozen=True)
class Step:
    t: float                 # s from the start of the run
    setpoint: dict           # the body of PUT /api/experiments/{id}/setpoint (without duration)
    duration: float | None   # s; 0 = a step, None = the quickest smooth move


@dataclass(frozen=True)
class Programme:
    id: str
    effects: tuple[str, ...]
    title: str
    why: str
    controller: str
    duration: float
    steps: tuple[Step, ...] = field(default_factory=tuple)

    def scaled(self, k: float) -> "Programme":
        """The same programme k times faster in time (0 < k ≤ 1 shortens it): same shape, shorter run."""
        if not 0.1 <= k <= 1.0:
            raise InputError(f"time_scale = {k!r}: must be between 0.1 and 1")
        return Programme(self.id, self.effects, self.title, self.why, self.controller, self.duration * k,
                         tuple(Step(st.t * k, st.setpoint, None if st.duration is None else st.duration * k)
                               for st in self.steps))

    def to_json(self) -> dict:
        return {"id": self.id, "effects": list(self.effects), "title": self.title, "why": self.why,
                "controller": self.controller, "duration": self.duration,
                "steps": [{"t": s.t, "setpoint": s.setpoint, "duration": s.duration} for s in self.steps]}


def _arm_programmes(rig: FlexArmRig) -> list[Programme]:
    a = 0.6
    tri = []
    t = 0.5
    for i, leg in enumerate([3.0, 3.0, 1.5, 1.5, 3.0, 3.0, 1.5, 1.5]):  # two speeds
        tri.append(Step(t, {"theta": a if i % 2 == 0 else -a}, leg))
        t += leg + 0.3
    ring = [Step(0.5 + 2.0 * i, {"theta": 0.3 * (1 if i % 2 == 0 else -1)}, 0.0) for i in range(8)]
    pulses = [Step(0.5 + 1.0 * i, {"theta": 0.1 * (i % 2)}, 0.0) for i in range(14)]
    big = [Step(0.5 + 2.5 * i, {"theta": 1.2 * (1 if i % 2 == 0 else -1)}, 0.0) for i in range(6)]
    rest = [Step(4.0, {"theta": 0.5}, 2.0), Step(8.0, {"theta": 0.0}, 2.0)]
    sweep = [Step(0.5, {"theta": -1.4}, 3.0), Step(4.0, {"theta": 1.4}, 6.0), Step(11.0, {"theta": -1.4}, 6.0),
             Step(18.0, {"theta": 0.0}, 2.0)]
    return [
        Programme("slow-triangle", ("hub_coulomb_friction", "hub_viscous_friction", "backlash"),
                  "Slow back-and-forth moves at two speeds",
                  "Long stretches at a constant rate show a torque that steps with the sign of θ̇ (Coulomb "
                  "friction) or grows with it (viscous friction); every reversal crosses a dead band.",
                  "lqr", t + 1.0, tuple(tri)),
        Programme("ring-the-modes", ("modal_damping", "extra_mode", "tip_payload"),
                  "Sharp steps with quiet rests",
                  "Each torque jump rings the beam; each rest shows how fast the ringing decays (damping), at "
                  "which frequencies (a payload lowers them) and whether a mode the model lacks rings too.",
                  "lqr", 17.0, tuple(ring)),
        Programme("short-pulses", ("sensor_delay", "amplifier_lag", "hub_compliance"),
                  "Short sharp steps",
                  "What a delay, a lag or a compliant drive change is the timing of the response to a torque "
                  "edge: many small fast steps give many edges.",
                  "pd", 15.0, tuple(pulses)),
        Programme("large-steps", ("torque_saturation",), "Large fast steps",
                  "Steps this large ask for more torque than a saturating amplifier delivers.",
                  "pd", 16.0, tuple(big)),
        Programme("rest-then-move", ("gauge_offset",), "Rest, then move",
                  "At rest a strain gauge should read zero; what it reads then is its offset.", "lqr", 12.0,
                  tuple(rest)),
        Programme("wide-sweep", ("base_tilt",), "A slow sweep over a wide range",
                  "Gravity on a tilted base pulls with sin θ: it shows only when θ covers a wide range slowly.",
                  "lqr", 21.0, tuple(sweep)),
    ]


def _scara_programmes(rig: Rig) -> list[Programme]:
    tri = []
    t = 0.5
    for i, leg in enumerate([3.0, 3.0, 1.5, 1.5]):
        s = 1 if i % 2 == 0 else -1
        tri.append(Step(t, {"theta1": 0.5 * s, "theta2": 0.4 * s, "d3": 0.2 + 0.1 * s}, leg))
        t += leg + 0.3
    lift = [Step(0.5 + 2.0 * i, {"theta1": 0.3 * (i % 2), "theta2": 0.3 * (i % 2), "d3": 0.1 + 0.3 * (i % 2)}, 1.0)
            for i in range(6)]
    pulses = [Step(0.5 + 1.0 * i, {"theta1": 0.05 * (i % 2), "theta2": 0.05 * (i % 2), "d3": 0.25}, 0.2)
              for i in range(10)]
    return [
        Programme("slow-triangle", ("joint_viscous_friction", "joint_coulomb_friction"),
                  "Slow back-and-forth joint moves at two speeds",
                  "Constant-rate stretches separate a friction that depends on the sign of each joint's rate "
                  "from one that grows with it.", "computed-torque", t + 1.0, tuple(tri)),
        Programme("lift-and-swing", ("payload",), "Lift the quill and swing the arm",
                  "A payload adds weight on joint 3 and inertia on joints 1–2: lifts and swings show both.",
                  "computed-torque", 13.0, tuple(lift)),
        Programme("short-pulses", ("sensor_delay",), "Short quick moves",
                  "A delay shows in the timing of the response to each quick move.", "computed-torque", 11.0,
                  tuple(pulses)),
    ]


def programmes(rig: Rig) -> list[Programme]:
    """The guided programmes for a rig kind."""
    return _arm_programmes(rig) if isinstance(rig, FlexArmRig) else _scara_programmes(rig)


def programme_for(rig: Rig, effect: str | None = None, programme: str | None = None) -> Programme:
    """The programme that best exposes ``effect`` (or the one named ``programme``)."""
    progs = programmes(rig)
    for p in progs:
        if (programme and p.id == programme) or (effect and not programme and effect in p.effects):
            return p
    what = f"programme {programme!r}" if programme else f"effect {effect!r}"
    raise InputError(f"{what}: no guided experiment for a {rig.kind} rig; known: "
                     + ", ".join(f"{p.id} ({', '.join(p.effects)})" for p in progs))
