"""Robot configuration (TOML) and model description (URDF) for ``mocap dynamics``.

The TOML file is the single place a user edits (format ``mocap.robot/1``; the shipped
``mocap/data/rcm_robot.toml`` and ``sar_robot.toml`` are commented templates)::

    format = "mocap.robot/1"
    name = "rcm"
    urdf = "rcm_robot.urdf"            # relative to the TOML; else the copy shipped with mocap
    base_frame = "rcm"
    gravity_rcm_m_s2 = [0, 0, 9.81]    # key gravity_<base_frame>_m_s2: gravity in the base frame

    [links.<link>]                     # every moving URDF link
    mass_kg = 2.0                      # >= 0
    com_m = [0, 0, -0.1]               # link frame
    inertia_kgm2 = [ixx, iyy, izz]     # or [ixx, iyy, izz, ixy, ixz, iyz]; about the COM, link axes

    [defaults.drive | motor | ratings | pid]   # shared by every actuated joint ...
    [joints.<joint>]                   # ... every non-fixed URDF joint; its sub-tables override
    limits_rad = [lo, hi]              # limits_m for prismatic joints
    actuated = true                    # false: passive (no drive)
    [joints.<joint>.drive]   gear_ratio = 100   (motor rad per joint rad or per metre) | lead_m = 0.004 (N = 2π/lead);
                             efficiency = 0.9
    [joints.<joint>.motor]   torque_constant_nm_a, resistance_ohm, inductance_h, rotor_inertia_kgm2,
                             viscous_friction_nms_rad
    [joints.<joint>.ratings] voltage_v, continuous_torque_nm, peak_torque_nm, max_speed_rad_s
                             [, continuous_current_a, peak_current_a]
    [joints.<joint>.pid]     kp_v_rad, ti_s, td_s [, derivative_filter_s = 0]
    [simulation]             mode = "decoupled" | "coupled", method = "servo" | "RK45" | "Radau" | "LSODA" | ...,
                             servo_rate_hz, rtol, atol_scale, max_step_s
    [support]                link, axis_link = [1, 0, 0], distance_column = "ab_m"  (a frictionless support
                             on a passive link: the SAR's B; needs exactly two passive joints)

The URDF supplies only the kinematic structure; the TOML's masses, COMs, inertias and joint
limits replace the URDF's when :func:`mocap.robot.dynamics.build_robot` makes the Pinocchio model.
Every problem is an :class:`~mocap.core.errors.InputFileError` naming the file and the key
(e.g. ``field='links.shaft.mass_kg'``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from ..core.errors import InputFileError, MocapValueError
from ..core.hints import did_you_mean
from .toml import read_toml
from ..core.robots import (
    METHODS,
    MODES,
    Drive,
    JointParams,
    LinkParams,
    MotorParams,
    PidGains,
    Ratings,
    RobotConfig,
    SimulationSettings,
    SupportParams,
    inertia_matrix,
)


FORMAT = "mocap.robot/1"
#: Robots shipped with mocap: name -> TOML file in ``mocap/data``.
SHIPPED_ROBOTS = {"rcm": "rcm_robot.toml", "sar": "sar_robot.toml"}

_MOTOR_KEYS = ("torque_constant_nm_a", "resistance_ohm", "inductance_h", "rotor_inertia_kgm2", "viscous_friction_nms_rad")
_RATING_KEYS = ("voltage_v", "continuous_torque_nm", "peak_torque_nm", "max_speed_rad_s")
_RATING_OPTIONAL = ("continuous_current_a", "peak_current_a")
_PID_KEYS = ("kp_v_rad", "ti_s", "td_s")
_PID_OPTIONAL = ("derivative_filter_s",)
_DRIVE_KEYS = ("gear_ratio", "lead_m", "efficiency")
_SECTIONS = {
    "drive": (_DRIVE_KEYS, ()),
    "motor": (_MOTOR_KEYS, ()),
    "ratings": (_RATING_KEYS, _RATING_OPTIONAL),
    "pid": (_PID_KEYS, _PID_OPTIONAL),
}
_TOP_KEYS = ("format", "name", "urdf", "base_frame", "links", "joints", "defaults", "simulation", "support")


def data_dir() -> Path:
    """Folder of mocap's package data (``mocap/data``)."""
    return Path(__file__).resolve().parent.parent / "data"


def shipped_robot_path(name: str) -> Path:
    """Path of a shipped robot configuration, ``"rcm"`` or ``"sar"``."""
    if name not in SHIPPED_ROBOTS:
        raise MocapValueError(f"unknown shipped robot {name!r}; choose one of {', '.join(SHIPPED_ROBOTS)} or give a TOML path")
    return data_dir() / SHIPPED_ROBOTS[name]


def load_robot_config(path_or_name="rcm") -> RobotConfig:
    """Read and validate a robot configuration and its URDF.

    Parameters
    ----------
    path_or_name : str or path-like
        ``"rcm"`` / ``"sar"`` for the shipped robots, or the path of a TOML file.

    Returns
    -------
    RobotConfig

    Raises
    ------
    InputFileError
        Naming the file and the key: unreadable TOML, a missing or negative mass, a
        non-positive motor constant, joints or links that do not match the URDF, etc.
    """
    if isinstance(path_or_name, str) and path_or_name in SHIPPED_ROBOTS:
        path = shipped_robot_path(path_or_name)
    else:
        path = Path(path_or_name)
    if not path.is_file():
        raise InputFileError(path, "robot configuration not found (expected a TOML file, or 'rcm' / 'sar')")
    doc = read_toml(path)
    return parse_robot_config(doc, path=path)


def parse_robot_config(doc: dict, *, path, urdf_xml: str | None = None) -> RobotConfig:
    """Validate a parsed robot TOML document (see the module docstring for the layout).

    Parameters
    ----------
    doc : dict
        The parsed TOML.
    path : path-like
        The TOML's path: used in messages and to resolve ``urdf``.
    urdf_xml : str, optional
        The URDF text; read from ``doc["urdf"]`` when omitted.
    """
    path = Path(path)
    _unknown(doc, _TOP_KEYS + tuple(k for k in doc if k.startswith("gravity_")), path, "")
    fmt = doc.get("format", FORMAT)
    if fmt != FORMAT:
        raise InputFileError(path, f"unsupported format {fmt!r}; expected {FORMAT!r}", field="format")
    name = _string(doc, "name", path, default=path.stem)
    urdf_path = None
    if urdf_xml is None:
        urdf_path = _urdf_path(doc, path)
        try:
            urdf_xml = urdf_path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(urdf_path, f"cannot read the URDF: {exc}") from None
    where = urdf_path if urdf_path is not None else path
    urdf = _parse_urdf(urdf_xml, where)
    base_frame = _string(doc, "base_frame", path, default="base")
    gkey = f"gravity_{base_frame}_m_s2"
    extra_g = [k for k in doc if k.startswith("gravity_") and k != gkey]
    if extra_g:
        raise InputFileError(path, f"unexpected key; gravity is given as '{gkey}' for base_frame = {base_frame!r}",
                             field=extra_g[0])
    if gkey not in doc:
        raise InputFileError(path, f"missing: gravity in the base frame ({base_frame}), 3 numbers in m/s², "
                                   f"e.g. {gkey} = [0.0, 0.0, 9.81]", field=gkey)
    gravity = _vector(doc[gkey], 3, path, gkey, "m/s²")

    links = _links(doc, urdf, path)
    joints = _joints(doc, urdf, path)
    simulation = _simulation(doc, path)
    support = _support(doc, urdf, path)
    try:
        return RobotConfig(name=name, urdf_xml=urdf_xml, links=links, joints=joints, gravity_m_s2=gravity,
                           base_frame=base_frame, simulation=simulation, source=path, urdf_path=urdf_path,
                           support=support)
    except MocapValueError as exc:  # the number of passive joints for a support
        raise InputFileError(path, str(exc), field="support" if support is not None else None) from None


# --------------------------------------------------------------------------------------
# URDF
# --------------------------------------------------------------------------------------
def _urdf_path(doc, path: Path) -> Path:
    rel = _string(doc, "urdf", path, default=None)
    if rel is None:
        raise InputFileError(path, "missing: the URDF file of the robot, e.g. urdf = \"rcm_robot.urdf\"", field="urdf")
    p = Path(rel)
    candidates = [p] if p.is_absolute() else [path.parent / p, data_dir() / p.name]
    for c in candidates:
        if c.is_file():
            return c
    raise InputFileError(path, f"URDF {rel!r} not found (looked in {', '.join(str(c) for c in candidates)})", field="urdf")


class _Urdf:
    def __init__(self, root_link, links, joints, order, moving_links):
        self.root_link = root_link
        self.links = links  # names
        self.joints = joints  # name -> (type, parent, child)
        self.order = order  # non-fixed joint names in depth-first tree order (as Pinocchio)
        self.moving_links = moving_links  # links that move with at least one joint


def _parse_urdf(xml: str, where: Path) -> _Urdf:
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise InputFileError(where, f"not valid URDF XML: {exc}") from None
    if root.tag != "robot":
        raise InputFileError(where, f"not a URDF: the root element is <{root.tag}>, expected <robot>")
    links = [e.get("name") for e in root.findall("link")]
    joints, children = {}, {}
    for e in root.findall("joint"):
        jname, jtype = e.get("name"), e.get("type")
        parent, child = e.find("parent"), e.find("child")
        if jname is None or parent is None or child is None:
            raise InputFileError(where, "a <joint> lacks its name, <parent> or <child>")
        if jtype not in ("revolute", "prismatic", "fixed"):
            raise InputFileError(where, f"joint {jname!r} has type {jtype!r}; mocap supports revolute (with limits), "
                                        "prismatic and fixed joints", field=jname)
        joints[jname] = (jtype, parent.get("link"), child.get("link"))
        children.setdefault(parent.get("link"), []).append(jname)
    child_links = {v[2] for v in joints.values()}
    roots = [n for n in links if n not in child_links]
    if len(roots) != 1:
        raise InputFileError(where, f"the URDF must have exactly one root link, found {roots}")
    order, moving = [], []

    def walk(link, moves):
        for jn in children.get(link, []):
            jtype, _, child = joints[jn]
            if jtype != "fixed":
                order.append(jn)
            m = moves or jtype != "fixed"
            if m:
                moving.append(child)
            walk(child, m)

    walk(roots[0], False)
    return _Urdf(roots[0], links, joints, order, moving)


# --------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------
def _links(doc, urdf: _Urdf, path: Path):
    table = _table(doc, "links", path, required=True)
    for lname in table:
        if lname not in urdf.moving_links:
            if lname == urdf.root_link or lname in urdf.links:
                raise InputFileError(path, f"link {lname!r} does not move (it is fixed to the base); remove it",
                                     field=f"links.{lname}")
            raise InputFileError(path, f"no link {lname!r} in the URDF{did_you_mean(lname, urdf.moving_links)}; "
                                       f"moving links: {', '.join(urdf.moving_links)}", field=f"links.{lname}")
    out = []
    for lname in urdf.moving_links:
        key = f"links.{lname}"
        if lname not in table:
            raise InputFileError(path, f"missing: the URDF link {lname!r} moves, so it needs [{key}] with mass_kg, com_m "
                                       "and inertia_kgm2", field=key)
        t = _table(table, lname, path, required=True, name=key)
        _unknown(t, ("mass_kg", "com_m", "inertia_kgm2"), path, key)
        mass = _number(t, "mass_kg", path, key, lower=0.0, what="link mass (kg)")
        com = _vector(_need(t, "com_m", path, key, "centre of mass in the link frame, 3 numbers (m)"), 3, path,
                      f"{key}.com_m", "m")
        raw = _need(t, "inertia_kgm2", path, key, "inertia about the COM (kg·m²), [ixx, iyy, izz] or 6 values")
        try:
            inertia = inertia_matrix(raw, what="inertia")
        except (MocapValueError, TypeError, ValueError) as exc:
            raise InputFileError(path, str(exc), field=f"{key}.inertia_kgm2") from None
        out.append(LinkParams(lname, mass, com, inertia))
    return out


def _joints(doc, urdf: _Urdf, path: Path):
    table = _table(doc, "joints", path, required=True)
    defaults = _table(doc, "defaults", path, required=False)
    _unknown(defaults, tuple(_SECTIONS), path, "defaults")
    for jname in table:
        if jname not in urdf.order:
            raise InputFileError(path, f"no movable joint {jname!r} in the URDF{did_you_mean(jname, urdf.order)}; "
                                       f"joints: {', '.join(urdf.order)}", field=f"joints.{jname}")
    out = []
    for jname in urdf.order:
        key = f"joints.{jname}"
        if jname not in table:
            raise InputFileError(path, f"missing: the URDF joint {jname!r} needs [{key}] with its limits", field=key)
        t = _table(table, jname, path, required=True, name=key)
        kind = urdf.joints[jname][0]
        lkey = "limits_rad" if kind == "revolute" else "limits_m"
        wrong = "limits_m" if kind == "revolute" else "limits_rad"
        if wrong in t:
            raise InputFileError(path, f"joint {jname} is {kind}: give its limits as {lkey}", field=f"{key}.{wrong}")
        _unknown(t, (lkey, "actuated") + tuple(_SECTIONS), path, key)
        lim = _vector(_need(t, lkey, path, key, f"[lower, upper] position limits ({lkey[7:]})"), 2, path,
                      f"{key}.{lkey}", lkey[7:])
        if not lim[0] < lim[1]:
            raise InputFileError(path, f"lower limit {lim[0]:g} must be below the upper limit {lim[1]:g}", field=f"{key}.{lkey}")
        actuated = t.get("actuated", True)
        if not isinstance(actuated, bool):
            raise InputFileError(path, f"must be true or false, got {actuated!r}", field=f"{key}.actuated")
        drive = _drive(t, defaults, jname, kind, path) if actuated else None
        out.append(JointParams(jname, kind, (float(lim[0]), float(lim[1])), actuated, drive))
    return out


def _drive(t, defaults, jname, kind, path):
    merged = {}
    for sec, (req, opt) in _SECTIONS.items():
        jt = _table(t, sec, path, required=False, name=f"joints.{jname}.{sec}")
        dt = _table(defaults, sec, path, required=False, name=f"defaults.{sec}")
        _unknown(jt, req + opt, path, f"joints.{jname}.{sec}")
        _unknown(dt, req + opt, path, f"defaults.{sec}")
        vals = {}
        for k in req + opt:
            if k in jt:
                vals[k] = (jt[k], f"joints.{jname}.{sec}.{k}")
            elif k in dt:
                vals[k] = (dt[k], f"defaults.{sec}.{k}")
        merged[sec] = vals

    def num(sec, k, *, positive=True, optional=False, default=None, allow_inf=False):
        if k not in merged[sec]:
            if optional:
                return default
            raise InputFileError(path, f"missing: set it in [joints.{jname}.{sec}] or [defaults.{sec}]",
                                 field=f"joints.{jname}.{sec}.{k}")
        v, fld = merged[sec][k]
        return _checked_number(v, path, fld, positive=positive, allow_inf=allow_inf)

    d = merged["drive"]
    if "gear_ratio" in d and "lead_m" in d:
        raise InputFileError(path, "give either gear_ratio or lead_m, not both", field=d["lead_m"][1])
    if "lead_m" in d:
        if kind != "prismatic":
            raise InputFileError(path, f"lead_m applies to prismatic joints; {jname} is revolute: give gear_ratio",
                                 field=d["lead_m"][1])
        ratio = 2.0 * math.pi / num("drive", "lead_m")
    elif "gear_ratio" in d:
        ratio = num("drive", "gear_ratio")
    else:
        raise InputFileError(path, "missing: the gear, gear_ratio (motor rad per joint rad or metre) or, for a lead "
                                   "screw, lead_m (metres per motor turn)", field=f"joints.{jname}.drive.gear_ratio")
    eff = num("drive", "efficiency", optional=True, default=1.0)
    if not eff <= 1.0:
        raise InputFileError(path, f"efficiency must be in (0, 1], got {eff:g}", field=merged["drive"]["efficiency"][1])
    motor = MotorParams(**{k: num("motor", k, positive=(k != "viscous_friction_nms_rad")) for k in _MOTOR_KEYS})
    ratings = Ratings(**{k: num("ratings", k, allow_inf=True) for k in _RATING_KEYS},
                      **{k: num("ratings", k, optional=True, allow_inf=True) for k in _RATING_OPTIONAL})
    pid = PidGains(kp_v_rad=num("pid", "kp_v_rad"), ti_s=num("pid", "ti_s", allow_inf=True),
                   td_s=num("pid", "td_s", positive=False),
                   derivative_filter_s=num("pid", "derivative_filter_s", positive=False, optional=True, default=0.0))
    return Drive(gear_ratio=ratio, efficiency=eff, motor=motor, pid=pid, ratings=ratings)


def _simulation(doc, path):
    t = _table(doc, "simulation", path, required=False)
    _unknown(t, ("mode", "method", "rtol", "atol_scale", "max_step_s", "servo_rate_hz"), path, "simulation")
    mode = t.get("mode", "decoupled")
    if mode not in MODES:
        raise InputFileError(path, f"must be one of {', '.join(MODES)}, got {mode!r}", field="simulation.mode")
    method = t.get("method", "servo")
    if method not in METHODS:
        raise InputFileError(path, f"must be one of {', '.join(METHODS)}, got {method!r}", field="simulation.method")
    rtol = _checked_number(t.get("rtol", 1e-6), path, "simulation.rtol", positive=True)
    if not rtol < 1:
        raise InputFileError(path, f"must be below 1, got {rtol:g}", field="simulation.rtol")
    atol_scale = _checked_number(t.get("atol_scale", 1.0), path, "simulation.atol_scale", positive=True)
    ms = t.get("max_step_s")
    ms = None if ms is None else _checked_number(ms, path, "simulation.max_step_s", positive=True)
    rate = t.get("servo_rate_hz")
    rate = None if rate is None else _checked_number(rate, path, "simulation.servo_rate_hz", positive=True)
    if mode == "coupled" and method == "servo":
        raise InputFileError(path, "method 'servo' simulates decoupled drives; with mode = \"coupled\" choose a "
                                   "continuous method (RK45, Radau, LSODA)", field="simulation.method")
    return SimulationSettings(mode=mode, method=method, rtol=rtol, atol_scale=atol_scale, max_step_s=ms,
                              servo_rate_hz=rate)


def _support(doc, urdf, path):
    if "support" not in doc:
        return None
    t = _table(doc, "support", path, required=True)
    _unknown(t, ("link", "axis_link", "distance_column"), path, "support")
    link = _need(t, "link", path, "support", "the URDF link the support touches, e.g. \"manipulator\"")
    if not isinstance(link, str) or link not in urdf.moving_links:
        raise InputFileError(path, f"must name a moving URDF link{did_you_mean(str(link), urdf.moving_links)}, got {link!r}",
                             field="support.link")
    axis = _vector(t.get("axis_link", [1.0, 0.0, 0.0]), 3, path, "support.axis_link", "(unit shaft direction)")
    column = t.get("distance_column", "ab_m")
    if not isinstance(column, str) or not column:
        raise InputFileError(path, f"must be a column name, got {column!r}", field="support.distance_column")
    try:
        return SupportParams(link=link, axis_link=axis, distance_column=column)
    except MocapValueError as exc:
        raise InputFileError(path, str(exc), field="support.axis_link") from None


# --------------------------------------------------------------------------------------
# Small validators
# --------------------------------------------------------------------------------------
def _table(doc, key, path, *, required, name=None):
    name = name or key
    if key not in doc:
        if required:
            raise InputFileError(path, f"missing table [{name}]", field=name)
        return {}
    t = doc[key]
    if not isinstance(t, dict):
        raise InputFileError(path, f"must be a table ([{name}]), got {type(t).__name__}", field=name)
    return t


def _unknown(t, allowed, path, where):
    for k in t:
        if k not in allowed:
            fld = f"{where}.{k}" if where else k
            raise InputFileError(path, f"unknown key{did_you_mean(k, allowed)}; expected one of {', '.join(allowed)}", field=fld)




def _string(doc, key, path, *, default):
    v = doc.get(key, default)
    if v is not None and not (isinstance(v, str) and v.strip()):
        raise InputFileError(path, f"must be a non-empty string, got {v!r}", field=key)
    return v


def _need(t, key, path, where, what):
    if key not in t:
        raise InputFileError(path, f"missing: {what}", field=f"{where}.{key}")
    return t[key]


def _number(t, key, path, where, *, lower, what):
    fld = f"{where}.{key}"
    v = _need(t, key, path, where, what)
    x = _checked_number(v, path, fld, positive=False)
    if x < lower:
        raise InputFileError(path, f"{what} must be >= {lower:g}, got {x:g}", field=fld)
    return x


def _checked_number(v, path, fld, *, positive, allow_inf=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputFileError(path, f"must be a number, got {v!r}", field=fld)
    x = float(v)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputFileError(path, f"must be finite, got {v!r}", field=fld)
    if positive and not x > 0:
        raise InputFileError(path, f"must be > 0, got {v!r}", field=fld)
    if not positive and x < 0:
        raise InputFileError(path, f"must be >= 0, got {v!r}", field=fld)
    return x


def _vector(v, n, path, fld, unit):
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise InputFileError(path, f"must be a list of {n} numbers ({unit}), got {v!r}", field=fld)
    out = [float(x) for x in v]
    if not all(math.isfinite(x) for x in out):
        raise InputFileError(path, f"must be finite, got {v!r}", field=fld)
    return out
