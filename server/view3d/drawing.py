"""Thin adapters from the robot models to scene geometry (no viser here: plain arrays).

* :class:`ArmDrawing` — the bent beam of a flexible-arm rig: u(x, t) = Σ φᵢ(x) qᵢ(t)
  (``plant.flexarm.strain.deflection`` on the model's mode shapes,
  ``plant.flexarm.model.arm_model(rig).modes``), scaled by an exaggeration factor, as
  box-beam vertices in the hub frame, with the gauges and the tip on it.
* :class:`ScaraDrawing` — the SCARA's link frames from ``plant.scara.kinematics.frames``.

Frames: the hub frame turns with θ about z (x along the undeformed beam, y the bending
direction, z up); SCARA link frames as in the kinematics module (modified DH, d₁ = 0).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

BEAM_STATIONS = 41
BEAM_DRAWN_THICKNESS = 0.015                 # m: the real 3 mm would be invisible


def yaw(angle: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``angle`` (rad) about z."""
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ArmDrawing:
    """Geometry of one flexible-arm rig for drawing: the mode shapes at the beam stations.

    ``pose(theta, q, exaggeration)`` → hub orientation, beam vertices (V, 3) in the
    hub frame, gauge and tip positions; the deflection is u(x) = φ(x)ᵀq
    (``plant.flexarm.strain.deflection``), scaled by ``exaggeration``.
    """

    def __init__(self, rig: Any):
        from plant.flexarm.model import arm_model

        self.model = m = arm_model(rig)
        self.rig_name, self.n_modes = rig.name, m.n_modes
        self.length, self.width = m.length, rig.arm.width
        self.x = np.linspace(0.0, m.length, BEAM_STATIONS)
        self.gauges = np.asarray(m.gauge_positions, dtype=float)
        self.points = np.concatenate([self.x, self.gauges])          # (p + k,) m along the beam
        self.dphi = m.modes.shape(self.points, 1)                     # (N, p + k) mode slopes, 1/m
        self.faces = _beam_faces(BEAM_STATIONS)

    def pose(self, theta: float, q: np.ndarray, exaggeration: float) -> dict[str, Any]:
        """θ (rad), q (N,) m → ``hub`` (w, x, y, z), ``vertices`` (4·p, 3) float32 m, ``gauges`` and
        ``tip`` positions, ``gauge_yaw`` (rad), ``tip_deflection`` u(L) (m, not exaggerated)."""
        from plant.flexarm.strain import deflection

        q = np.asarray(q, dtype=float)[: self.n_modes]
        q = np.where(np.isfinite(q), q, 0.0)
        u = exaggeration * deflection(self.model, self.points, q)     # (p + k,) m
        slope = exaggeration * (q @ self.dphi)
        n = BEAM_STATIONS
        ub, sb = u[:n], slope[:n]
        # cross-section: thickness along the beam's normal in the x-y plane, width along z
        nx, ny = -np.sin(np.arctan(sb)), np.cos(np.arctan(sb))
        h, w = BEAM_DRAWN_THICKNESS / 2, self.width / 2
        verts = np.empty((n, 4, 3), dtype=np.float32)
        for j, (a, b) in enumerate(((-h, -w), (h, -w), (h, w), (-h, w))):
            verts[:, j, 0] = self.x + a * nx
            verts[:, j, 1] = ub + a * ny
            verts[:, j, 2] = b
        gauges = [(float(x), float(y), 0.0) for x, y in zip(self.gauges, u[n:])]
        gauge_yaw = [float(math.atan(s)) for s in slope[n:]]
        return {"hub": yaw(float(theta)), "vertices": verts.reshape(-1, 3), "gauges": gauges,
                "gauge_yaw": gauge_yaw, "tip": (float(self.x[-1]), float(ub[-1]), 0.0),
                "tip_deflection": float(ub[-1] / exaggeration) if exaggeration else 0.0}


def _beam_faces(n: int) -> np.ndarray:
    """Triangles of a box beam with 4 vertices per station (``ArmDrawing.pose``)."""
    faces = []
    for i in range(n - 1):
        for j in range(4):
            a, b = 4 * i + j, 4 * i + (j + 1) % 4
            c, d = a + 4, b + 4
            faces += [(a, b, d), (a, d, c)]
    faces += [(0, 2, 1), (0, 3, 2)]
    e = 4 * (n - 1)
    faces += [(e, e + 1, e + 2), (e, e + 2, e + 3)]
    return np.asarray(faces, dtype=np.uint32)


class ScaraDrawing:
    """A thin adapter from ``plant.scara.kinematics.frames`` to the scene's link frames."""

    def __init__(self, rig: Any):
        self.rig = rig
        self.rig_name = rig.name
        self.a1, self.a2, self.stroke = rig.link1.length, rig.link2.length, rig.link3.stroke

    def pose(self, q: np.ndarray) -> dict[str, Any]:
        from plant.scara.kinematics import frames

        q = np.where(np.isfinite(q), q, 0.0)
        f = frames(self.rig, q)
        t1, t12 = float(q[0]), float(q[0] + q[1])
        p2 = _rz(-t1) @ (f["p_joint2"] - f["p_base"])             # link 2's origin in link 1's frame
        p3 = _rz(-t12) @ (f["p_joint3"] - f["p_joint2"])          # the quill axis in link 2's frame
        zq = 0.5 * (f["p_quill_top"][2] + f["p_quill_bottom"][2])
        return {"link1": yaw(t1), "link2_position": p2, "link2": yaw(float(q[1])),
                "quill_position": np.array([p3[0], p3[1], zq]), "tool": f["p_tool"]}
