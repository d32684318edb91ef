"""A study's envelopes and drive sizing, accumulated trial by trial in bounded memory.

:class:`Study` takes one trial at a time (:meth:`Study.add_trial`, the first pass: maxima,
RMS, drive checks, counts, the first digit of every percentile) and then, while
:attr:`Study.needs_pass`, the same trials' samples again (:meth:`Study.feed_trial`, the
exact percentiles' later passes, :mod:`mocap.study.quantiles`). Nothing here reads a file.

A trial's samples are a flat dict of arrays (the **measured** samples only, as
:func:`mocap.io.study.read_trial_samples` gives them), for each joint ``j``:

- ``kin.frame``, ``kin.time_s``: the measured rows of the joint table; ``j.position``,
  ``j.velocity``, ``j.acceleration`` there (and ``j.position_sd`` ... when the table has
  SD columns);
- ``dyn.frame``, ``dyn.time_s``: the measured rows of torques.csv; ``j.load`` there
  (``j.load_sd`` with a torque SD column), and the joint's ``j.dyn_velocity``,
  ``j.dyn_acceleration`` (``_sd``) at the same frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .quantiles import PERCENTILES, ExactQuantiles
from .sizing import (CHECKS, WINDOW_S, check_drive, largest_window_rms, motor_operating_points, motor_torque_sd,
                     trial_rms, window_sums)

#: The quantities of study.json ``joints.<joint>``: the position signed, the others in absolute value.
QUANTITIES = ("position", "velocity", "acceleration", "load", "power")
#: Points of the torque–speed cloud kept per joint for the figure (a uniform random subsample
#: plus each trial's extreme points).
CLOUD_POINTS = 8000
#: Name of the scope of all included trials.
STUDY = "study"


def _units(kind: str) -> dict:
    rev = kind == "revolute"
    return {"position": "rad" if rev else "m", "velocity": "rad/s" if rev else "m/s",
            "acceleration": "rad/s2" if rev else "m/s2", "load": "N·m" if rev else "N", "power": "W"}


class _Extreme:
    """Largest value seen, with the trial, time and SD of its sample."""

    __slots__ = ("value", "trial", "time_s", "sd")

    def __init__(self):
        self.value, self.trial, self.time_s, self.sd = -math.inf, None, None, None

    def offer(self, values, times, sd, trial, *, sign=1.0):
        if not len(values):
            return
        k = int(np.argmax(sign * values))
        v = float(sign * values[k])
        if v > self.value:
            self.value, self.trial = v, trial
            self.time_s = None if times is None else float(times[k])
            self.sd = None if sd is None or not np.isfinite(sd[k]) else float(sd[k])


class _Envelope:
    """One quantity of one joint in one scope: exact percentiles, the maximum (and minimum)."""

    def __init__(self, signed: bool):
        self.q = ExactQuantiles()
        self.max = _Extreme()
        self.min = _Extreme() if signed else None

    def add(self, values, times, sd, trial):
        self.q.add(values)
        self.max.offer(values, times, sd, trial)
        if self.min is not None:
            self.min.offer(values, times, sd, trial, sign=-1.0)

    def result(self, with_sd: bool) -> dict:
        p = self.q.percentiles()
        out = {f"p{int(pc)}": v for pc, v in zip(PERCENTILES, p)}
        out.update(max=None if self.q.n == 0 else self.max.value, max_trial=self.max.trial, max_time_s=self.max.time_s)
        if with_sd:
            out["max_sd"] = self.max.sd
        if self.min is not None:
            out.update(min=None if self.q.n == 0 else -self.min.value, min_trial=self.min.trial,
                       min_time_s=self.min.time_s)
            if with_sd:
                out["min_sd"] = self.min.sd
        out["n_samples"] = self.q.n
        return out


class _DriveTally:
    """A drive's figures over the trials of a scope: peaks, RMS, samples beyond its ratings."""

    def __init__(self, drive):
        self.drive = drive
        self.peak_torque, self.speed, self.voltage = _Extreme(), _Extreme(), _Extreme()
        self.rms, self.window = _Extreme(), _Extreme()
        self.n = 0
        self.over = {"peak_torque": 0, "continuous_torque": 0, "speed": 0, "voltage": 0}

    def add(self, ops, tau_sd, times, windows, rate_hz, trial):
        """One trial: its operating points (:func:`motor_operating_points`), the SD of τ_m (or
        None) and ``windows`` = (sum of τ_m² per window, counts, start frames)."""
        r = self.drive.ratings
        tau, omega, volt = np.abs(ops["torque_nm"]), np.abs(ops["speed_rad_s"]), np.abs(ops["voltage_v"])
        self.peak_torque.offer(tau, times, tau_sd, trial)
        self.speed.offer(omega, times, None, trial)
        self.voltage.offer(volt, times, None, trial)
        rms = trial_rms(ops["torque_nm"])
        wrms, start = largest_window_rms(*windows)
        if tau.size:
            self.rms.offer(np.array([rms]), None, None, trial)
            if math.isfinite(wrms):
                self.window.offer(np.array([wrms]), np.array([start / rate_hz]), None, trial)
        self.n += int(tau.size)
        self.over["peak_torque"] += int(np.count_nonzero(tau > r.peak_torque_nm))
        self.over["continuous_torque"] += int(np.count_nonzero(tau > r.continuous_torque_nm))
        self.over["speed"] += int(np.count_nonzero(omega > r.max_speed_rad_s))
        self.over["voltage"] += int(np.count_nonzero(volt > r.voltage_v))
        return rms, wrms

    def figures(self) -> dict:
        def v(e):
            return None if e.trial is None else e.value
        return {"peak_torque": v(self.peak_torque), "rms_torque": v(self.rms), "window_rms_torque": v(self.window),
                "speed": v(self.speed), "voltage": v(self.voltage)}

    def result(self, with_sd: bool) -> dict:
        figs = self.figures()
        chk = check_drive({k: (math.nan if x is None else x) for k, x in figs.items()}, self.drive.ratings)
        where = {"peak_torque": self.peak_torque, "rms_torque": self.rms, "window_rms_torque": self.window,
                 "speed": self.speed, "voltage": self.voltage}
        out = {"pass": chk["pass"] and self.n > 0, "fails": chk["fails"], "margins": chk["margins"],
               "figures": {k: {"value": figs[k], "trial": where[k].trial, "time_s": where[k].time_s,
                               "rating": float(getattr(self.drive.ratings, CHECKS[k][1]))} for k in CHECKS},
               "share_above_ratings": {k: (c / self.n if self.n else None) for k, c in self.over.items()},
               "n_samples": self.n}
        if with_sd:
            out["figures"]["peak_torque"]["sd"] = self.peak_torque.sd
        return out


@dataclass
class _Scope:
    """The trials of the study, or of one group, and their accumulators."""

    trials: list = field(default_factory=list)
    envelopes: dict = field(default_factory=dict)     # joint -> quantity -> _Envelope
    tallies: dict = field(default_factory=dict)       # joint -> candidate name (or None: robot) -> _DriveTally
    load_rms: dict = field(default_factory=dict)      # joint -> _Extreme (trial RMS of the load)
    load_window: dict = field(default_factory=dict)   # joint -> _Extreme (window RMS of the load)
    outside: dict = field(default_factory=dict)       # joint -> samples outside the position limits


def joint_series(samples: dict, joint: str):
    """The five quantities of ``joint`` in one trial: ``{quantity: (values, times, sd)}``.

    Position signed, the others absolute; power = load × joint rate (W), its SD first-order
    ``sqrt((q̇ σ_load)² + (load σ_q̇)²)`` (the two taken as independent). Only finite values.
    """
    def pick(values, times, sd, absolute):
        values = np.asarray(values, dtype=float)
        times = np.asarray(times)
        sd = None if sd is None else np.asarray(sd, dtype=float)
        ok = np.isfinite(values)
        if not ok.all():            # most series are finite throughout: no copies then
            values, times, sd = values[ok], times[ok], (None if sd is None else sd[ok])
        # -0.0 becomes 0.0 (as np.abs does for the others): np.sort may turn one into the other
        # (SIMD sorts), and the later passes, which read sorted values, must see the same bits
        return (np.abs(values) if absolute else values + 0.0), times, sd

    kt, dt = samples["kin.time_s"], samples["dyn.time_s"]
    out = {}
    for q, absolute in (("position", False), ("velocity", True), ("acceleration", True)):
        out[q] = pick(samples[f"{joint}.{q}"], kt, samples.get(f"{joint}.{q}_sd"), absolute)
    load, vel = samples[f"{joint}.load"], samples[f"{joint}.dyn_velocity"]
    out["load"] = pick(load, dt, samples.get(f"{joint}.load_sd"), True)
    lsd, vsd = samples.get(f"{joint}.load_sd"), samples.get(f"{joint}.dyn_velocity_sd")
    psd = None
    if lsd is not None:
        psd = np.abs(vel) * lsd if vsd is None else np.hypot(vel * lsd, load * vsd)
    out["power"] = pick(load * vel, dt, psd, True)
    return out


def pass_series(samples: dict, joints) -> dict:
    """What the percentiles' later passes read of a trial: ``{"<joint>.<quantity>": values}``,
    the values of :func:`joint_series` (finite; absolute but for the position), sorted in
    ascending order (a later pass then reads only the run of each percentile's bucket; the
    values hold no -0.0, so ``np.sort`` keeps every value's bits)."""
    out = {}
    for j in joints:
        for q, (v, _, _) in joint_series(samples, j).items():
            out[f"{j}.{q}"] = np.sort(v)
    return out


class Study:
    """Envelopes and drive checks of a study, one trial at a time.

    Parameters
    ----------
    joints : sequence of mocap.core.robots.JointParams
        The robot's joints (all get envelopes; the actuated ones are sized).
    candidates : dict
        joint name -> list of :class:`mocap.core.robots.DriveCandidate` (may be empty).
    window_s : float
        Length of the sliding window of the thermal RMS checks (s).
    """

    def __init__(self, joints, candidates=None, *, window_s: float = WINDOW_S, seed: int = 0):
        self.joints = list(joints)
        self.candidates = {j: list(c) for j, c in (candidates or {}).items()}
        self.window_s = float(window_s)
        self.scopes: dict[str, _Scope] = {}
        self.rows: list[dict] = []
        self.with_sd: dict = {}           # (joint, quantity) -> whether some trial had its SD
        self.cloud = {j.name: np.empty((0, 3)) for j in self.joints}   # priority, |q̇|, |load|
        self.cloud_peaks = {j.name: [] for j in self.joints}
        self._rng = np.random.default_rng(seed)

    def _scope(self, name) -> _Scope:
        s = self.scopes.get(name)
        if s is None:
            s = self.scopes[name] = _Scope()
            for j in self.joints:
                s.envelopes[j.name] = {q: _Envelope(q == "position") for q in QUANTITIES}
                if j.actuated:
                    s.tallies[j.name] = {None: _DriveTally(j.drive)}
                    s.tallies[j.name].update({c.name: _DriveTally(c.drive) for c in self.candidates.get(j.name, [])})
                s.load_rms[j.name], s.load_window[j.name] = _Extreme(), _Extreme()
                s.outside[j.name] = 0
        return s

    # ------------------------------------------------------------------ first pass
    def add_trial(self, trial: str, samples: dict, rate_hz: float, group: str | None = None) -> None:
        """Accumulate one trial (the first pass).

        Parameters
        ----------
        trial : str
            Its name in the outputs.
        samples : dict of ndarray
            Its measured samples (module docstring).
        rate_hz : float
            Its sample rate (for the sliding window).
        group : str or None
            Its group under ``--group-by`` (None: no grouping).
        """
        scopes = [self._scope(STUDY)] + ([self._scope(group)] if group is not None else [])
        for s in scopes:
            s.trials.append(trial)
        dframes = np.asarray(samples["dyn.frame"])
        dtimes = np.asarray(samples["dyn.time_s"])
        for j in self.joints:
            series = joint_series(samples, j.name)
            row = {"trial": trial, "group": group, "joint": j.name, "kind": j.kind}
            for q, (v, t, sd) in series.items():
                if sd is not None:
                    self.with_sd[(j.name, q)] = True
                for s in scopes:
                    s.envelopes[j.name][q].add(v, t, sd, trial)
            pos = series["position"][0]
            lo, hi = j.limits
            n_out = int(np.count_nonzero((pos < lo) | (pos > hi)))
            for s in scopes:
                s.outside[j.name] += n_out
            load = np.asarray(samples[f"{j.name}.load"], dtype=float)
            vel = np.asarray(samples[f"{j.name}.dyn_velocity"], dtype=float)
            acc = np.asarray(samples[f"{j.name}.dyn_acceleration"], dtype=float)
            ok = np.isfinite(load) & np.isfinite(vel) & np.isfinite(acc)
            fr, tm = dframes, dtimes
            if not ok.all():
                load, vel, acc, fr, tm = load[ok], vel[ok], acc[ok], dframes[ok], dtimes[ok]
            lrms = trial_rms(load)
            # τ_m = a·load + c·q̈ for every drive: its windowed Σ τ_m² from three sums per joint
            (s_ll, s_la, s_aa), w_n, w_start = window_sums([load * load, load * acc, acc * acc], fr, rate_hz,
                                                         self.window_s)
            lwin, lstart = largest_window_rms(s_ll, w_n, w_start)
            for s in scopes:
                if load.size:
                    s.load_rms[j.name].offer(np.array([lrms]), None, None, trial)
                    if math.isfinite(lwin):
                        s.load_window[j.name].offer(np.array([lwin]), np.array([lstart / rate_hz]), None, trial)
            row.update(n_samples=int(pos.size), n_load_samples=int(load.size),
                       duration_s=float(tm[-1] - tm[0] + 1.0 / rate_hz) if tm.size else None,
                       position_min=float(pos.min()) if pos.size else None,
                       position_max=float(pos.max()) if pos.size else None,
                       out_of_limits=n_out)
            for q in ("velocity", "acceleration", "load", "power"):
                v = series[q][0]
                row[f"{q}_max"] = float(v.max()) if v.size else None
            row["load_rms"], row["load_window_rms"] = (lrms if load.size else None), (lwin if load.size else None)
            self._keep_cloud(j.name, np.abs(vel), np.abs(load))
            if j.actuated:
                lsd = samples.get(f"{j.name}.load_sd")
                asd = samples.get(f"{j.name}.dyn_acceleration_sd")
                for name, tally in scopes[0].tallies[j.name].items():
                    drive = tally.drive
                    ops = motor_operating_points(load, vel, acc, drive)
                    tsd = None
                    if lsd is not None:
                        a_sd = np.zeros(load.size) if asd is None else np.asarray(asd, dtype=float)[ok]
                        tsd = motor_torque_sd(np.asarray(lsd, dtype=float)[ok], a_sd, drive)
                    a = 1.0 / (drive.gear_ratio * drive.efficiency)
                    c = drive.motor.rotor_inertia_kgm2 * drive.gear_ratio
                    windows = (a * a * s_ll + 2 * a * c * s_la + c * c * s_aa, w_n, w_start)
                    for s in scopes:
                        rms, wrms = s.tallies[j.name][name].add(ops, tsd, tm, windows, rate_hz, trial)
                    if name is None:
                        row.update(motor_peak_torque=float(np.abs(ops["torque_nm"]).max()) if load.size else None,
                                   motor_rms_torque=rms if load.size else None,
                                   motor_window_rms_torque=wrms if load.size else None,
                                   motor_max_speed=float(np.abs(ops["speed_rad_s"]).max()) if load.size else None,
                                   motor_peak_voltage=float(np.abs(ops["voltage_v"]).max()) if load.size else None)
            self.rows.append(row)

    def _keep_cloud(self, joint, speed, load):
        if not speed.size:
            return
        self.cloud_peaks[joint] += [(speed[np.argmax(speed)], load[np.argmax(speed)]),
                                    (speed[np.argmax(load)], load[np.argmax(load)])]
        keys = self._rng.random(speed.size)
        kept = self.cloud[joint]
        if kept.shape[0] >= CLOUD_POINTS:
            # a point keyed above the largest key kept can never be among the smallest keys
            near = keys < kept[:, 0].max()
            keys, speed, load = keys[near], speed[near], load[near]
        pts = np.column_stack([keys, speed, load])
        both = np.concatenate([kept, pts])
        if both.shape[0] > CLOUD_POINTS:
            both = both[np.argpartition(both[:, 0], CLOUD_POINTS)[:CLOUD_POINTS]]
        self.cloud[joint] = both

    # ------------------------------------------------------------------ later passes
    def _quantiles(self):
        return [(name, j, q, s.envelopes[j][q].q) for name, s in self.scopes.items()
                for j in s.envelopes for q in QUANTITIES]

    @property
    def needs_pass(self) -> bool:
        """Whether the percentiles need another pass over the trials' samples."""
        return any(eq.needs_pass for *_, eq in self._quantiles())

    def begin_pass(self) -> None:
        """Start a pass over the trials (then :meth:`feed_trial` each, then :meth:`end_pass`)."""
        self._todo = [(n, j, q, eq) for n, j, q, eq in self._quantiles() if eq.needs_pass]
        for *_, eq in self._todo:
            eq.begin_pass()

    def feed_trial(self, trial: str, series: dict, group: str | None = None) -> None:
        """The same trial again, in the pass begun: its :func:`pass_series` (sorted; or its samples)."""
        scopes = {STUDY} | ({group} if group is not None else set())
        if "kin.time_s" in series:
            series = pass_series(series, [j.name for j in self.joints])
        for name, j, q, eq in self._todo:
            if name in scopes:
                eq.feed_sorted(series[f"{j}.{q}"])

    def end_pass(self) -> None:
        for *_, eq in self._todo:
            eq.end_pass()

    # ------------------------------------------------------------------ results
    def _scope_result(self, s: _Scope) -> dict:
        joints, sizing = {}, {}
        for j in self.joints:
            env = {q: s.envelopes[j.name][q].result(self.with_sd.get((j.name, q), False)) for q in QUANTITIES}
            lo, hi = j.limits
            pos = env["position"]
            n = pos["n_samples"]
            used = None if n == 0 else pos["max"] - pos["min"]
            env["range"] = {"min": pos["min"], "max": pos["max"], "lower_limit": lo, "upper_limit": hi,
                            "share_of_limits": None if used is None else used / (hi - lo),
                            "within_limits": s.outside[j.name] == 0,
                            "n_outside": s.outside[j.name], "share_outside": s.outside[j.name] / n if n else None}
            lr, lw = s.load_rms[j.name], s.load_window[j.name]
            env["load_rms"] = {"max": None if lr.trial is None else lr.value, "max_trial": lr.trial}
            env["load_window_rms"] = {"max": None if lw.trial is None else lw.value, "max_trial": lw.trial,
                                      "max_time_s": lw.time_s, "window_s": self.window_s}
            env["units"] = _units(j.kind)
            joints[j.name] = env
            if j.actuated:
                tallies = s.tallies[j.name]
                robot = tallies[None].result(self.with_sd.get((j.name, "load"), False))
                env["share_above_ratings"] = robot["share_above_ratings"]
                cands = []
                for c in self.candidates.get(j.name, []):
                    r = tallies[c.name].result(self.with_sd.get((j.name, "load"), False))
                    cands.append({"name": c.name, "mass_kg": c.mass_kg, **r})
                passing = [c for c in cands if c["pass"]]
                lightest = min(passing, key=lambda c: c["mass_kg"])["name"] if passing else None
                sizing[j.name] = {"candidates": cands, "lightest_passing": lightest, "robot_drive": robot}
        return {"trials": list(s.trials), "joints": joints, "sizing": sizing}

    def result(self) -> dict:
        """The study's figures: ``joints``, ``sizing``, ``workspace`` and ``groups`` (study.json's body)."""
        if self.needs_pass:
            raise RuntimeError("the percentiles need more passes over the trials")
        main = self._scope_result(self._scope(STUDY))
        groups = {name: self._scope_result(s) for name, s in self.scopes.items() if name != STUDY}
        return {"n_trials": len(main["trials"]), "joints": main["joints"], "sizing": main["sizing"],
                "workspace": self._workspace(main["joints"]), "groups": groups}

    def _workspace(self, joints) -> dict | None:
        names = [j.name for j in self.joints]
        if names != ["phi1", "phi2", "s3"] or any(joints[n]["range"]["min"] is None for n in names):
            return None
        from mocap.robot.workspace import workspace_volume

        def volume(r):
            phi2 = (max(r["phi2"][0], -math.pi / 2), min(r["phi2"][1], math.pi / 2))
            phi1 = (r["phi1"][0], min(r["phi1"][1], r["phi1"][0] + 2 * math.pi))
            s_lo, s_hi = max(r["s3"][0], 0.0), max(r["s3"][1], 0.0)
            return workspace_volume(phi1, phi2, s_lo, s_hi)

        used = {n: (joints[n]["range"]["min"], joints[n]["range"]["max"]) for n in names}
        limits = {j.name: j.limits for j in self.joints}
        v_used, v_robot = volume(used), volume(limits)
        return {"equation": "seed 001 eq 5 (docs/equations.md §f.5), s3 clipped at 0",
                "ranges_used": {n: list(used[n]) for n in names},
                "limits": {n: list(limits[n]) for n in names},
                "volume_used_m3": v_used, "volume_robot_m3": v_robot,
                "share_of_robot": (v_used / v_robot) if v_robot else None}
