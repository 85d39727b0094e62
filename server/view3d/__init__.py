"""The 3D view: a viser scene of the flexible arm and the SCARA, published from its own thread.

viser has no authentication, so its server binds to loopback only, on
``settings.viser_port`` or the next free port (:attr:`View3D.port` is the port
actually bound); browsers reach it through the lab server (``/viser/``, the
token-checking relay of :mod:`server.routes.viser`). The scene is shared by
every viewer.

Scene tree (paths follow the kinematic tree; ``…/model`` is the translucent
model ghost drawn over the measured pose during replay and analysis)::

    /arm                         base of the flexible arm (world)
    /arm/hub                     rotates by θ about z
    /arm/hub/beam                the beam, bent as u(x) = Σ φᵢ(x) qᵢ × exaggeration
    /arm/hub/beam/gauge1 … k     the strain gauges on the bent beam
    /arm/hub/beam/tip            the tip mass
    /arm/setpoint                a ray at the hub-angle setpoint
    /arm/model, /arm/model/beam, /arm/model/beam/tip    the ghost
    /scara                       base of the SCARA (link plane, d₁ = 0)
    /scara/link1                 rotates by θ₁
    /scara/link1/link2           at a₁, rotates by θ₂
    /scara/link1/link2/quill     at a₂, the quill at height d₃
    /scara/model/link1/link2/quill                      the ghost

Where a pose comes from, per rig kind, newest first: a replay page that
follows a session (:meth:`View3D.follow`, held while its socket is open), else
the newest live experiment of that kind (a tick consumer keeps its last row;
the loop is never touched), else the rest pose. The publisher thread draws at
``rate_hz`` (30 Hz) and sends nothing when nothing moved by more than ``MOVE_TOL``
(1 mrad, 1 mm of drawn tip deflection): viser's client renders on demand, so a
still scene costs the browser nothing.

The ghost: during a replay it is what the session recorded of the model (the
estimator's x̂ for the arm, the reference for the SCARA); an analysis replaces it
with the model's predicted states through :meth:`View3D.set_ghost` (``kind``,
``t``, ``states``, ``session``, ``label``), shown while that session is followed.

Modules: :mod:`~server.view3d.drawing` (beam and SCARA geometry from the plant
models, no viser), :mod:`~server.view3d.sources` (live feeds, session tracks),
:mod:`~server.view3d.scene` (the viser server, scene and publisher thread).

Symbols: θ hub angle (rad), q modal coordinates (m), φᵢ(x) the model's
mass-normalised mode shapes (``plant.flexarm.model.arm_model``), SCARA
q = [θ₁, θ₂, d₃] (rad, rad, m).
"""

from server.view3d.drawing import ArmDrawing, ScaraDrawing
from server.view3d.scene import View3D, open_view3d

__all__ = ["ArmDrawing", "ScaraDrawing", "View3D", "open_view3d"]
