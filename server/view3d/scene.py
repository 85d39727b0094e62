"""The viser scene and its publisher thread (see :mod:`server.view3d`)."""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
import time
from typing import Any

import numpy as np

from server.view3d.drawing import ArmDrawing, ScaraDrawing, yaw
from server.view3d.sources import GHOST_LABEL, POSE, Feed, Source, Track, load_track

log = logging.getLogger(__name__)

ARM_ORIGIN = np.array([0.0, 0.0, 0.35])      # hub centre, m (world)
SCARA_ORIGIN = np.array([2.2, 0.0, 0.6])     # joint 1 in the link plane, m (world)
MOVE_TOL = 1e-3                              # rad or m (drawn): smaller changes are not sent (sensor noise);
                                             # a still arm costs the browsers nothing


class View3D:
    """The viser scene and its publisher thread (see the module docstring).

    Parameters
    ----------
    rigs : name → rig (the server's rigs); the first arm and SCARA are drawn at rest
    port : viser's port (loopback); the next free one if busy
    rate_hz : publisher rate, 30–60 Hz
    """

    def __init__(self, rigs: dict[str, Any], port: int = 8080, rate_hz: float = 30.0):
        if not 1.0 <= rate_hz <= 60.0:
            raise ValueError(f"rate_hz = {rate_hz}: must be in [1, 60]")
        self.rigs, self.rate_hz = rigs, rate_hz
        self.requested_port = port
        self.exaggeration = 10.0
        self._lock = threading.Lock()
        self._feeds: list[Feed] = []
        self._follow: dict[str, Any] | None = None
        self._sessions: dict[str, dict[str, Any]] = {}
        self._ghosts: dict[tuple[str, str], tuple[Track, str]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.server: Any = None
        self.nodes: dict[str, Any] = {}
        self.sources: dict[str, str] = {"flexible_arm": "rest", "scara": "rest"}
        kinds: dict[str, Any] = {}
        for rig in rigs.values():
            kinds.setdefault(rig.kind, rig)
        self._arm = ArmDrawing(kinds["flexible_arm"]) if "flexible_arm" in kinds else None
        self._scara = ScaraDrawing(kinds["scara"]) if "scara" in kinds else None
        self._last: dict[str, Any] = {}

    # ---- lifetime
    def start(self) -> "View3D":
        import rich
        import viser
        from rich.console import Console

        quiet = Console(file=io.StringIO())
        with _swap(rich, "_console", quiet):     # viser prints a banner with its (unprotected) URL
            self.server = viser.ViserServer(host="127.0.0.1", port=self.requested_port, verbose=False)
        self.server.gui.configure_theme(show_logo=False, show_share_button=False)
        self._status = self.server.gui.add_markdown("armlab 3D view")
        self.server.gui.main_panel.minimize()
        self.server.initial_camera.fov = math.radians(35.0)     # viser's 75° distorts a wide frame
        self.server.initial_camera.position = (1.1, -2.9, 2.0)
        self.server.initial_camera.look_at = (1.1, 0.25, 0.45)
        self._build()
        self._thread = threading.Thread(target=self._run, name="view3d-publisher", daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> int | None:
        """The port viser actually bound (loopback), None before ``start``."""
        return None if self.server is None else int(self.server.get_port())

    def close(self) -> None:
        """Stop the publisher, then viser (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self.server is not None:
            import rich
            from rich.console import Console

            with _swap(rich, "_console", Console(file=io.StringIO())):
                self.server.stop()
            self.server = None

    # ---- inputs
    def consumer(self, exp: Any) -> Feed | None:
        """Tick-consumer factory for ``ExperimentManager.consumer_factories``."""
        if exp.kind not in POSE:
            return None
        feed = Feed(exp)
        with self._lock:
            self._feeds = [f for f in self._feeds if not f.ended or f.kind != exp.kind][-8:] + [feed]
        return feed

    def load_session(self, store: Any, session_id: str) -> dict[str, Any]:
        """A session's poses, read once (:func:`~server.view3d.sources.load_track`); blocking."""
        with self._lock:
            if session_id in self._sessions:
                return self._sessions[session_id]
        entry = load_track(store, session_id)
        with self._lock:
            self._sessions = {k: v for k, v in list(self._sessions.items())[-1:]}
            self._sessions[session_id] = entry
        return entry

    def follow(self, session_id: str, kind: str, position: float, speed: float = 1.0, paused: bool = False,
               owner: Any = None) -> None:
        """Draw ``session_id`` (loaded with :meth:`load_session`) at ``position`` (s, session clock),
        moving on at ``speed`` unless ``paused``, until :meth:`unfollow` (by the same ``owner``)."""
        with self._lock:
            self._follow = {"session": session_id, "kind": kind, "position": float(position), "speed": float(speed),
                            "paused": bool(paused), "since": time.monotonic(), "owner": owner}

    def unfollow(self, owner: Any = None) -> None:
        """Back to the live rigs; with ``owner``, only if that owner holds the follow."""
        with self._lock:
            if self._follow is not None and (owner is None or self._follow["owner"] is owner):
                self._follow = None

    def set_ghost(self, kind: str, t: Any, states: Any, *, session: str, label: str = "model") -> None:
        """The translucent model pose drawn over the measured one while ``session`` is followed.

        Parameters
        ----------
        kind : ``"flexible_arm"`` (states (n, 1 + N): θ, q₁…q_N in rad, m) or ``"scara"`` (states (n, 3):
            θ₁, θ₂, d₃ in rad, rad, m)
        t : (n,) session time of each state, s, increasing (n = 1: a fixed pose)
        states : the model's states; None removes this session's ghost (the replay default returns:
            the recorded estimator x̂ for the arm, the reference for the SCARA)
        session : the session the states belong to (the analysis of that session)
        label : shown in the 3D view's status line
        """
        if kind not in POSE:
            raise ValueError(f"kind = {kind!r}: must be one of {', '.join(POSE)}")
        with self._lock:
            if states is None:
                self._ghosts.pop((kind, session), None)
                return
        t, s = np.atleast_1d(np.asarray(t, float)), np.asarray(states, float)
        s = s.reshape(len(t), -1)
        need = 3 if kind == "scara" else 1 + (self._arm.n_modes if self._arm else 2)
        if s.shape[1] < (3 if kind == "scara" else 2) or (len(t) > 1 and np.any(np.diff(t) <= 0)):
            raise ValueError(f"states {s.shape}, t ({len(t)},): need (n, {need}) states on increasing t")
        with self._lock:
            self._ghosts[(kind, session)] = (Track(t, s), label)

    def set_exaggeration(self, factor: float) -> None:
        if not (math.isfinite(factor) and 1.0 <= factor <= 200.0):
            raise ValueError(f"exaggeration = {factor!r}: must be in [1, 200]")
        self.exaggeration = float(factor)

    # ---- scene
    def _add(self, path: str, fn: str, **kw: Any) -> Any:
        if fn != "add_frame":   # no shadows: they cost the browser more than they tell
            kw.setdefault("cast_shadow", False)
            kw.setdefault("receive_shadow", False)
        h = getattr(self.server.scene, fn)(path, **kw)
        self.nodes[path] = h
        return h

    def _build(self) -> None:
        self.server.scene.configure_default_lights(cast_shadow=False)
        self.server.scene.add_grid("/ground", width=4.6, height=2.8, position=(1.1, 0.0, 0.0), cell_size=0.1,
                                   section_size=0.5, shadow_opacity=0.0, cell_color=(225, 228, 232),
                                   section_color=(180, 186, 194))
        if self._arm is not None:
            self._build_arm()
        if self._scara is not None:
            self._build_scara()

    def _build_arm(self) -> None:
        a = self._arm
        self._add("/arm", "add_frame", show_axes=False, position=ARM_ORIGIN)
        self._add("/arm/pedestal", "add_cylinder", radius=0.06, height=ARM_ORIGIN[2] - 0.04,
                  color=(120, 120, 130), position=(0, 0, -(ARM_ORIGIN[2] + 0.04) / 2))
        self._add("/arm/hub", "add_frame", show_axes=False)
        self._add("/arm/hub/disc", "add_cylinder", radius=0.045, height=0.08, color=(60, 60, 70))
        self._add("/arm/hub/marker", "add_box", dimensions=(0.06, 0.012, 0.012), color=(240, 240, 240),
                  position=(0.03, 0.0, 0.046))
        p = a.pose(0.0, np.zeros(a.n_modes), self.exaggeration)
        self._add("/arm/hub/beam", "add_mesh_simple", vertices=p["vertices"], faces=a.faces,
                  color=(176, 190, 205), side="double")
        for k, g in enumerate(p["gauges"], 1):
            self._add(f"/arm/hub/beam/gauge{k}", "add_box", dimensions=(0.03, 0.012, 0.03),
                      color=(230, 160, 20), position=g)
        self._add("/arm/hub/beam/tip", "add_box", dimensions=(0.035, 0.03, 0.06), color=(200, 40, 40),
                  position=p["tip"])
        self._add("/arm/setpoint", "add_frame", show_axes=False, visible=False)
        self._add("/arm/setpoint/ray", "add_box", dimensions=(a.length, 0.004, 0.004), color=(40, 160, 60),
                  position=(a.length / 2, 0.0, -0.04))
        self._add("/arm/model", "add_frame", show_axes=False, visible=False)
        self._add("/arm/model/beam", "add_mesh_simple", vertices=p["vertices"], faces=a.faces,
                  color=(80, 140, 255), opacity=0.35, side="double")
        self._add("/arm/model/beam/tip", "add_box", dimensions=(0.035, 0.03, 0.06), color=(80, 140, 255),
                  opacity=0.35, position=p["tip"])

    def _build_scara(self) -> None:
        c = self._scara
        self._add("/scara", "add_frame", show_axes=False, position=SCARA_ORIGIN)
        self._add("/scara/column", "add_cylinder", radius=0.08, height=SCARA_ORIGIN[2],
                  color=(120, 120, 130), position=(0, 0, -SCARA_ORIGIN[2] / 2))
        for root, color, opacity in (("/scara", (235, 140, 40), None), ("/scara/model", (80, 140, 255), 0.35)):
            if root != "/scara":
                self._add(root, "add_frame", show_axes=False, visible=False)
            self._add(f"{root}/link1", "add_frame", show_axes=False)
            self._add(f"{root}/link1/body", "add_box", dimensions=(c.a1, 0.09, 0.06), color=color,
                      opacity=opacity, position=(c.a1 / 2, 0.0, 0.0))
            self._add(f"{root}/link1/link2", "add_frame", show_axes=False, position=(c.a1, 0.0, 0.0))
            self._add(f"{root}/link1/link2/body", "add_box", dimensions=(c.a2, 0.07, 0.05), color=color,
                      opacity=opacity, position=(c.a2 / 2, 0.0, 0.06))
            self._add(f"{root}/link1/link2/quill", "add_cylinder", radius=0.02, height=c.stroke,
                      color=(90, 90, 100) if opacity is None else color, opacity=opacity,
                      position=(c.a2, 0.0, c.stroke / 2))

    # ---- publisher thread
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.publish()
            except Exception:   # the 3D view must never take the server down; log and go on
                log.exception("3D view: publishing a frame failed")
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:
                next_t, delay = time.monotonic(), 0.0
            self._stop.wait(max(0.0, delay))

    def _sources(self) -> dict[str, Source]:
        """kind → this frame's :class:`Source`, chosen as the module docstring says."""
        out: dict[str, Source] = {}
        now = time.monotonic()
        with self._lock:
            fol = self._follow
            feeds = list(self._feeds)
            if fol is not None and fol["session"] in self._sessions:
                entry = self._sessions[fol["session"]]
                pos = fol["position"] + (0.0 if fol["paused"] else fol["speed"] * (now - fol["since"]))
                pos = min(max(pos, entry["t_first"]), entry["t_last"])
                ghost, glabel = self._ghosts.get((entry["kind"], fol["session"]),
                                                 (entry["ghost"], GHOST_LABEL[entry["kind"]]))
                out[entry["kind"]] = Source(f"replay of session {fol['session'][:8]} at t = {pos:.2f} s",
                                            entry["pose"].at(pos), entry["rig_obj"] or self.rigs.get(entry["rig"]),
                                            None if ghost is None else ghost.at(pos), glabel)
        for f in reversed(feeds):
            if f.kind in out or f.last is None:
                continue
            row = f.last
            sp = float(row[f.index["setpoint"]]) if f.kind == "flexible_arm" else None
            out[f.kind] = Source(f"{'live' if not f.ended else 'last pose of'} experiment {f.exp_id}",
                                 row[[f.index[c] for c in POSE[f.kind]]], f.rig,
                                 setpoint=sp if sp is not None and math.isfinite(sp) else None)
        return out

    def publish(self) -> None:
        """Draw one frame (the publisher thread calls this at ``rate_hz``; tests may call it)."""
        if self.server is None:
            return
        src = self._sources()
        ex = self.exaggeration
        updates: list[tuple[Any, str, Any]] = []
        status = []
        if self._arm is not None and "flexible_arm" in src:
            updates += self._arm_updates(src["flexible_arm"], ex)
            status.append(_status_line("arm", src["flexible_arm"]))
        if self._scara is not None and "scara" in src:
            updates += self._scara_updates(src["scara"])
            status.append(_status_line("SCARA", src["scara"]))
        text = "  \n".join(status) or "armlab 3D view: no experiment yet"
        if not updates and text == self._last.get("status"):
            return
        with self.server.atomic():
            for handle, attr, value in updates:
                if attr == "visible" and handle.visible == value:
                    continue
                setattr(handle, attr, value)
            if text != self._last.get("status"):
                self._last["status"] = text
                self._status.content = text
        self.frames += 1
        self.sources = {k: v.label for k, v in src.items()}

    def _arm_updates(self, src: Source, ex: float) -> list[tuple[Any, str, Any]]:
        if src.rig is not None and src.rig.kind == "flexible_arm" and src.rig.name != self._arm.rig_name:
            self._rebuild_arm(src.rig)
        ghost = src.ghost
        p = self._arm.pose(src.pose[0], src.pose[1:], ex)
        gp = None if ghost is None else self._arm.pose(ghost[0], ghost[1:], ex)
        key = (float(src.pose[0]), p["tip"][1], None if gp is None else (float(ghost[0]), gp["tip"][1]), ex,
               src.setpoint)
        if not _moved(self._last.get("arm"), key):
            return []
        self._last["arm"] = key
        n = self.nodes
        out = [(n["/arm/hub"], "wxyz", p["hub"]), (n["/arm/hub/beam"], "vertices", p["vertices"]),
               (n["/arm/hub/beam/tip"], "position", p["tip"])]
        for k, (g, gy) in enumerate(zip(p["gauges"], p["gauge_yaw"]), 1):
            out += [(n[f"/arm/hub/beam/gauge{k}"], "position", g), (n[f"/arm/hub/beam/gauge{k}"], "wxyz", yaw(gy))]
        out.append((n["/arm/model"], "visible", ghost is not None))
        if gp is not None:
            out += [(n["/arm/model"], "wxyz", gp["hub"]), (n["/arm/model/beam"], "vertices", gp["vertices"]),
                    (n["/arm/model/beam/tip"], "position", gp["tip"])]
        out.append((n["/arm/setpoint"], "visible", src.setpoint is not None))
        if src.setpoint is not None:
            out.append((n["/arm/setpoint"], "wxyz", yaw(src.setpoint)))
        return out

    def _scara_updates(self, src: Source) -> list[tuple[Any, str, Any]]:
        ghost = src.ghost
        key = (tuple(map(float, src.pose[:3])), None if ghost is None else tuple(map(float, ghost[:3])))
        if not _moved(self._last.get("scara"), key):
            return []
        self._last["scara"] = key
        n, out = self.nodes, []
        for root, q in (("/scara", src.pose), ("/scara/model", ghost)):
            if q is None:
                continue
            p = self._scara.pose(np.asarray(q[:3], float))
            out += [(n[f"{root}/link1"], "wxyz", p["link1"]),
                    (n[f"{root}/link1/link2"], "position", p["link2_position"]),
                    (n[f"{root}/link1/link2"], "wxyz", p["link2"]),
                    (n[f"{root}/link1/link2/quill"], "position", p["quill_position"])]
        out.append((n["/scara/model"], "visible", ghost is not None))
        return out

    def _rebuild_arm(self, rig: Any) -> None:
        """Another arm rig (another beam, other gauges): draw its nodes afresh."""
        for path in [p for p in self.nodes if p.startswith("/arm/")]:
            del self.nodes[path]                # removed with their parent
        self.nodes.pop("/arm").remove()
        self._arm = ArmDrawing(rig)
        self._last.pop("arm", None)
        self._build_arm()

    # ---- state, for the REST API and the tests
    def snapshot(self, nodes: bool = True) -> dict[str, Any]:
        """The scene as viser holds it: every node's pose, the beam's drawn tip, the sources."""
        out: dict[str, Any] = {}
        for path, h in list(self.nodes.items()) if nodes else ():
            d = {"position": [round(float(v), 6) for v in h.position],
                 "wxyz": [round(float(v), 6) for v in h.wxyz], "visible": bool(h.visible)}
            if path.endswith("/beam"):
                v = np.asarray(h.vertices, float).reshape(-1, 4, 3)
                d["tip_drawn"] = [round(float(x), 6) for x in v[-1].mean(axis=0)]
            out[path] = d
        with self._lock:
            fol = {k: v for k, v in self._follow.items() if k not in ("owner", "since")} if self._follow else None
        return {"port": self.port, "rate_hz": self.rate_hz, "frames": self.frames, "exaggeration": self.exaggeration,
                "sources": dict(self.sources), "follow": fol, "nodes": out,
                "clients": len(self.server.get_clients()) if self.server is not None else 0}


def _moved(old: Any, new: Any, tol: float = MOVE_TOL) -> bool:
    """Whether a pose key (nested tuples of numbers, None) changed by more than ``tol`` anywhere."""
    if type(old) is not type(new):
        return True
    if isinstance(new, tuple):
        return len(old) != len(new) or any(_moved(a, b, tol) for a, b in zip(old, new))
    if isinstance(new, float):
        return not abs(new - old) <= tol
    return old != new


def _status_line(name: str, src: Source) -> str:
    return f"**{name}**: {src.label}" + (f"; translucent: {src.ghost_label}" if src.ghost is not None else "")


@contextlib.contextmanager
def _swap(obj: Any, name: str, value: Any):
    old = getattr(obj, name, None)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, old)


def open_view3d(settings: Any, rigs: dict[str, Any]) -> View3D | None:
    """Start the 3D view on ``settings.viser_port`` (None, logged, when viser cannot start)."""
    try:
        return View3D(rigs, settings.viser_port).start()
    except Exception:
        log.exception("the 3D view could not start; the dashboard runs without it")
        return None
