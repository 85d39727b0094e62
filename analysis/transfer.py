"""An :class:`analysis.api.AnalysisResult` sent whole to another process, and back.

The server analyses in a worker process (``server.analysis_jobs``) and keeps
the last results in the web process for the curves and the effect switches.
Plain pickle refuses two things in a result, both taught here rather than
changed where they live:

* the rig's frozen tables (``types.MappingProxyType``, ``plant.rig``): sent as
  dicts, frozen again on arrival;
* the effect signatures (``analysis.signatures``), whose functions are
  closures: a library signature travels by its id, a generic one (a user
  effect's or a plugin's, ``analysis.usersig.generic_signature``) by the
  arguments that build it (``Signature.recipe``).

``dumps(res)`` → bytes, ``loads(bytes)`` → the result; the bytes are
``pickle`` bytes, so ``pickle.loads`` reads them too.
"""

from __future__ import annotations

import io
import pickle
import types
from typing import Any

from analysis.signatures import SIGNATURES
from analysis.signatures.base import Signature


def _frozen(d: dict) -> types.MappingProxyType:
    return types.MappingProxyType(d)


def _library(effect_id: str) -> Signature:
    return SIGNATURES[effect_id]


def _generic(args: tuple) -> Signature:
    from analysis.usersig import generic_signature

    return generic_signature(*args)


class _Pickler(pickle.Pickler):
    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is types.MappingProxyType:
            return _frozen, (dict(obj),)
        if isinstance(obj, Signature):
            if SIGNATURES.get(obj.id) is obj:
                return _library, (obj.id,)
            if obj.recipe is not None:
                return _generic, (obj.recipe,)
        return NotImplemented


def dumps(res: Any) -> bytes:
    """``res`` (an AnalysisResult, or anything holding rigs and signatures) as pickle bytes.

    Raises pickle.PicklingError (or TypeError) for a signature built another way."""
    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(res)
    return buf.getvalue()


def loads(data: bytes) -> Any:
    """The object :func:`dumps` wrote."""
    return pickle.loads(data)
