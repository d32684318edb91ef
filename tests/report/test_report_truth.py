"""The report of `mocap run` tells the truth: every warning, the skipped stages, a dynamics
table, and counts that agree between the tables, the figure captions and the CSV files.

The page is parsed as HTML (tables and captions), and every count is checked against the
trial's own output files, counted here with pandas."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[2]


class Page(HTMLParser):
    """Tables (by class), list items (by list id), captions and spans (by id) of a page."""

    def __init__(self, text):
        super().__init__()
        self.tables, self.lists, self.captions, self.spans = {}, {}, [], {}
        self._stack, self._cell, self._table, self._list, self._span = [], None, None, None, None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table = []
            self.tables.setdefault(a.get("class", ""), []).append(self._table)
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "ul" and a.get("id"):
            self._list = self.lists.setdefault(a["id"], [])
        elif tag == "li" and self._list is not None:
            self._cell = ""
        elif tag == "figcaption":
            self._cell = ""
        elif tag == "span" and a.get("id"):
            self._span, self._cell = a["id"], ""
        self._stack.append(tag)

    def handle_endtag(self, tag):
        self._stack.pop()
        if tag in ("td", "th") and self._table is not None:
            self._table[-1].append(self._cell)
            self._cell = None
        elif tag == "table":
            self._table = None
        elif tag == "li" and self._list is not None:
            self._list.append(self._cell)
            self._cell = None
        elif tag == "ul":
            self._list = None
        elif tag == "figcaption":
            self.captions.append(self._cell)
            self._cell = None
        elif tag == "span" and self._span:
            self.spans[self._span] = self._cell
            self._span, self._cell = None, None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def rows(table):
    head, *body = table
    return [dict(zip(head, r)) for r in body]


def _run_session(tmp_path_factory, name, pipeline_text=None):
    from helpers import make_calibrated_session

    root = tmp_path_factory.mktemp(name) / "session"
    make_calibrated_session(root, seed=5, duration_s=6.0)
    pipeline = REPO / "pipelines" / "joint-inputs.toml"
    if pipeline_text is not None:
        pipeline = root.parent / "pipeline.toml"
        pipeline.write_text(pipeline_text)
    exe = Path(sys.executable).with_name("mocap")
    p = subprocess.run([str(exe), "run", str(pipeline), str(root / "trial_01")],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    return root / "trial_01"


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    """A 6 s synthetic trial through joint-inputs by `mocap run` (report stage included)."""
    return _run_session(tmp_path_factory, "truth")


@pytest.fixture(scope="module")
def trial_off(tmp_path_factory):
    """The same with the reconstruct stage off: its long occlusion stays a gap (missing
    samples, frames the dynamics bridges)."""
    text = (REPO / "pipelines" / "joint-inputs.toml").read_text()
    assert text.count("enabled = true") == 1
    return _run_session(tmp_path_factory, "truth_off", text.replace("enabled = true", "enabled = false"))


@pytest.fixture(scope="module")
def page(trial):
    return Page((trial / "out" / "report" / "report.html").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def quality(trial):
    return json.loads((trial / "out" / "quality.json").read_text())


@pytest.fixture(scope="module")
def page_off(trial_off):
    return Page((trial_off / "out" / "report" / "report.html").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def quality_off(trial_off):
    return json.loads((trial_off / "out" / "quality.json").read_text())


@pytest.mark.slow
def test_the_page_lists_every_warning_of_quality_json(page_off, quality_off):
    page, quality = page_off, quality_off
    assert quality["warnings"], "the synthetic trial has bridged frames: at least one warning"
    assert page.lists["warning-list"] == quality["warnings"]
    assert page.spans["n-warnings"] == str(len(quality["warnings"]))
    assert quality["skipped"] == {}


@pytest.mark.slow
@pytest.mark.parametrize("off", [False, True], ids=["reconstruct", "reconstruct-off"])
def test_sample_counts_agree_between_table_caption_and_kinematics_csv(off, request):
    trial = request.getfixturevalue("trial_off" if off else "trial")
    page = request.getfixturevalue("page_off" if off else "page")
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    per = k.groupby("marker")["status"].value_counts().unstack(fill_value=0)
    table = {r["marker"]: r for r in rows(page.tables["markers"][0])}
    for marker, counts in per.iterrows():
        assert int(table[marker]["filled samples"]) == counts.get("filled", 0)
        assert int(table[marker]["missing samples"]) == counts.get("missing", 0)
        if not off:
            assert int(table[marker]["from the tool's pose"]) == counts.get("reconstructed", 0)
    n_filled, n_missing = int((k["status"] == "filled").sum()), int((k["status"] == "missing").sum())
    n_pose = int((k["status"] == "reconstructed").sum())
    if off:
        assert n_missing > 0 and n_pose == 0 and "n-pose" not in page.spans
    else:
        assert n_pose > 0 and page.spans["n-pose"] == str(n_pose)
    assert page.spans["n-filled"] == str(n_filled) and page.spans["n-missing"] == str(n_missing)
    caption = next(c for c in page.captions if "(position.png)" in c)
    assert f"{n_filled} filled and {n_missing} missing samples" in caption


@pytest.mark.slow
def test_dynamics_table_against_motors_and_torques_csv(trial_off, page_off, quality_off):
    trial, page, quality = trial_off, page_off, quality_off          # with frames to bridge
    motors = pd.read_csv(trial / "out" / "motors.csv")
    torques = pd.read_csv(trial / "out" / "torques.csv")
    table = {r["joint"]: r for r in rows(page.tables["drives"][0])}
    ratings = quality["dynamics"]["ratings"]
    caption = next(c for c in page.captions if "(dynamics.png)" in c)
    for joint in ("phi1", "phi2", "s3"):
        n_sat = int(motors[f"{joint}_saturated"].sum())
        assert int(table[joint]["saturated samples"]) == n_sat
        assert f"{joint}: {n_sat} of {len(motors)}" in caption
        peak, rating = (float(v) for v in table[joint]["peak speed / rating (rad/s)"].split(" / "))
        assert peak == pytest.approx(motors[f"{joint}_speed_rad_s"].abs().max(), rel=1e-3)
        assert rating == pytest.approx(ratings[joint]["max_speed_rad_s"], rel=1e-3)
        vpeak, vrating = (float(v) for v in table[joint]["peak voltage demand / rating (V)"].split(" / "))
        assert vrating == 24.0 and vpeak >= motors[f"{joint}_voltage_v"].abs().max() * (1 - 1e-3)
    kv = {r["quantity"]: r["value"] for t in page.tables["kv"] for r in rows(t) if "quantity" in r}
    assert int(kv["frames bridged (cubic spline across gaps)"]) == int(torques["bridged"].sum()) > 0
    within = all(not d["exceeded"] for d in quality["dynamics"]["drives"].values())
    assert ("Every drive stays within its ratings." in (trial / "out" / "report" / "report.html").read_text()) \
        == within


@pytest.mark.slow
def test_skipped_stages_are_listed_with_their_reason(tmp_path):
    """A trial whose 3D data has no tool: the tool stages skip, the page says why."""
    import numpy as np

    from mocap.pipeline.runner import load_pipeline, run_trial

    T = 300
    t = np.arange(T) / 100.0
    trial = tmp_path / "wand"
    trial.mkdir()
    pd.DataFrame({"frame": np.arange(T), "time_s": t, "marker": "W", "x_m": np.sin(t), "y_m": 0.1 * t,
                  "z_m": 1.0}).to_csv(trial / "markers3d.csv", index=False)
    res = run_trial(load_pipeline(REPO / "pipelines" / "joint-inputs.toml"), trial)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    page = Page((trial / "out" / "report" / "report.html").read_text(encoding="utf-8"))
    listed = dict(r for r in page.tables["skipped"][0][1:])
    assert listed == q["skipped"]
    assert set(listed) == {"shaft_check", "rcm", "export", "metrics", "dynamics"}
    assert re.search("T1 / T2", listed["rcm"])
