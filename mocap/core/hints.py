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
