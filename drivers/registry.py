"""Driver lookup through the ``armlab.drivers`` entry-point group.

The built-in drivers are declared in ``pyproject.toml`` like any third-party
one (``sim = "drivers.sim:SimDriver"``), so a lab adds its own driver as a
separate package with one line::

    [project.entry-points."armlab.drivers"]
    mylab = "mylab_driver:MyLabDriver"

Classes are imported only when asked for by name.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any, Mapping

from pydantic import ValidationError

from drivers.base import Driver, DriverOptions
from plant.errors import InputError
from plant.rig import Rig

GROUP = "armlab.drivers"


class OptionsError(InputError):
    """Driver options refused by the driver's options model.

    ``errors`` holds pydantic's error list (``loc``, ``input``, ``msg``) so the
    server can report field, value and rule.
    """

    def __init__(self, driver: str, errors: list[dict[str, Any]]):
        self.driver, self.errors = driver, errors
        parts = [f"{'.'.join(map(str, e['loc'])) or '(options)'} = {e.get('input')!r}: {e['msg']}" for e in errors]
        super().__init__(f"driver {driver!r} options: " + "; ".join(parts))


def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def driver_names() -> list[str]:
    """Names of the installed drivers, sorted."""
    return sorted(_entry_points())


def driver_class(name: str) -> type[Driver]:
    """The driver class registered as ``name`` (imported now)."""
    eps = _entry_points()
    ep = eps.get(name)
    if ep is None:
        raise InputError(f"driver = {name!r}: unknown driver; installed: {', '.join(sorted(eps)) or '(none)'}")
    cls = ep.load()
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise InputError(f"driver {name!r}: entry point {ep.value} is not a drivers.base.Driver subclass")
    return cls


def parse_options(name: str, options: Mapping[str, Any] | None) -> DriverOptions:
    """Validate ``options`` with the driver's options model (raises :class:`OptionsError`)."""
    cls = driver_class(name)
    try:
        return cls.Options.model_validate(dict(options or {}))
    except ValidationError as exc:
        raise OptionsError(name, [
            {"loc": list(e["loc"]), "input": e.get("input"), "msg": e["msg"], "type": e["type"]}
            for e in exc.errors(include_url=False)
        ]) from None


def check_driver(name: str, rig: Rig, options: Mapping[str, Any] | None) -> DriverOptions:
    """Parse the options and let the driver check them against the rig (no I/O)."""
    opts = parse_options(name, options)
    driver_class(name).check(rig, opts)
    return opts


def make_driver(name: str, rig: Rig, options: Mapping[str, Any] | DriverOptions | None = None) -> Driver:
    """A (not yet opened) driver instance."""
    cls = driver_class(name)
    opts = options if isinstance(options, DriverOptions) else parse_options(name, options)
    cls.check(rig, opts)
    return cls(rig, opts)
