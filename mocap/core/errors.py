"""Error and warning types shared by all stages.

Stages raise :class:`MocapValueError` (a ``ValueError``) with a message a user can act
on; readers in :mod:`mocap.io` raise :class:`InputFileError`, which names the file, the
row and the field. The CLI turns both into one line on stderr and exit status 2.
"""

from __future__ import annotations

from pathlib import Path


class MocapValueError(ValueError):
    """Input that a stage cannot work with (too few points, degenerate geometry, ...)."""


class InputFileError(MocapValueError):
    """A problem in an input file, located by file, row and field.

    Parameters
    ----------
    path : path-like
        The file.
    message : str
        What was wrong and what was expected.
    row : int, optional
        1-based line number in the file (the header is line 1), when it applies.
    field : str, optional
        Column or key name, when it applies.
    """

    def __init__(self, path, message: str, *, row: int | None = None, field: str | None = None):
        self.path = Path(path) if path is not None else None
        self.row = row
        self.field = field
        self.detail = message
        where = [str(self.path)] if self.path is not None else []
        if row is not None:
            where.append(f"row {row}")
        if field is not None:
            where.append(f"field '{field}'")
        super().__init__(": ".join([", ".join(where), message]) if where else message)


class MocapWarning(UserWarning):
    """Poor but usable input: the result is computed and the user is told why to doubt it."""
