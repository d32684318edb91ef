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


class OptionError(MocapValueError):
    """A parameter or command-line option that cannot be used, whatever the input files hold
    (``mode = "coupled"`` with ``method = "servo"``): not to be blamed on a data file."""


class MocapWarning(UserWarning):
    """Poor but usable input: the result is computed and the user is told why to doubt it."""


#: errno values that mean "the outputs cannot be written here", and what the user must do.
_WRITE_FAULTS = {
    13: ("not writable (permission denied)", "make it writable (chmod u+w) or run on a copy of the trial"),  # EACCES
    1: ("not writable (operation not permitted)", "make it writable or run on a copy of the trial"),         # EPERM
    30: ("not writable (read-only file system)", "run on a copy of the trial on a writable disk"),           # EROFS
    28: ("full (no space left on the device)", "free some space and run again"),                             # ENOSPC
}


def output_folder_error(exc: OSError) -> InputFileError | None:
    """The one-line error for an output that cannot be written, naming the folder to fix;
    None when ``exc`` is some other OS error."""
    if not getattr(exc, "filename", None):
        return None
    if exc.errno in (17, 20):     # EEXIST, ENOTDIR: a file where an output folder must be
        blocker = _file_in_the_way(Path(exc.filename))
        if blocker is None:
            return None
        return InputFileError(blocker, "output folder not usable: this is a file, not a folder; "
                                       "remove or rename it (outputs go into a folder of this name)")
    if exc.errno not in _WRITE_FAULTS:
        return None
    folder = Path(exc.filename)
    if exc.errno in (1, 13) and folder.is_file():        # an existing file: its own permissions
        return InputFileError(folder, "permission denied: check the permissions of this file")
    while not folder.is_dir() and folder != folder.parent:
        folder = folder.parent
    what, fix = _WRITE_FAULTS[exc.errno]
    return InputFileError(folder, f"folder {what}: {fix}")


def _file_in_the_way(path: Path) -> Path | None:
    """The existing non-folder on the way to ``path`` (``path`` itself for EEXIST from
    ``mkdir``, a parent for ENOTDIR), or None."""
    for p in (path, *path.parents):
        if p.exists() or p.is_symlink():
            return None if p.is_dir() else p
    return None
