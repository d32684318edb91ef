"""The declared kind of every parameter that a file may set, and the one check of a value against it.

Every parameter of a pipeline stage, whether it comes from a pipeline file or from a trial's
``trial.toml`` (``[gaps]``, ``[lowpass]``, ``[sar]``, ``[dynamics]``, ``[metrics]``), and every
key of trial.toml is checked by :func:`check_value` against a declared kind, so that a
string where a number belongs (``max_gap_s = "0.2"``) is refused in one line naming the file
and the field, wherever it is written.

A kind is a string: one base kind, or alternatives joined by ``|``. Alternatives are base
kinds, quoted literal strings (``"auto"``), ``true`` / ``false``, or ``list(...)`` for a
list whose every item matches the kinds inside (``list("csv"|"mat")``). Base kinds:

=============== ===============================================================
number          a finite number (``true`` is not 1; ``inf`` and ``nan`` refused)
positive        a finite number > 0
non-negative    a finite number >= 0
threshold       a number > 0, ``inf`` allowed (no threshold)
int             a whole number >= 1 (``4.0`` too: TOML writes some whole numbers so)
bool            true or false
str             a string
names           a non-empty list of distinct non-empty strings
empty           an empty list (where a stage takes "none" so)
table           a TOML table
vector3         [x, y, z]: three finite numbers
matrix3         a 3 x 3 list of lists of finite numbers
any             anything (checked where it is used)
=============== ===============================================================
"""

from __future__ import annotations

import math

from .errors import InputFileError
from .robots import METHODS, MODES

_DESCRIPTIONS = {
    "number": "a finite number",
    "positive": "a finite positive number",
    "non-negative": "a finite number >= 0",
    "threshold": "a positive number (or inf)",
    "int": "a positive whole number",
    "bool": "true or false",
    "str": "a string",
    "names": "a list of names",
    "empty": "an empty list",
    "table": "a table",
    "vector3": "[x, y, z] (three finite numbers)",
    "matrix3": "a 3 x 3 list of numbers",
    "any": "any value",
}


def _choices(*values) -> str:
    return "|".join(f'"{v}"' for v in values)


#: Stage name -> {parameter: kind}, for every keyword parameter of every step of
#: :data:`mocap.pipeline.registry.STEPS` (a test checks that none is left out).
STEP_PARAMETERS = {
    "triangulate": {"weighting": _choices("depth", "none"), "reject_outliers": "bool",
                    "outlier_threshold_px": "positive", "gross_error_px": "threshold", "uncertainty": "bool",
                    "pixel_sd_px": "positive|list(positive)|" + _choices("trial", "residuals", "calibration")},
    "reconstruct": {"enabled": "bool", "markers": "names", "max_residual_sd": "positive", "max_trocar_sd": "positive",
                    "miss_sd_m": '"measured"|non-negative'},
    "fill": {"max_gap_s": "non-negative", "order": "int", "neighbours": "int", "uncertainty": "bool"},
    "lowpass": {"cutoff_hz": 'positive|"auto"', "order": "int", "dual_pass_correction": "bool",
                "short_segments": _choices("drop", "keep", "error")},
    "derivatives": {},
    "write_kinematics": {},
    "shaft_check": {"markers": "names"},
    "rcm": {"trocar": _choices("trial", "estimate") + "|vector3", "frame": '"auto"|"data"|matrix3', "up": "vector3",
            "max_phi2_deg": "positive", "min_s3_m": "non-negative", "min_excursion_deg": "non-negative",
            "drift_window_s": "non-negative", "limits": "table", "robot": "str", "max_trocar_miss_m": "positive"},
    "export": {"formats": f"list({_choices('csv', 'mat', 'mot')})|empty", "nan_policy": _choices("drop", "keep", "error"),
               "mat_compression": "bool"},
    "sar": {"length_m": "positive", "mass_kg": "positive", "com_m": "number", "tip_force_n": "vector3",
            "quasi_static_ratio": "positive", "rotation_sar_lab": "matrix3", "p_home_m": '"mean"|vector3'},
    "export_markers": {"formats": f"list({_choices('c3d', 'trc')})|empty", "units": _choices("mm", "cm", "m")},
    "metrics": {"idle_threshold_m_s": "positive", "peak_prominence_m_s": "positive", "marker": "str",
                "markers": "names|empty"},
    "dynamics": {"robot": "str", "mode": _choices(*MODES), "method": _choices(*METHODS), "simulate": "bool",
                 "gaps": _choices("bridge", "error"), "gravity_lab_m_s2": "vector3", "servo_rate_hz": "positive",
                 "reference": _choices("samples", "smoothed")},
    "report": {"formats": f"list({_choices('png', 'html')})|empty", "figure_process": '"auto"|true|false'},
}


def _split(kind: str) -> list:
    """The alternatives of a kind, splitting on ``|`` outside ``list(...)``."""
    parts, depth, cur = [], 0, ""
    for ch in kind:
        if ch == "|" and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        depth += (ch == "(") - (ch == ")")
        cur += ch
    return parts + [cur]


def describe(kind: str) -> str:
    """What a kind accepts, in words: ``a finite positive number or "auto"``."""
    words = []
    for alt in _split(kind):
        if alt.startswith("list(") and alt.endswith(")"):
            words.append(f"a list of {describe(alt[5:-1]).replace(' or ', ', ')}")
        elif alt.startswith('"') or alt in ("true", "false"):
            words.append(alt)
        else:
            words.append(_DESCRIPTIONS[alt])
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v) -> bool:
    return _is_number(v) and math.isfinite(v)


def _matches(value, alt: str) -> bool:
    if alt.startswith("list(") and alt.endswith(")"):
        inner = _split(alt[5:-1])
        return isinstance(value, list) and bool(value) and all(any(_matches(v, a) for a in inner) for v in value)
    if alt.startswith('"'):
        return isinstance(value, str) and value == alt[1:-1]
    if alt in ("true", "false"):
        return value is (alt == "true")
    if alt == "number":
        return _finite(value)
    if alt == "positive":
        return _finite(value) and value > 0
    if alt == "non-negative":
        return _finite(value) and value >= 0
    if alt == "threshold":
        return _is_number(value) and not math.isnan(value) and value > 0
    if alt == "int":
        whole = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        return whole and not isinstance(value, bool) and value >= 1
    if alt == "bool":
        return isinstance(value, bool)
    if alt == "str":
        return isinstance(value, str)
    if alt == "names":
        return (isinstance(value, list) and bool(value) and all(isinstance(v, str) and v for v in value)
                and len(set(value)) == len(value))
    if alt == "table":
        return isinstance(value, dict)
    if alt == "empty":
        return value == [] and isinstance(value, list)
    if alt == "vector3":
        return isinstance(value, list) and len(value) == 3 and all(_finite(v) for v in value)
    if alt == "matrix3":
        return (isinstance(value, list) and len(value) == 3
                and all(isinstance(r, list) and len(r) == 3 and all(_finite(v) for v in r) for r in value))
    if alt == "any":
        return True
    raise AssertionError(f"unknown kind {alt!r}")


def check_value(value, kind: str, path, field: str):
    """``value`` if it is of the declared ``kind``, else an InputFileError naming ``path`` and ``field``.

    Parameters
    ----------
    value : object
        As parsed from TOML.
    kind : str
        A declared kind (module docstring), e.g. ``"non-negative"`` or ``'positive|"auto"'``.
    path : path-like
        The file the value comes from (a pipeline file or trial.toml).
    field : str
        Where in the file: ``gaps.max_gap_s``, ``stages[1].max_gap_s``.

    Returns
    -------
    object
        The value; numbers of a numeric kind as float, ``int`` as int, ``names`` as a tuple.

    Raises
    ------
    InputFileError
        ``<path>, field '<field>': expected <what the kind accepts>, got <value>``.
    """
    alts = _split(kind)
    hit = next((a for a in alts if _matches(value, a)), None)
    if hit is None:
        if alts == ["names"] and isinstance(value, list) and len(set(map(repr, value))) != len(value):
            raise InputFileError(path, f"names listed twice in {value!r}", field=field)
        raise InputFileError(path, f"expected {describe(kind)}, got {value!r}", field=field)
    if hit in ("number", "positive", "non-negative", "threshold"):
        return float(value)
    if hit == "names":
        return tuple(value)
    if hit == "int":
        return int(value)
    return value
