"""Near-miss hints for error messages: ``unknown key 'cutof_hz' (did you mean 'cutoff_hz'?)``."""

from __future__ import annotations

import difflib


def closest(name, options, *, cutoff: float = 0.6) -> str | None:
    """The option nearest to ``name``: one that differs from it only in case (``cam1`` for
    ``Cam1``, ``CAM1``), else the nearest by difflib's ratio; None when none is within
    ``cutoff``."""
    options = [str(o) for o in options]
    same = [o for o in options if o.lower() == str(name).lower()]
    if same:
        return same[0]
    near = difflib.get_close_matches(str(name), options, n=1, cutoff=cutoff)
    return near[0] if near else None


def did_you_mean(name, options, *, cutoff: float = 0.6) -> str:
    """``" (did you mean 'x'?)"`` for the nearest option, or ``""`` when none is near; an
    option differing only in case says that names are case-sensitive.

    >>> did_you_mean("cutof_hz", ["cutoff_hz", "order"])
    " (did you mean 'cutoff_hz'?)"
    >>> did_you_mean("Cam1", ["cam1", "cam2"])
    " (did you mean 'cam1'? names are case-sensitive)"
    >>> did_you_mean("zzz", ["cutoff_hz"])
    ''
    """
    near = closest(name, options, cutoff=cutoff)
    if near is None:
        return ""
    if near.lower() == str(name).lower():
        return f" (did you mean '{near}'? names are case-sensitive)"
    return f" (did you mean '{near}'?)"


def misspelt_hint(name, found, expected=()) -> str:
    """``" (found 'x': misspelt?)"`` for the column of ``found`` nearest to the missing
    column ``name``, or ``""`` when none is near.

    Only columns that are not themselves ``expected`` are offered: a column the reader
    wants and has (``v_px`` when ``u_px`` is missing) is no misspelling of another one.
    A column differing only in case, or the name without its unit (``u`` or ``X`` for
    ``u_px`` or ``x_m``), is preferred to difflib's nearest.

    >>> misspelt_hint("u_px", ["frame", "u", "v_px"], ["frame", "u_px", "v_px"])
    " (found 'u': misspelt?)"
    >>> misspelt_hint("x_m", ["frame", "X", "y_m", "z_m"], ["frame", "x_m", "y_m", "z_m"])
    " (found 'X': misspelt?)"
    >>> misspelt_hint("x_m", ["frame", "y_m", "z_m"], ["frame", "x_m", "y_m", "z_m"])
    ''
    """
    skip = {str(e) for e in expected}
    candidates = [str(c) for c in found if str(c) not in skip]
    stem = str(name).lower().rsplit("_", 1)[0]
    same = [c for c in candidates if c.lower() == str(name).lower()] or [c for c in candidates if c.lower() == stem]
    near = same[0] if same else closest(name, candidates)
    return f" (found '{near}': misspelt?)" if near else ""


#: Unit endings of column names, as words for a hint.
_UNIT_WORDS = {"px": "pixel", "m": "metre", "mm": "millimetre", "s": "time", "rad": "angle", "n": "force"}


def _unit(column: str) -> str:
    """The unit ending of a column name (``px`` of ``u_px``), ``""`` for none."""
    head, sep, tail = str(column).rpartition("_")
    return tail.lower() if sep and head else ""


def column_hint(name, found, expected=(), *, missing=()) -> str:
    """The hint for a missing column ``name`` of a table with the columns ``found``.

    In this order: a column differing from ``name`` only in case (``" (found 'U_PX': did
    you mean 'u_px'? column names are case-sensitive)"``); the missing columns of
    ``name``'s unit matched, in order, with as many unexpected columns of that unit
    (``x_px, y_px`` for ``u_px, v_px``: ``" (u_px, v_px expected: x_px, y_px look like the
    pixel columns under other names; rename x_px -> u_px, y_px -> v_px)"``); else
    :func:`misspelt_hint`. Columns that are ``expected`` are never offered.

    Parameters
    ----------
    name : str
        The missing column.
    found : sequence of str
        The file's columns.
    expected : sequence of str
        Every column the reader knows.
    missing : sequence of str
        Every required column that is missing (``name`` among them), in the header's order.

    >>> column_hint("u_px", ["frame", "camera", "marker", "x_px", "y_px"],
    ...             ["frame", "camera", "marker", "u_px", "v_px"], missing=["u_px", "v_px"])
    ' (u_px, v_px expected: x_px, y_px look like the pixel columns under other names; rename x_px -> u_px, y_px -> v_px)'
    >>> column_hint("camera", ["frame", "Camera"], ["frame", "camera"], missing=["camera"])
    " (found 'Camera': did you mean 'camera'? column names are case-sensitive)"
    """
    skip = {str(e) for e in expected}
    candidates = [str(c) for c in found if str(c) not in skip]
    same = [c for c in candidates if c.lower() == str(name).lower()]
    if same:
        return f" (found '{same[0]}': did you mean '{name}'? column names are case-sensitive)"
    unit = _unit(name)
    if unit:
        lost = [str(m) for m in missing if _unit(m) == unit] or [str(name)]
        strays = [c for c in candidates if _unit(c) == unit]
        if len(lost) >= 2 and len(strays) == len(lost):
            word = _UNIT_WORDS.get(unit, f"'_{unit}'")
            renames = ", ".join(f"{s} -> {m}" for s, m in zip(strays, lost))
            return (f" ({', '.join(lost)} expected: {', '.join(strays)} look like the {word} columns under other "
                    f"names; rename {renames})")
    return misspelt_hint(name, found, expected)
