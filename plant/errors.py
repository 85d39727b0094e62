"""Errors for bad user input (rig files, measurement files, parameters).

Every message names the thing that is wrong (a key, a column, a line), the
value found and the rule it breaks, so a user can fix the file without
reading code. The CLI turns these into one line on stderr and exit status 2;
the server turns them into HTTP 422.
"""

from __future__ import annotations


class InputError(ValueError):
    """A user-supplied file or value is invalid; the message says why."""


class RigError(InputError):
    """A rig file is invalid.

    Attributes
    ----------
    key : dotted key, e.g. ``"arm.length"``
    value : the offending value (``None`` when the key is missing)
    rule : what was expected
    """

    def __init__(self, key: str, value: object, rule: str, source: str | None = None):
        self.key, self.value, self.rule, self.source = key, value, rule, source
        where = f"{source}: " if source else ""
        if value is None:
            msg = f"{where}{key}: missing; {rule}"
        else:
            msg = f"{where}{key} = {value!r}: {rule}"
        super().__init__(msg)


class MeasurementError(InputError):
    """A measurement file is invalid (line and column named when known)."""

    def __init__(self, message: str, line: int | None = None, column: str | None = None,
                 source: str | None = None):
        self.line, self.column, self.source = line, column, source
        parts = [p for p in (source, f"line {line}" if line else None,
                             f"column {column!r}" if column else None) if p]
        super().__init__(f"{', '.join(parts)}: {message}" if parts else message)
