"""Motor catalogues for ``mocap study --motors MOTORS.toml`` (docs/study.md, docs/formats.md).

::

    format = "mocap.motors/1"
    [[joints.phi1.candidates]]
    name = "maxon-like 60 W, 1:100"
    mass_kg = 0.52
    drive = { gear_ratio = 100.0, efficiency = 0.85 }
    motor = { torque_constant_nm_a = 0.06, resistance_ohm = 0.8, inductance_h = 1.2e-3,
              rotor_inertia_kgm2 = 4e-5, viscous_friction_nms_rad = 1e-5 }
    ratings = { voltage_v = 24.0, continuous_torque_nm = 0.4, peak_torque_nm = 1.2,
                max_speed_rad_s = 314.16 }

Every key is required (ratings on the motor side, SI units); an unknown key, a missing
one or a value of the wrong kind is one line naming the file and the field
(``joints.phi1.candidates[2].ratings.voltage_v``).
"""

from __future__ import annotations

import math
from pathlib import Path

from ..core.errors import InputFileError
from ..core.hints import did_you_mean
from ..core.robots import Drive, DriveCandidate, MotorParams, Ratings
from .toml import read_toml

FORMAT = "mocap.motors/1"
#: Each candidate's tables and their keys (all required).
CANDIDATE_KEYS = {
    "drive": ("gear_ratio", "efficiency"),
    "motor": ("torque_constant_nm_a", "resistance_ohm", "inductance_h", "rotor_inertia_kgm2",
              "viscous_friction_nms_rad"),
    "ratings": ("voltage_v", "continuous_torque_nm", "peak_torque_nm", "max_speed_rad_s"),
}


def _number(v, path, fld, *, positive=True):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputFileError(path, f"expected a number, got {v!r}", field=fld)
    x = float(v)
    if not math.isfinite(x):
        raise InputFileError(path, f"expected a finite number, got {v!r}", field=fld)
    if (positive and not x > 0) or x < 0:
        raise InputFileError(path, f"expected a number {'> 0' if positive else '>= 0'}, got {v!r}", field=fld)
    return x


def _unknown(table, allowed, path, where):
    for k in table:
        if k not in allowed:
            raise InputFileError(path, f"unknown key{did_you_mean(k, allowed)}; expected {', '.join(allowed)}",
                                 field=f"{where}.{k}" if where else k)


def read_motor_catalogue(path, joints=None) -> dict:
    """Read and check a ``MOTORS.toml`` catalogue.

    Parameters
    ----------
    path : path-like
    joints : sequence of str, optional
        The robot's actuated joints: a catalogue joint not among them is an error (with a
        near-miss hint).

    Returns
    -------
    dict
        joint name -> list of :class:`mocap.core.robots.DriveCandidate`, in the file's order.

    Raises
    ------
    InputFileError
        Not TOML, a wrong ``format``, an unknown, missing or ill-typed key, two candidates of
        one joint with the same name.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "motor catalogue not found")
    doc = read_toml(path)
    _unknown(doc, ("format", "joints"), path, "")
    if doc.get("format") != FORMAT:
        raise InputFileError(path, f"expected format = \"{FORMAT}\", got {doc.get('format')!r}", field="format")
    table = doc.get("joints")
    if not isinstance(table, dict) or not table:
        raise InputFileError(path, "expected [[joints.<joint>.candidates]] tables, one per candidate drive",
                             field="joints")
    out = {}
    for jname, jt in table.items():
        where = f"joints.{jname}"
        if joints is not None and jname not in joints:
            raise InputFileError(path, f"the robot has no driven joint {jname!r}{did_you_mean(jname, list(joints))}; "
                                       f"its driven joints: {', '.join(joints)}", field=where)
        if not isinstance(jt, dict):
            raise InputFileError(path, "expected a table holding [[...candidates]]", field=where)
        _unknown(jt, ("candidates",), path, where)
        cands = jt.get("candidates")
        if not isinstance(cands, list) or not cands or not all(isinstance(c, dict) for c in cands):
            raise InputFileError(path, "expected one or more [[joints.<joint>.candidates]] tables",
                                 field=f"{where}.candidates")
        seen = set()
        out[jname] = []
        for i, c in enumerate(cands, 1):
            cw = f"{where}.candidates[{i}]"
            _unknown(c, ("name", "mass_kg", *CANDIDATE_KEYS), path, cw)
            name = c.get("name")
            if not isinstance(name, str) or not name.strip():
                raise InputFileError(path, f"expected a non-empty string, got {name!r}", field=f"{cw}.name")
            if name in seen:
                raise InputFileError(path, f"a second candidate named {name!r} for {jname}", field=f"{cw}.name")
            seen.add(name)
            if "mass_kg" not in c:
                raise InputFileError(path, "missing: the drive's mass (kg)", field=f"{cw}.mass_kg")
            mass = _number(c["mass_kg"], path, f"{cw}.mass_kg")
            vals = {}
            for sec, keys in CANDIDATE_KEYS.items():
                t = c.get(sec)
                if not isinstance(t, dict):
                    raise InputFileError(path, f"missing table {sec} = {{{', '.join(keys)}}}", field=f"{cw}.{sec}")
                _unknown(t, keys, path, f"{cw}.{sec}")
                for k in keys:
                    if k not in t:
                        raise InputFileError(path, "missing", field=f"{cw}.{sec}.{k}")
                    vals[(sec, k)] = _number(t[k], path, f"{cw}.{sec}.{k}", positive=k != "viscous_friction_nms_rad")
            eff = vals[("drive", "efficiency")]
            if eff > 1:
                raise InputFileError(path, f"expected an efficiency in (0, 1], got {eff:g}", field=f"{cw}.drive.efficiency")
            drive = Drive(gear_ratio=vals[("drive", "gear_ratio")], efficiency=eff,
                          motor=MotorParams(**{k: vals[("motor", k)] for k in CANDIDATE_KEYS["motor"]}),
                          ratings=Ratings(**{k: vals[("ratings", k)] for k in CANDIDATE_KEYS["ratings"]}))
            out[jname].append(DriveCandidate(name=name, mass_kg=mass, drive=drive))
    return out
