"""Where the 3D view's poses come from: live experiments (a tick consumer keeping the newest
row), followed sessions (their pose columns read once from the store) and model ghosts.

Poses: arm [θ, q₁, q₂] (rad, m), SCARA [θ₁, θ₂, d₃] (rad, rad, m).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers import telemetry

FOLLOW_RATE_HZ = 200.0                       # a followed session is kept at this rate


class Feed:
    """Tick consumer of one live experiment: keeps the newest row (for the publisher thread)."""

    def __init__(self, exp: Any):
        self.exp_id, self.kind, self.rig = exp.id, exp.kind, exp.rig
        self.index = telemetry.index(exp.kind)
        self.last: np.ndarray | None = None
        self.ended = False

    def on_rows(self, rows: np.ndarray, first_seq: int, dropped: int) -> None:
        if len(rows):
            self.last = rows[-1].copy()

    def on_event(self, t: float | None, kind: str, payload: Any) -> None:
        pass

    def on_end(self, reason: str, detail: str) -> None:
        self.ended = True


class Track:
    """Time series of a pose, sampled at a time (a followed session, or a ghost)."""

    def __init__(self, t: np.ndarray, states: np.ndarray):
        self.t, self.states = np.asarray(t, float), np.asarray(states, float)

    def at(self, t: float) -> np.ndarray:
        i = int(np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1)) if len(self.t) > 1 else 0
        if len(self.t) < 2:
            return self.states[0]
        t0, t1 = self.t[i - 1], self.t[i]
        a = 0.0 if t1 <= t0 else min(1.0, max(0.0, (t - t0) / (t1 - t0)))
        return (1 - a) * self.states[i - 1] + a * self.states[i]


POSE = {"flexible_arm": ("theta", "q1", "q2"), "scara": ("theta1", "theta2", "d3")}
GHOST = {"flexible_arm": ("theta_hat", "q1_hat", "q2_hat"), "scara": ("sp_theta1", "sp_theta2", "sp_d3")}
GHOST_LABEL = {"flexible_arm": "model (estimator x̂)", "scara": "reference"}


@dataclass(frozen=True)
class Source:
    """Where one rig kind's pose comes from this frame."""

    label: str                      # e.g. "live experiment 3f2a…"
    pose: np.ndarray                # arm [θ, q₁, q₂]; SCARA [θ₁, θ₂, d₃]
    rig: Any = None
    ghost: np.ndarray | None = None
    ghost_label: str = ""
    setpoint: float | None = None   # arm hub-angle setpoint, rad


def load_track(store: Any, session_id: str) -> dict[str, Any]:
    """A session's pose (and ghost) columns at ≤ 200 Hz; blocking (call it in a thread).

    Returns ``kind``, ``rig`` (its name), ``rig_obj`` (the rig file as run, or None), ``pose`` and
    ``ghost`` (:class:`Track`; the ghost is the recorded estimate x̂ for the arm, the reference
    for the SCARA, None when not recorded), ``t_first``, ``t_last`` (s). An imported arm record
    without q gets q̂ = C_ε⁺ε from its strains and rig file (physics-notes §4).
    """
    info = store.get_session(session_id)
    kind = info.get("rig_kind")
    if kind not in POSE:
        raise ValueError(f"session {session_id}: a {kind!r} session has no 3D pose")
    names = list(info.get("channels") or store.channels(session_id))
    want = [c for c in dict.fromkeys(("t",) + POSE[kind] + GHOST[kind] + ("eps1", "eps2", "eps3")) if c in names]
    idx = [names.index(c) for c in want]
    step = max(1, int(round((info.get("rate_hz") or 1000.0) / FOLLOW_RATE_HZ)))
    parts, seen = [], 0
    for block in store.iter_chunks(session_id):          # chunk by chunk: a long session is never all in memory
        parts.append(block[(-seen) % step::step][:, idx])
        seen += len(block)
    if not parts:
        raise ValueError(f"session {session_id}: has no samples")
    data = np.concatenate(parts)
    col = {n: i for i, n in enumerate(want)}
    rig = None
    if info.get("rig_toml"):
        from plant.rig import loads_rig

        rig = loads_rig(info["rig_toml"])
    missing = [c for c in POSE[kind] if c not in col]
    if kind == "flexible_arm" and missing == ["q1", "q2"] and rig is not None \
            and all(f"eps{k}" in col for k in (1, 2, 3)):
        from plant.flexarm.model import arm_model
        from plant.flexarm.strain import q_from_strain, strain_inverse

        q = q_from_strain(data[:, [col["eps1"], col["eps2"], col["eps3"]]], strain_inverse(arm_model(rig).C_eps))
        col.update(q1=data.shape[1], q2=data.shape[1] + 1)
        data, missing = np.column_stack([data, q[:, :2]]), []
    if missing:
        raise ValueError(f"session {session_id}: no {', '.join(missing)} column to draw")
    t = data[:, col["t"]]
    ghost = None
    if all(c in col for c in GHOST[kind]):
        g = data[:, [col[c] for c in GHOST[kind]]]
        ghost = Track(t, g) if np.isfinite(g).all() else None
    return {"kind": kind, "rig": info.get("rig"), "rig_obj": rig, "pose": Track(t, data[:, [col[c] for c in POSE[kind]]]),
            "ghost": ghost, "t_first": float(t[0]), "t_last": float(t[-1])}
