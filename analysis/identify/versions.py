"""Rig-file versions on disk: accepted corrections make a new version, nothing is overwritten.

Layout under a root directory (the server uses ``ARMLAB_DATA_DIR/rigs``)::

    <name>.<digest>.toml    the canonical rig text (``plant.rig.dumps_rig``), digest = ``rig_digest``
    <name>.<digest>.json    metadata: parent digest, created_at, note, updates, source (session, proposal)
    <name>.current          the digest of the version in use

A version is content-addressed: the same rig always has the same digest, so
storing it twice changes nothing. Sessions keep their own ``rig_toml`` and
``rig_digest`` (``sessions.store``); making a new version never touches them,
so an old session still names the rig version it ran with. Writes go through
a temporary file and ``os.replace`` (atomic on one file system).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from dataclasses import fields, is_dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

from plant.effects.user import RIG_TABLE, UserEffect, check_on_rig, effect_table, rig_effects
from plant.errors import InputError
from plant.rig import Rig, dumps_rig, loads_rig, parse_rig, rig_digest, rig_to_dict, with_values

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
_DIGEST = re.compile(r"^[0-9a-f]{16}$")


class VersionNotFound(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        raise InputError(f"rig name {name!r}: must be 1–100 letters, digits, '.', '_' or '-' (a file name)")
    return name


def _write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def known_keys(rig: Rig) -> set[str]:
    """Dotted keys a correction may set: the typed model's fields and the keys the file already has."""
    keys = {f"{sec}.{k}" for sec, tab in rig_to_dict(rig).items() if isinstance(tab, dict) for k in tab}
    for f in fields(rig):
        v = getattr(rig, f.name)
        if is_dataclass(v):
            keys |= {f"{f.name}.{g.name}" for g in fields(v)}
    return keys - {"rig.name", "rig.kind"}


class RigVersions:
    """The version store under ``root`` (created on first write)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def _paths(self, name: str, digest: str) -> tuple[Path, Path]:
        base = self.root / f"{_check_name(name)}.{digest}"
        return base.with_name(base.name + ".toml"), base.with_name(base.name + ".json")

    def add(self, rig: Rig, *, parent: str | None = None, note: str = "", updates: Mapping[str, Any] | None = None,
            source: Mapping[str, Any] | None = None, make_current: bool = True) -> dict[str, Any]:
        """Store ``rig`` (if new) and return its metadata; optionally make it the current version."""
        self.root.mkdir(parents=True, exist_ok=True)
        digest = rig_digest(rig)
        toml_path, meta_path = self._paths(rig.name, digest)
        if meta_path.exists():
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        else:
            meta = {"name": rig.name, "digest": digest, "parent": parent,
                    "created_at": datetime.now(timezone.utc).isoformat(), "note": note,
                    "updates": dict(updates or {}), "source": dict(source or {})}
            _write(toml_path, dumps_rig(rig))
            _write(meta_path, json.dumps(meta, indent=1, default=str))
        if make_current:
            _write(self.root / f"{rig.name}.current", digest + "\n")
        return {**meta, "current": self.current_digest(rig.name) == digest}

    def current_digest(self, name: str) -> str | None:
        p = self.root / f"{_check_name(name)}.current"
        try:
            d = p.read_text(encoding="utf-8").strip()
        except FileNotFoundError:
            return None
        return d if _DIGEST.match(d) else None

    def get(self, name: str, digest: str) -> tuple[Rig, dict[str, Any]]:
        """(rig, metadata) of one version; VersionNotFound if it is not stored."""
        if not isinstance(digest, str) or not _DIGEST.match(digest):
            raise VersionNotFound(f"rig version {digest!r}: not a digest (16 hex digits)")
        toml_path, meta_path = self._paths(name, digest)
        if not toml_path.exists():
            raise VersionNotFound(f"no version {digest} of rig {name!r}")
        rig = loads_rig(toml_path.read_text(encoding="utf-8"), source=str(toml_path))
        meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.exists() else {"digest": digest}
        return rig, {**meta, "current": self.current_digest(name) == digest}

    def current(self, name: str) -> tuple[Rig, dict[str, Any]] | None:
        d = self.current_digest(name)
        return self.get(name, d) if d else None

    def list(self, name: str) -> list[dict[str, Any]]:
        """Metadata of every stored version of ``name``, newest first."""
        _check_name(name)
        cur = self.current_digest(name)
        out = []
        for p in self.root.glob(f"{name}.*.json") if self.root.exists() else ():
            digest = p.name[len(name) + 1:-5]
            if _DIGEST.match(digest):
                meta = json.loads(p.read_text(encoding="utf-8"))
                out.append({**meta, "current": digest == cur})
        return sorted(out, key=lambda m: m.get("created_at", ""), reverse=True)

    def accept(self, base: Rig, updates: Mapping[str, Any], *, note: str = "",
               source: Mapping[str, Any] | None = None, effects: list[UserEffect] = ()) -> tuple[Rig, dict[str, Any]]:
        """A new version: ``base`` with the dotted-key ``updates`` (validated) and the user ``effects``
        (spec §3.2, stored as its ``[effect.NAME]`` tables, replacing those of the same name), made current.

        The base is stored too (without becoming current) so the new version's
        parent can always be read back.
        """
        if not updates and not effects:
            raise InputError("updates: empty; name at least one dotted key to change (e.g. 'tip.mass') "
                             "or a user effect to store")
        for key in updates:
            if key not in known_keys(base):
                raise InputError(f"updates: {key!r} is not a key of this rig file's model "
                                 f"(a typo would become an unused extra key); e.g. 'tip.mass', 'hub.inertia'")
        new = with_values(base, dict(updates)) if updates else base
        if effects:
            new = with_effects(new, effects)
        if new.name != base.name:
            raise InputError(f"updates: rig.name cannot change in a new version ({base.name!r} → {new.name!r})")
        parent = self.add(base, make_current=False, note="base of an accepted correction")
        meta = self.add(new, parent=parent["digest"], note=note,
                        updates={**updates, **{f"{RIG_TABLE}.{e.name}": effect_table(e) for e in effects}},
                        source=source)
        return new, meta


def with_effects(rig: Rig, effects: list[UserEffect]) -> Rig:
    """``rig`` with these user effects in its ``[effect.NAME]`` tables (same name: replaced), checked on it."""
    for ue in effects:
        check_on_rig(ue, rig)
    doc = rig_to_dict(rig)
    tables = dict(doc.get(RIG_TABLE) or {})
    tables.update({ue.name: effect_table(ue) for ue in effects})
    doc[RIG_TABLE] = tables
    new = parse_rig(doc)
    rig_effects(new)  # what is stored loads again
    return new
