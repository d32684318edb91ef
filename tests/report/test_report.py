"""The trial report (mocap.report): PNG figures and one self-contained HTML page."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mocap.core.errors import InputFileError, MocapValueError
from mocap.report import FIGURES, write_report

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DATA_URI = re.compile(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


def n_colours(img) -> int:
    """Distinct 8-bit RGB colours of an image array (H, W, 3 or 4) with values in [0, 1]."""
    q = np.round(np.asarray(img)[..., :3] * 255).astype(np.uint32).reshape(-1, 3)
    return np.unique(q[:, 0] << 16 | q[:, 1] << 8 | q[:, 2]).size


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_SIGNATURE, "not a PNG file"
    assert data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def read_quality(trial: Path) -> dict:
    return json.loads((trial / "out" / "quality.json").read_text())


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A calibrated 8 s synthetic session: trial_01 through joint-inputs, trial_kin through
    triangulate + the kinematics pipeline (no joints), with out/metrics.json on trial_01."""
    from mocap.io.atomic import write_json_atomic
    from mocap.io.kinematics import read_kinematics
    from mocap.synth.session import write_session
    from mocap.conditioning.metrics import skill_metrics
    from mocap.pipeline.runner import load_pipeline, run_trial
    from mocap.pipeline.steps_camera import calibrate_folder, triangulate_trial
    from mocap.synth.lab import make_session

    root = tmp_path_factory.mktemp("report") / "session"
    write_session(make_session(seed=5, duration_s=8.0), root)
    calibrate_folder(root / "calib")
    kin = root / "trial_kin"
    kin.mkdir()
    for name in ("trial.toml", "points2d.csv"):
        shutil.copy(root / "trial_01" / name, kin / name)

    full = root / "trial_01"
    res = run_trial(load_pipeline(PIPELINES / "sar-forces.toml"), full)    # joint-inputs + the SAR
    assert res.status == "ok", res.reason
    # The report stage drew from the arrays it held; write_report below reads the files.
    shutil.copytree(full / "out" / "report", root / "pipeline_report")
    if not (full / "out" / "metrics.json").is_file():      # the pipeline may or may not write it yet
        k = read_kinematics(full / "out" / "kinematics.csv")
        i = k.marker("T2")
        body = skill_metrics(k.time_s, k.position_m[:, i], rate_hz=100.0, status=k.status[:, i])
        write_json_atomic(full / "out" / "metrics.json", {"format": "mocap.metrics/1", "signal": "marker T2", **body})

    triangulate_trial(kin)
    res = run_trial(load_pipeline(PIPELINES / "kinematics.toml"), kin)
    assert res.status == "ok", res.reason
    assert not (kin / "out" / "joints.csv").exists()
    return root


@pytest.fixture(scope="module")
def full_report(session):
    trial = session / "trial_01"
    return trial, write_report(trial)


@pytest.fixture(scope="module")
def kin_report(session):
    trial = session / "trial_kin"
    stale = trial / "out" / "report" / "joints.png"          # left over from an earlier run
    stale.parent.mkdir(parents=True, exist_ok=True)
    stale.write_bytes(b"old")
    return trial, write_report(trial)


# ------------------------------------------------------------------------- files

@pytest.mark.slow
def test_every_figure_and_the_page_are_written(full_report):
    trial, paths = full_report
    assert set(paths) == set(FIGURES) | {"html"}
    report_dir = trial / "out" / "report"
    for name in FIGURES:
        assert paths[name] == report_dir / f"{name}.png"
        assert paths[name].is_file()
    assert paths["html"] == report_dir / "report.html"
    assert sorted(p.name for p in report_dir.iterdir()) == sorted([f"{n}.png" for n in FIGURES] + ["report.html"])


@pytest.mark.slow
def test_figures_are_valid_images_of_sensible_size(full_report):
    import matplotlib.image as mpimg

    _, paths = full_report
    for name in FIGURES:
        data = paths[name].read_bytes()
        w, h = png_size(data)
        assert 700 <= w <= 1300 and 500 <= h <= 1000, (name, w, h)
        img = mpimg.imread(paths[name])
        assert img.shape[:2] == (h, w)
        rgb = img[..., :3].reshape(-1, 3)
        assert n_colours(img) > 50, f"{name}.png looks blank"
        assert (rgb.min(axis=1) < 0.5).mean() > 0.01, f"{name}.png has almost nothing drawn"


def unmatched_share(a, b, tol=0.1) -> float:
    """Share of the pixels of image ``a`` that no pixel of ``b`` within one pixel matches
    (all channels within ``tol``): what differs beyond a sub-pixel shift of lines and text."""
    a, b = np.asarray(a)[..., :3], np.asarray(b)[..., :3]
    H, W = a.shape[:2]
    pb = np.pad(b, ((1, 1), (1, 1), (0, 0)), mode="edge")
    best = np.full((H, W), np.inf)
    for dy in range(3):
        for dx in range(3):
            best = np.minimum(best, np.abs(a - pb[dy:dy + H, dx:dx + W]).max(axis=-1))
    return float((best > tol).mean())


@pytest.mark.slow
def test_pipeline_report_from_memory_draws_what_the_files_hold(full_report, session):
    """The report stage draws the tables it has just written without reading them back.
    The files round them (9 significant digits, _sd columns and markers3d.csv fewer), which
    may move a line or a tick label by a fraction of a pixel, nothing more: the figures
    drawn from the files are the same pictures. Two different figures differ by ~10 %."""
    import matplotlib.image as mpimg

    trial, paths = full_report
    from_memory = session / "pipeline_report"
    assert sorted(p.name for p in from_memory.glob("*.png")) == sorted(f"{n}.png" for n in FIGURES)
    for name in FIGURES:
        a, b = mpimg.imread(from_memory / f"{name}.png"), mpimg.imread(paths[name])
        assert a.shape == b.shape, name
        # The residual histogram's counts may change by one where a residual sits on a bin edge.
        most = 1e-2 if name == "residuals" else 1e-3
        assert unmatched_share(a, b) < most and unmatched_share(b, a) < most, name
    different = unmatched_share(mpimg.imread(paths["velocity"]), mpimg.imread(paths["acceleration"]))
    assert different > 0.05


@pytest.mark.slow
def test_page_is_self_contained_and_embeds_every_figure(full_report):
    _, paths = full_report
    page = paths["html"].read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>")
    for bad in ("http://", "https://", 'src="file', "src='file", "<link", "<script src", "url("):
        assert bad not in page, bad
    embedded = DATA_URI.findall(page)
    assert len(embedded) == len(FIGURES)
    # Every embedded image is exactly the PNG written beside the page, in page order.
    assert [base64.b64decode(e) for e in embedded] == [paths[n].read_bytes() for n in FIGURES]
    assert page.count("<img ") == len(FIGURES)
    for name in FIGURES:
        assert f"id='fig-{name}'" in page


@pytest.mark.slow
def test_page_shows_the_quality_figures(full_report):
    trial, paths = full_report
    page = paths["html"].read_text(encoding="utf-8")
    q = read_quality(trial)
    assert "<title>mocap report: trial_01</title>" in page
    assert "<h1>Trial report: trial_01</h1>" in page
    # Trocar in the calibration frame, in metres to 0.1 mm.
    trocar = "".join(f"<td>{v:.4f}</td>" for v in q["rcm"]["trocar_m"])
    assert trocar in page
    # Shaft length: mean and SD of the filtered distance, mm.
    filt = q["shaft"]["filtered"]
    assert f"<td>{filt['mean_m'] * 1e3:.2f}</td><td>{filt['sd_m'] * 1e3:.3f}</td>" in page
    assert f"<td>{q['shaft']['raw']['max_abs_dev_m'] * 1e3:.3f}</td>" in page
    # RCM miss distance and the trocar's conditioning and excursion.
    assert f"<td>{q['rcm']['miss_rms_m'] * 1e3:.3f}</td>" in page
    est = q["rcm"]["trocar_estimate"]
    assert f"<td>condition number</td><td>{est['condition_number']:.2f}</td>" in page
    assert f"<td>shaft excursion (°)</td><td>{est['excursion_deg']:.1f}</td>" in page
    # Calibration px per camera, reconstruction mm, reconstructed and filled shares.
    for cam, rms in q["calibration"]["rms_px"].items():
        tri = q["triangulation"]["cameras"][cam]
        assert f"<td>{cam}</td><td>{rms:.3f}</td><td>{tri['rms_px']:.3f}</td>" in page
    assert f"<td>{q['calibration']['reconstruction_rms_m'] * 1e3:.2f}</td>" in page
    for marker, g in q["gaps"]["markers"].items():
        share = q["triangulation"]["markers"][marker]["reconstructed_share"]
        assert f"<td>{marker}</td><td>{share * 100:.1f}</td>" in page
        # The table counts the samples of the final status (kinematics.csv); without samples
        # dropped by the filter they are the fill stage's shares.
        assert q["lowpass"]["n_samples_dropped"] == 0
        n = q["triangulation"]["n_frames"]
        assert (f"<td>{round(g['filled_share'] * n)}</td><td>{g['filled_share'] * 100:.1f}</td>"
                f"<td>{round(g['missing_share'] * n)}</td><td>{g['missing_share'] * 100:.1f}</td>") in page
    # Filter settings.
    assert f"<td>low-pass cut-off (Hz)</td><td>{q['lowpass']['cutoff_hz']:.2f}</td>" in page
    assert f"<td>low-pass effective order</td><td>{q['lowpass']['effective_order']}</td>" in page
    assert "id='warnings'" in page
    assert "No joints.csv" not in page


@pytest.mark.slow
def test_page_shows_the_metrics_table(full_report):
    trial, paths = full_report
    page = paths["html"].read_text(encoding="utf-8")
    m = json.loads((trial / "out" / "metrics.json").read_text())
    assert "id='metrics'" in page
    # with the uncertainty on: the raw value says so, the bias-corrected one sits beside it
    assert f"<td>path length (raw, noise included)</td><td>m</td><td>{m['path_length_m']:.4g}</td>" in page
    assert (f"<td>path length (bias-corrected)</td><td>m</td><td>{m['path_length_corrected_m']:.4g}</td>"
            f"") in page
    assert f"<td>mean speed (bias-corrected) sd</td><td>m/s</td><td>{m['mean_speed_corrected_sd_m_s']:.4g}</td>" in page
    assert "Compare trials with the corrected values" in page
    assert f"<td>peak speed</td><td>m/s</td><td>{m['peak_speed_m_s']:.4g}</td>" in page
    assert f"<td>n velocity peaks</td><td>–</td><td>{m['n_velocity_peaks']}</td>" in page


@pytest.mark.slow
def test_page_lists_pipeline_warnings(session, tmp_path):
    trial = tmp_path / "t"
    shutil.copytree(session / "trial_01" / "out", trial / "out")
    q = read_quality(trial)
    q["warnings"] = ["trocar excursion only 4.2° <& below 10°"]
    (trial / "out" / "quality.json").write_text(json.dumps(q))
    (trial / "out" / "kinematics.csv").unlink()                 # keep this test quick
    (trial / "out" / "joints.csv").unlink()
    page = write_report(trial, formats=("html",))["html"].read_text(encoding="utf-8")
    assert "<li>trocar excursion only 4.2° &lt;&amp; below 10°</li>" in page
    assert "No kinematics.csv" in page


# ------------------------------------------------------------------ other trials

@pytest.mark.slow
def test_kinematics_only_trial_has_no_joint_figures(kin_report):
    trial, paths = kin_report
    assert set(paths) == (set(FIGURES) - {"joints", "dynamics", "sar"}) | {"html"}
    report_dir = trial / "out" / "report"
    assert not (report_dir / "joints.png").exists(), "a stale joints.png from an earlier run must go"
    page = paths["html"].read_text(encoding="utf-8")
    assert len(DATA_URI.findall(page)) == len(FIGURES) - 3
    assert "id='fig-joints'" not in page
    assert "No joints.csv" in page
    assert "<li>joints: no joints.csv" in page
    assert "pipeline has no RCM stage" in page
    q = read_quality(trial)
    assert f"<td>{q['shaft']['filtered']['sd_m'] * 1e3:.3f}</td>" in page


@pytest.mark.slow
def test_residual_figure_reprojects_the_trial(full_report, session):
    """The per-camera residuals drawn are those the triangulation reported."""
    from mocap import report

    trial, _ = full_report
    o = report.data._load(trial)
    cams, frames, err = report.data._camera_residuals(o)
    tri = json.loads((trial / "out" / "triangulation.json").read_text())
    assert list(cams) == list(tri["cameras"])
    for c, name in enumerate(cams):
        e = err[c][np.isfinite(err[c])]
        assert np.sqrt(np.mean(e**2)) == pytest.approx(tri["cameras"][name]["rms_px"], rel=2e-3)
        assert np.median(e) == pytest.approx(tri["cameras"][name]["median_px"], rel=5e-3)


@pytest.mark.slow
def test_trial_with_only_markers3d_still_reports(session, tmp_path):
    """Without kinematics, joints or 2D data: path, positions and a residual summary."""
    trial = tmp_path / "only3d"
    (trial / "out").mkdir(parents=True)
    for name in ("markers3d.csv", "triangulation.json"):
        shutil.copy(session / "trial_01" / "out" / name, trial / "out" / name)
    paths = write_report(trial)
    assert set(paths) == {"path3d", "position", "residuals", "html"}
    page = paths["html"].read_text(encoding="utf-8")
    assert len(DATA_URI.findall(page)) == 3
    assert "No quality.json" in page and "No kinematics.csv" in page
    assert "could not be reprojected" in page
    assert "<li>velocity: no kinematics.csv" in page


def test_nothing_to_report_is_a_clear_error(tmp_path):
    trial = tmp_path / "empty_trial"
    trial.mkdir()
    with pytest.raises(InputFileError, match=r"out.*nothing to report.*mocap run") as exc:
        write_report(trial)
    assert exc.value.path == trial / "out"
    (trial / "out").mkdir()
    (trial / "out" / "notes.txt").write_text("x")
    with pytest.raises(InputFileError, match=r"kinematics\.csv, markers3d\.csv, joints\.csv or quality\.json"):
        write_report(trial)
    with pytest.raises(InputFileError, match="trial folder not found"):
        write_report(tmp_path / "nowhere")


def test_bad_json_names_the_file(tmp_path):
    out = tmp_path / "t" / "out"
    out.mkdir(parents=True)
    (out / "quality.json").write_text('{"rate_hz": 100,\n "rcm": }\n')
    with pytest.raises(InputFileError) as exc:
        write_report(tmp_path / "t")
    assert exc.value.path == out / "quality.json" and exc.value.row == 2


@pytest.mark.slow
def test_unknown_format_is_refused(full_report):
    trial, _ = full_report
    with pytest.raises(MocapValueError, match="unknown format 'pdf'"):
        write_report(trial, formats=("png", "pdf"))


@pytest.mark.slow
def test_html_only_elsewhere_is_deterministic(full_report, tmp_path):
    trial, paths = full_report
    got = write_report(trial, out_dir=tmp_path / "r", formats=("html",))
    assert got == {"html": tmp_path / "r" / "report.html"}
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["report.html"]
    assert got["html"].read_bytes() == paths["html"].read_bytes()


# ------------------------------------------------------------------ in a browser

def _browser():
    from conftest import client_program

    return client_program(("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"),
                          "Debian: apt-get install chromium")


def _run_browser(browser, tmp_path, *args):
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", f"--user-data-dir={tmp_path / 'profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)


@pytest.mark.slow
def test_page_renders_in_headless_chromium(full_report, tmp_path):
    import matplotlib.image as mpimg

    browser = _browser()
    _, paths = full_report
    url = paths["html"].resolve().as_uri()
    # The page's own script counts the images that decoded (naturalWidth > 0) once loaded.
    dom = _run_browser(browser, tmp_path, "--run-all-compositor-stages-before-draw", "--virtual-time-budget=10000",
                       "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    body = re.search(r"<body[^>]*>", dom.stdout)
    assert body, dom.stdout[:500]
    assert f'data-images-total="{len(FIGURES)}"' in body.group(0)
    assert f'data-images-loaded="{len(FIGURES)}"' in body.group(0)
    assert dom.stdout.count("<img ") == len(FIGURES)

    shot = tmp_path / "page.png"
    res = _run_browser(browser, tmp_path, f"--screenshot={shot}", "--window-size=1400,3000",
                       "--hide-scrollbars", url)
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    img = mpimg.imread(shot)
    assert img.shape[:2] == (3000, 1400)
    assert n_colours(img) > 100, "the screenshot is (nearly) one colour"


def test_metrics_section_says_which_values_are_raw_and_which_corrected(tmp_path):
    from mocap.report.data import _Outputs
    from mocap.report.page import _section_metrics

    raw = {"format": "mocap.metrics/1", "signal": "tip (RCM stage)", "path_length_m": 1.2, "mean_speed_m_s": 0.06}
    page = _section_metrics(_Outputs(trial_dir=tmp_path, out=tmp_path, metrics=raw))
    assert "<td>path length (raw, noise included)</td><td>m</td><td>1.2</td>" in page
    assert "no bias-corrected values were computed" in page
    both = {**raw, "raw_and_corrected": "…", "path_length_noise_bias_m": 0.2, "path_length_corrected_m": 1.0,
            "path_length_corrected_sd_m": 0.03}
    page = _section_metrics(_Outputs(trial_dir=tmp_path, out=tmp_path, metrics=both))
    assert "<td>path length (bias-corrected)</td><td>m</td><td>1</td>" in page
    assert "<td>path length (bias-corrected) sd</td><td>m</td><td>0.03</td>" in page
    assert "<td>path length noise bias</td><td>m</td><td>0.2</td>" in page
    assert "Compare trials with the corrected values" in page and "raw and corrected" not in page
