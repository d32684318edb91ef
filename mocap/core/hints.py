"""Near-miss hints for error messages: ``unknown key 'cutof_hz' (did you mean 'cutoff_hz'?)``."""

from __future__ import annotations

import difflib


def closest(name, options, *, cutoff: float = 0.6) -> str | None:
    """The option nearest to ``name`` by difflib's ratio, or None when none is within ``cutoff``."""
    near = difflib.get_close_matches(str(name), [str(o) for o in options], n=1, cutoff=cutoff)
    return near[0] if near else None


def did_you_mean(name, options, *, cutoff: float = 0.6) -> str:
    """``" (did you mean 'x'?)"`` for the nearest option, or ``""`` when none is near.

    >>> did_you_mean("cutof_hz", ["cutoff_hz", "order"])
    " (did you mean 'cutoff_hz'?)"
    >>> did_you_mean("zzz", ["cutoff_hz"])
    ''
    """
    near = closest(name, options, cutoff=cutoff)
    return f" (did you mean '{near}'?)" if near else ""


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
