"""The nominal model's structure: which mode set and how many modes, chosen once.

Every consumer of the flexible-arm model — ``armlab modes``, ``identify``,
``analyze``, the controllers' design and the simulated driver — builds its
model from ``rig.model`` (``plant.flexarm.model.arm_model``), and
``rig.model`` is decided here, when the rig file is read
(:func:`choose_structure`). A rig file may pin either choice
(``[model] modes = 3``, ``boundary = "clamped-free"``); a key left out, or
set to ``"auto"``, takes the default below.

Why the default basis is ``"pinned-free"`` (physics-notes §1–2). A rig is
driven by a hub torque with the hub free to turn, so what its gauges and
tachometer measure are the *hub-free* modes. The pinned-hub modes (hub
inertia η in the root boundary condition, shifted to the rotating frame) are
the exact eigenfunctions of that problem: with them the linearised model
reproduces the exact continuum frequencies and mode shapes of the hub-free
arm for every number of modes (9.4232, 25.1454, 49.5986 Hz for the spec rig,
to 6 digits). The clamped-free (hub-locked) modes converge to the same
values only from above: with 2 of them the second hub-free mode is 25.72 Hz
instead of 25.145 Hz (+2.3 %), an error that an identification reads as a
wrong rig file. The clamped-free set stays available for a pinned choice
(it is exact for the hub-*locked* frequencies: a braked hub).

Why 2 modes by default: the seed's controllers and estimators are designed
for 2 modes and the spec rig's 3 gauges resolve them with margin; with the
pinned-free basis each of the 2 is exact, so adding modes refines only the
response above the second mode. A rig file asks for more with ``modes``.
"""

from __future__ import annotations

from dataclasses import dataclass

BOUNDARIES = ("clamped-free", "pinned-free")
AUTO = "auto"
DEFAULT_BOUNDARY = "pinned-free"
DEFAULT_MODES = 2
MAX_MODES = 10


@dataclass(frozen=True)
class Structure:
    """The chosen structure.

    modes : number of bending modes N
    boundary : mode set, "pinned-free" or "clamped-free"
    pinned : the keys the rig file fixed (``("modes",)``, ``("boundary",)``, both or none)
    reason : one sentence per choice, for the user
    """

    modes: int
    boundary: str
    pinned: tuple[str, ...]
    reason: str


def choose_structure(modes: int | str | None = None, boundary: str | None = None) -> Structure:
    """The nominal structure for a rig file's ``[model]`` values (None or ``"auto"``: the default).

    Values are validated by the rig reader (``plant.rig``); this decides only
    what a missing or ``"auto"`` value becomes (see the module docstring).
    """
    pinned = []
    why = []
    if modes is None or modes == AUTO:
        n = DEFAULT_MODES
        why.append(f"{n} modes (the default: the seed's controllers' order; each is exact in the pinned-free set)")
    else:
        n = int(modes)
        pinned.append("modes")
        why.append(f"{n} modes (pinned by the rig file)")
    if boundary is None or boundary == AUTO:
        b = DEFAULT_BOUNDARY
        why.append("the pinned-free mode set (the default: the exact hub-free modes of a torque-driven arm, "
                   "so the model's hub-free frequencies equal the continuum's for every mode it has)")
    else:
        b = boundary
        pinned.append("boundary")
        why.append(f"the {b} mode set (pinned by the rig file)"
                   + ("; its hub-free frequencies converge from above with the number of modes"
                      if b == "clamped-free" else ""))
    return Structure(n, b, tuple(pinned), "; ".join(why))


def nominal_structure(rig) -> Structure:
    """The structure of a flexible-arm rig as read (``rig.model``), with its reason.

    ``rig.model`` already holds the choice (the reader calls
    :func:`choose_structure`), so this only restates it.
    """
    opts = rig.model
    pinned = tuple(getattr(opts, "pinned", ()))
    return choose_structure(opts.modes if "modes" in pinned else None,
                            opts.boundary if "boundary" in pinned else None)
