"""The ``mocap`` command line: thin typer commands over :mod:`mocap.pipeline`.

Exit status: 0 success; 1 a batch in which some trial failed; 2 bad input or
configuration (one line on stderr naming the file, row and field; warnings one line each
before it); 3 ``mocap run --strict`` with a trial whose verdict is doubtful (and none
failed); 130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM (one line; previous outputs
kept).
See docs/errors.md; every command and option: docs/cli.md (tests/test_cli_docs.py
compares it with this module).

Help texts are printed as written (``rich_markup_mode=None``: no rich markup, so
``[video]`` stays), on/off options are ``--x/--no-x`` pairs, and options that cannot go
together are refused before any input is read.
"""

from __future__ import annotations

import functools
import math
import sys
import warnings
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Multi-camera DLT capture of surgical tools: calibration, triangulation, kinematics, RCM joint inputs.",
)


def _print_version(value: bool):
    """``mocap --version``: the package version, before any command (nothing heavy imported)."""
    if value:
        from mocap import __version__

        print(f"mocap {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="Print the package version and exit."),
):
    """Multi-camera DLT capture of surgical tools: calibration, triangulation, kinematics, RCM joint inputs."""


#: Words a user may type after an on/off option (``--force true``): on/off options take no value.
_BOOLEAN_WORDS = frozenset({"true", "false", "yes", "no", "on", "off", "1", "0", "y", "n", "t", "f"})


def _refuse_flag_values(ctx, values, what: str) -> None:
    """Refuse a positional value spelt like a boolean that names no existing file or folder
    (``mocap run P T --force true`` gives the trial folders T and ``true``): one line naming
    the on/off option given, before any work."""
    from mocap.core.errors import OptionError

    for v in values:
        if str(v).lower() in _BOOLEAN_WORDS and not Path(v).exists():
            given = [p.opts[0] for p in ctx.command.params
                     if getattr(p, "is_flag", False) and p.secondary_opts and p.name != "version"
                     and _given(ctx, p.name)]
            if not given:         # no on/off option given: an ordinary missing folder, said later
                continue
            flag = given[0] if len(given) == 1 else " or ".join(given)
            raise OptionError(f"{what} {str(v)!r}: no such file or folder; on/off options take no value: "
                              f"write {given[0]} (or --no-{given[0][2:]}), not {flag} {v}")


def _given(ctx, name: str) -> bool:
    """Whether the option ``name`` was typed on the command line (not left at its default)."""
    return getattr(ctx.get_parameter_source(name), "name", None) == "COMMANDLINE"


def _progress_console():
    """The rich console a live progress display goes to: stderr when it is a terminal,
    else stdout when that is one, else None (no live display: logs get lines instead)."""
    from rich.console import Console

    for stream, on_stderr in ((sys.stderr, True), (sys.stdout, False)):
        if _isatty(stream):
            return Console(stderr=on_stderr)
    return None


def _progress_bar(*columns):
    """A transient rich progress bar on :func:`_progress_console`, disabled (nothing printed,
    not even a blank line) when neither stream is a terminal."""
    from rich.progress import Progress

    console = _progress_console()
    return Progress(*columns, transient=True, console=console, disable=console is None, **_redirects(console))


def _redirects(console):
    """What a live display on ``console`` captures: on stderr, not a piped stdout (it must go
    on to its pipe); on stdout, also stderr (printed above the bar), as rich does by default."""
    if console is None or not console.stderr:
        return {}
    return {"redirect_stdout": _isatty(sys.stdout)}


def _isatty(stream) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


def _warn_line(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def _guarded(func):
    """Map input errors to one line on stderr and exit status 2; print warnings as lines."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from mocap.core.errors import MocapValueError

        from mocap.pipeline.interrupt import signals_raise

        old = warnings.showwarning
        warnings.showwarning = _warn_line
        try:
            with warnings.catch_warnings(), signals_raise(final=True):
                warnings.simplefilter("default")
                warnings.showwarning = _warn_line
                return func(*args, **kwargs)
        except KeyboardInterrupt as exc:
            _interrupted(exc, "files being written were discarded; the previous outputs were kept")
        except MocapValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(2) from None
        except BrokenPipeError:  # output piped into `head` and the like: stop quietly
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise typer.Exit(0) from None
        except (OSError, UnicodeDecodeError) as exc:
            from mocap.core.errors import output_folder_error

            fault = output_folder_error(exc) if isinstance(exc, OSError) else None
            if fault is not None:
                print(f"error: {fault}", file=sys.stderr)
                raise typer.Exit(2) from None
            name = getattr(exc, "filename", None)
            print(f"error: {name + ': ' if name else ''}{getattr(exc, 'strerror', None) or exc}", file=sys.stderr)
            raise typer.Exit(2) from None
        finally:
            warnings.showwarning = old

    return wrapper


def _interrupted(exc, what):
    """One line for an interrupt, then exit status 130 (SIGINT) or 143 (SIGTERM)."""
    from mocap.pipeline.interrupt import exit_status, signal_name

    print(f"interrupted ({signal_name(exc)}): {what}", file=sys.stderr)
    raise typer.Exit(exit_status(exc)) from None


@app.command()
@_guarded
def synth(
    ctx: typer.Context,
    session_dir: Path = typer.Argument(..., help="Folder to create the synthetic session in."),
    seed: int = typer.Option(0, help="Random seed (same seed, same session)."),
    duration: float = typer.Option(20.0, "--duration", help="Trial duration, s."),
    pixel_noise: float = typer.Option(0.5, "--pixel-noise", help="SD of the digitising noise added to the "
                                      "points2d.csv files, px (not to the --video videos: they are rendered "
                                      "from the noise-free centres)."),
    gap_rate: float = typer.Option(0.03, "--gap-rate", help="Share of samples occluded per camera and marker."),
    distortion: float = typer.Option(0.0, "--distortion", help="Radial lens distortion k1 (0: none)."),
    trials: int = typer.Option(1, "--trials", help="Number of trials."),
    calib_frames: int = typer.Option(1, "--calib-frames", help="Frames of the static cube digitised (each with "
                                     "its own noise), averaged by mocap calibrate."),
    overwrite: bool = typer.Option(False, "--overwrite/--no-overwrite", help="Replace an existing non-empty folder."),
    video: bool = typer.Option(False, "--video/--no-video", help="Also render the cube and the trials as videos "
                               "(for mocap digitize)."),
    video_codec: str = typer.Option("FFV1", "--video-codec", help="With --video: FFV1 (lossless) or MJPG (small, "
                                    "~0.02 px worse)."),
    calibration: str = typer.Option("cube", "--calibration", help="cube (object.csv + points2d.csv) or wand (a wand "
                                    "waved through the volume, axis points and calib.toml; no object.csv)."),
    wand_frames: int = typer.Option(2000, "--wand-frames", help="With --calibration wand: wand frames (20 s at 100 Hz)."),
):
    """Write a deterministic synthetic lab session (truth in SESSION_DIR/truth/)."""
    from mocap.core.errors import OptionError

    if calibration not in ("cube", "wand"):
        raise OptionError(f"--calibration: expected 'cube' or 'wand', got {calibration!r}")
    if calibration == "wand" and video:
        raise OptionError("--calibration wand: the wand is not rendered; drop --video")
    if video and len(video_codec) != 4:
        raise OptionError(f"--video-codec: expected a four-character code such as FFV1 or MJPG, got {video_codec!r}")
    if video and _given(ctx, "pixel_noise"):
        print(f"warning: --pixel-noise {pixel_noise:g} applies to the points2d.csv files only; the --video videos "
              "are rendered from the noise-free marker centres, so a points2d.csv that mocap digitize finds in "
              "them does not carry it",
              file=sys.stderr)
    from mocap.synth.session import write_session
    from mocap.synth.lab import make_session

    session = make_session(seed=seed, duration_s=duration, pixel_noise_px=pixel_noise, gap_rate=gap_rate,
                           distortion_k1=distortion, n_trials=trials, calib_frames=calib_frames)
    if video:
        with _progress_bar() as bar:
            task = bar.add_task("rendering videos", total=trials * len(session.cameras.names))
            write_session(session, session_dir, overwrite=overwrite, video=True, video_codec=video_codec,
                          progress=lambda: bar.advance(task))
    elif calibration == "wand":
        from mocap.synth.wand import make_wand_calibration

        wand = make_wand_calibration(session.cameras, seed=seed, n_frames=wand_frames, pixel_noise_px=pixel_noise)
        write_session(session, session_dir, overwrite=overwrite, wand=wand)
    else:
        write_session(session, session_dir, overwrite=overwrite)
    print(f"synthetic session written to {session_dir} (seed {seed}, {trials} trial(s) of {duration:g} s"
          + (f", wand-only calibration of {wand_frames} frames)" if calibration == "wand" else ")"))


@app.command()
@_guarded
def calibrate(
    calib_dir: Path = typer.Argument(Path("calib"), help="Folder with object.csv and points2d.csv (or xypts.csv)."),
    object_file: Optional[Path] = typer.Option(None, "--object", help="Control points (default CALIB_DIR/object.csv, "
                                               "else the shipped 1 m cube)."),
    points: Optional[Path] = typer.Option(None, "--points", help="Digitised control points (default CALIB_DIR/points2d.csv)."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Default CALIB_DIR/calibration.json."),
    method: str = typer.Option("hartley", help="hartley (normalised SVD) or lstsq (plain 2n x 11, as DLTdv/vailá)."),
    refine: bool = typer.Option(False, "--refine/--no-refine", help="Nonlinear refinement of the reprojection error."),
    loo: bool = typer.Option(True, "--loo/--no-loo", help="Leave-one-out error."),
    image_height: Optional[float] = typer.Option(None, "--image-height", help="xypts.csv (and the --camera-profile) "
                                                 "with a lower-left origin: image height, px; --dltdv-out is then "
                                                 "written lower-left too."),
    dltdv_out: Optional[Path] = typer.Option(None, "--dltdv-out", help="Also write DLTdv/Argus coefficients (11 x C CSV) "
                                             "of the undistorted cameras, and with lens distortion the easyWand/DLTdv8 "
                                             "camera profile beside them (F's stem + _profile.txt)."),
    image_size: Optional[str] = typer.Option(None, "--image-size", help="W,H: the images' size in pixels, stated by "
                                             "the camera profile --dltdv-out writes for a Brown calibration."),
    camera_profile: Optional[Path] = typer.Option(None, "--camera-profile", help="easyWand/DLTdv8 camera profile: "
                                                  "undistort the control points with it, then DLT (as DLTdv8)."),
    wand: Optional[List[Path]] = typer.Option(None, "--wand", help="Trial folder whose tool markers refine every camera "
                                              "by bundle adjustment (repeatable)."),
    model: str = typer.Option("dlt", "--model", help="With --wand: dlt (11 parameters) or brown (pinhole with "
                              "Brown-Conrady distortion)."),
    wand_frames: Optional[int] = typer.Option(None, "--wand-frames", help="With --wand or a wand-only folder: frames "
                                              "in the adjustment (well spread), at least 20 [default: 400; 2000 on a "
                                              "wand-only folder]."),
    distortion: str = typer.Option("k1", "--distortion-terms", help="With --model brown: coefficients to estimate, "
                                   "comma-separated from k1,k2,p1,p2,k3."),
    distortion_test: bool = typer.Option(True, "--distortion-test/--no-distortion-test", help="With --model brown: "
                                         "leave out the terms the data do not determine (Wald test per term)."),
):
    """Calibrate every camera (11-parameter DLT) and write calibration.json; --wand refines them with the tool."""
    from mocap.core.errors import OptionError

    # Options that cannot go together: refused before any file is read (docs/errors.md).
    if method not in ("hartley", "lstsq"):
        raise OptionError(f"--method: expected 'hartley' or 'lstsq', got {method!r}")
    if model not in ("dlt", "brown"):
        raise OptionError(f"--model: expected 'dlt' or 'brown', got {model!r}")
    from mocap.io.wand import is_wand_folder

    wand_only = not wand and object_file is None and points is None and is_wand_folder(calib_dir)
    if model != "dlt" and not wand and not wand_only:
        raise OptionError("--model brown needs --wand TRIAL_DIR (the cube alone cannot fix lens distortion)")
    if wand_frames is not None and wand_frames < 20:
        raise OptionError(f"--wand-frames: expected at least 20 frames in the adjustment, got {wand_frames}")
    terms = tuple(t.strip() for t in distortion.split(",") if t.strip())
    size = None
    if image_size is not None:
        try:
            size = tuple(float(v) for v in image_size.replace("x", ",").split(","))
        except ValueError:
            size = ()
        if len(size) != 2 or not all(v > 0 for v in size):
            raise OptionError(f"--image-size: expected W,H in pixels (e.g. 1920,1080), got {image_size!r}")
    if model == "brown" and terms and dltdv_out is not None and size is None and not wand_only:
        raise OptionError(f"--dltdv-out with --model brown: the lens distortion it estimates ({','.join(terms)}) "
                          "goes into a camera profile beside the coefficients, and a profile states the image "
                          "size: give --image-size W,H")
    if camera_profile is not None and wand:
        raise OptionError("--camera-profile with --wand: the wand adjustment estimates the lenses itself; "
                          "give one of them")
    if model == "brown":
        from mocap.camera.distortion import DISTORTION_NAMES

        if any(t not in DISTORTION_NAMES for t in terms) or len(set(terms)) != len(terms):
            raise OptionError(f"--distortion-terms: expected distinct names from {','.join(DISTORTION_NAMES)}, "
                              f"got {distortion!r}")
    if wand_only:
        if image_height is not None:
            raise OptionError("--image-height on a wand-only folder: say that its xypts files are lower-left in "
                              "its calib.toml ([dltdv] image_height_px = H), which every file of the folder follows")
        if camera_profile is not None:
            raise OptionError("--camera-profile on a wand-only folder: name the profile in its calib.toml "
                              "([cameras] camera_profile = \"FILE\"), where it starts the intrinsics")
        return _calibrate_wand_only(calib_dir, model=model, output=output, dltdv_out=dltdv_out,
                                    max_frames=2000 if wand_frames is None else wand_frames,
                                    distortion_terms=terms, image_size_px=size, distortion_test=distortion_test)
    if wand:
        return _calibrate_with_wand(calib_dir, wand, model=model, object_path=object_file, points_path=points,
                                    output=output, method=method, leave_one_out=loo, image_height_px=image_height,
                                    dltdv_out=dltdv_out, max_frames=400 if wand_frames is None else wand_frames, refine=refine,
                                    distortion_terms=terms, image_size_px=size, distortion_test=distortion_test)
    from mocap.pipeline.steps_camera import calibrate_folder

    result, out, obj = calibrate_folder(calib_dir, object_path=object_file, points_path=points, output=output,
                                        method=method, refine=refine, leave_one_out=loo,
                                        image_height_px=image_height, dltdv_out=dltdv_out,
                                        camera_profile=camera_profile, image_size_px=size)
    print(f"object: {obj} ({len(result.marker_names)} control points), method {method}"
          + (", refined" if refine else ""))
    for name, sol, info in zip(result.cameras.names, result.solutions, result.cameras.info):
        before = f" (linear {sol.refined_from_rms_px:.3f})" if sol.refined_from_rms_px is not None else ""
        c = info["center_m"]
        print(f"  {name}: {sol.rms_px:.3f} px RMS{before} over {info['n_points']} points, "
              f"centre ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m")
    line = f"control points rebuilt: {result.reconstruction_rms_m * 1e3:.2f} mm RMS"
    if result.unrefined_reconstruction_rms_m is not None:
        line += f" (linear {result.unrefined_reconstruction_rms_m * 1e3:.2f} mm)"
    if result.leave_one_out_rms_m is not None:
        line += f", leave-one-out {result.leave_one_out_rms_m * 1e3:.2f} mm RMS"
    print(line)
    print(f"wrote {out}")
    _print_dltdv_out(result.cameras, dltdv_out)


def _print_dltdv_out(cams, dltdv_out):
    if dltdv_out is None:
        return
    from mocap.pipeline.steps_camera import needs_profile, profile_path_for

    extra = f" and camera profile {profile_path_for(dltdv_out)}" if needs_profile(cams) else ""
    print(f"wrote DLTdv/Argus coefficients {dltdv_out}{extra}")


def _calibrate_wand_only(calib_dir, **options):
    import warnings

    from mocap.pipeline.steps_camera import wand_only_calibrate_folder

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result, data, out, wf = wand_only_calibrate_folder(calib_dir, **options)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    w = data["wand_only"]
    print(f"wand only: {wf.wand_path.name}, {len(wf.cameras)} cameras, wand {wf.length_m * 1e3:.1f} mm, model "
          f"{result.model}, {w['n_frames_adjusted']} of {w['n_frames_usable']} usable frames adjusted, "
          f"{w['n_frames_dropped']} dropped as outliers")
    for c, cam in enumerate(data["cameras"]):
        f = cam["intrinsics"]["focal_px"]
        rms = "n/a" if cam["rms_px"] is None else f"{cam['rms_px']:.3f}"
        print(f"  {cam['name']}: reprojection {rms} px RMS over {cam['n_points']} points, focal "
              f"{f[0] if isinstance(f, list) else f:.1f} px")
    test = w.get("distortion_test")
    for name, t in (test or {}).get("terms", {}).items():
        what = "kept" if t["kept"] else "left out (the data do not determine it)"
        print(f"  distortion {name}: {what}, Wald chi-square {t['chi2']:.1f} for {t['dof']} cameras, "
              f"p = {t['p_value']:.2g} (kept below {test['p_threshold']:g})")
    print(f"wand score {data['wand_score']:.3f} (pixel noise {w['sigma_px']:.3f} px predicts "
          f"{w['wand_score_predicted']:.3f}); wand length bias {data['wand_length_bias_m'] * 1e3:+.3f} mm")
    print(f"lab frame: {'axis points ' + data['frame']['axes'] if data['frame']['source'] == 'axis points' else 'camera 1'}")
    print(f"wrote {out}")
    _print_dltdv_out(result.cameras, options.get("dltdv_out"))


def _calibrate_with_wand(calib_dir, wand_dirs, **options):
    from mocap.pipeline.steps_camera import wand_calibrate_folder

    cube, bundle, data, out, obj = wand_calibrate_folder(calib_dir, wand_dirs, **options)
    print(f"object: {obj} ({len(cube.marker_names)} control points); wand bundle adjustment, model {bundle.model}"
          f" ({bundle.parametrization}), {bundle.extra['n_frames']} frames, {bundle.extra['loss']} loss")
    print("  reprojection px RMS, before -> after:")
    for c, name in enumerate(bundle.cameras.names):
        print(f"  {name}: control points {bundle.cube_rms_before_px[c]:.3f} -> {bundle.cube_rms_after_px[c]:.3f}, "
              f"wand {bundle.wand_rms_before_px[c]:.3f} -> {bundle.wand_rms_after_px[c]:.3f}")
    print(f"  pixel noise {bundle.sigma_px:.3f} px, {bundle.n_outliers} wand observations beyond 5 sigma")
    test = bundle.extra.get("distortion_test")
    if test:
        for name, t in test["terms"].items():
            what = "kept" if t["kept"] else "left out (the data do not determine it)"
            print(f"  distortion {name}: {what}, Wald chi-square {t['chi2']:.1f} for {t['dof']} cameras, "
                  f"p = {t['p_value']:.2g} (kept below {test['p_threshold']:g})")
    for w in bundle.wands:
        how = "estimated" if w.distance_estimated else "given"
        print(f"  wand {w.name}: distance {w.distance_m * 1e3:.2f} mm ({how}), length SD "
              f"{w.length_sd_before_m * 1e3:.3f} -> {w.length_sd_after_m * 1e3:.3f} mm (pixel noise predicts "
              f"{w.length_sd_predicted_m * 1e3:.3f}), {w.n_frames_used} of {w.n_frames_usable} frames used")
    line = (f"control points rebuilt: {data['reconstruction_rms_m'] * 1e3:.2f} mm RMS "
            f"(cube only {cube.reconstruction_rms_m * 1e3:.2f})")
    if data.get("leave_one_out_rms_m") is not None and cube.leave_one_out_rms_m is not None:
        line += (f", leave-one-out {data['leave_one_out_rms_m'] * 1e3:.2f} mm RMS "
                 f"(cube only {cube.leave_one_out_rms_m * 1e3:.2f})")
    print(line)
    if bundle.extra.get("rejected"):
        print("wand refinement rejected: calibration.json holds the cube-only DLT (see the warning)")
    print(f"wrote {out}")
    _print_dltdv_out(bundle.cameras, options.get("dltdv_out"))


@app.command()
@_guarded
def triangulate(
    trial_dir: Path = typer.Argument(..., help="Trial folder (trial.toml, points2d.csv or xypts.csv)."),
    weighting: str = typer.Option("depth", help="depth (re-weight rows by 1/D, ~reprojection LS) or none."),
    reject_outliers: bool = typer.Option(False, "--reject-outliers/--no-reject-outliers", help="Drop a camera whose residual is an outlier."),
    outlier_px: Optional[float] = typer.Option(None, "--outlier-px", help="Outlier threshold, px (default 4 sigma)."),
    gross_px: Optional[float] = typer.Option(None, "--gross-error-px", help="Drop observations with a larger "
                                             "reprojection error, px (default: 20 x the calibration's RMS, at least "
                                             "10 px; inf: keep all)."),
    uncertainty: bool = typer.Option(True, "--uncertainty/--no-uncertainty",
                                     help="Write the x_sd_m, y_sd_m, z_sd_m columns (as the pipeline's triangulate "
                                          "stage does) or leave them out."),
):
    """Triangulate every frame and marker from all cameras that see it; write out/markers3d.csv
    (the file the pipeline's triangulate stage writes, SD columns included)."""
    from mocap.core.errors import MocapValueError
    from mocap.pipeline.steps_camera import triangulate_stage

    if weighting not in ("depth", "none"):
        raise MocapValueError(f"--weighting: expected 'depth' or 'none', got {weighting!r}")
    markers, summary = triangulate_stage(trial_dir, weighting=weighting, reject_outliers=reject_outliers,
                                         outlier_threshold_px=outlier_px, gross_error_px=gross_px,
                                         uncertainty=uncertainty)
    # before any printing: a closed stdout (`| head`) must not leave quality.json unmarked
    recorded = _record_standalone(trial_dir, "triangulate", {"weighting": (weighting, "depth"),
                                                             "reject_outliers": (reject_outliers, False),
                                                             "outlier_px": (outlier_px, None),
                                                             "gross_error_px": (gross_px, None),
                                                             "uncertainty": (uncertainty, True)},
                                  ["out/markers3d.csv", "out/triangulation.json"], section="triangulation",
                                  summary=summary)
    T, M = markers.points_m.shape[:2]
    print(f"{T} frames x {M} markers, {summary['reconstructed_share'] * 100:.1f} % of samples triangulated")
    cal = summary.get("calibration_quality", {})
    if cal.get("reconstruction_rms_m") is not None:
        loo = cal.get("leave_one_out_rms_m")
        print(f"  calibration: control points rebuilt to {cal['reconstruction_rms_m'] * 1e3:.2f} mm RMS"
              + (f", leave-one-out {loo * 1e3:.2f} mm" if loo is not None else ""))
    for name, c in summary["cameras"].items():
        rms = "-" if c["rms_px"] is None else f"{c['rms_px']:.3f} px RMS"
        rej = f", {c['n_rejected']} rejected" if c["n_rejected"] else ""
        print(f"  {name}: {rms} over {c['n_used']} observations{rej}")
    for name, m in summary["markers"].items():
        med = "-" if m["median_residual_px"] is None else f"{m['median_residual_px']:.3f} px median residual"
        print(f"  {name}: {m['reconstructed_share'] * 100:.1f} % triangulated, {med}")
    print(f"wrote {Path(trial_dir) / 'out' / 'markers3d.csv'}")
    if recorded:
        print(f"updated {recorded} (outputs changed after the pipeline run: the next `mocap run` runs this trial again)")


def _record_standalone(trial_dir, command, options, files, **kw):
    """Mark out/quality.json of an earlier pipeline run as no longer describing out/
    (mocap.pipeline.record); ``options``: name -> (value, default), the non-default ones recorded.
    Returns the quality.json path updated, or None."""
    from mocap.pipeline.record import record_standalone

    given = {k: v for k, (v, default) in options.items() if v != default}
    return record_standalone(trial_dir, command, given, files, **kw)


@app.command()
def run(
    ctx: typer.Context,
    pipeline: Path = typer.Argument(..., help="Pipeline file (pipelines/*.toml) or a shipped pipeline's name."),
    trials: list[Path] = typer.Argument(..., help="Trial folders."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes."),
    force: bool = typer.Option(False, "--force/--no-force", help="Re-run trials whose outputs are up to date."),
    quiet: bool = typer.Option(False, "--quiet/--no-quiet", "-q", help="No progress display (no bar, no progress lines)."),
    table: Optional[Path] = typer.Option(None, "--table", help="Also write the batch table (status, key figures, "
                                         "skill metrics per trial) as CSV."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Run the trials on a running Dask cluster: "
                                            "its scheduler's address (tcp://host:8786) or scheduler file. The workers "
                                            "must see the trial folders at the same paths (docs/cluster.md)."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help="local:N starts a Dask cluster of N worker "
                                          "processes on this machine (for Dask's dashboard)."),
    strict: bool = typer.Option(False, "--strict/--no-strict", help="Exit with status 3 when a trial's verdict is doubtful "
                                "(its reasons in quality.json verdict_reasons; docs/errors.md)."),
):
    """Run the stages of a pipeline file over one or many trials."""
    if jobs > 1:
        one_blas_thread_per_process()
    from mocap.core.errors import MocapValueError
    from mocap.pipeline.runner import load_pipeline

    try:
        _refuse_flag_values(ctx, [pipeline], "pipeline")
        _refuse_flag_values(ctx, trials, "trial folder")
        if table is not None and not Path(table).resolve().parent.is_dir():
            raise MocapValueError(f"--table: folder {Path(table).parent} does not exist")
        target = _cluster_target(scheduler, cluster, jobs)     # may contact a scheduler: after the cheap checks
        spec = load_pipeline(pipeline)
        results = _run_interruptibly(spec, trials, jobs=jobs, force=force, quiet=quiet, cluster=target)
    except MocapValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    for r in results:
        for w in r.warnings:
            print(f"warning: {r.trial}: {w}", file=sys.stderr)
        if r.moved:     # files of an earlier run that this one does not write (docs/formats.md)
            print(f"note: {r.trial}: moved {len(r.moved)} file(s) of an earlier run that this run does not write to "
                  f"{Path(r.trial) / 'out' / 'previous'}/: {', '.join(r.moved)}", file=sys.stderr)
    _print_results(results)
    if table is not None:
        _write_batch_table(table, results)
        print(f"wrote {table}")
    failed = [r for r in results if r.status == "failed"]
    if len(results) == 1 and failed:
        print(f"error: {failed[0].reason}", file=sys.stderr)
        raise typer.Exit(2 if failed[0].bad_input else 1)
    if failed:
        for r in failed:
            print(f"error: {r.reason if r.trial in r.reason else r.trial + ': ' + r.reason}", file=sys.stderr)
        raise typer.Exit(1)
    doubtful = [r for r in results if r.verdict == "doubtful"]
    if strict and doubtful:
        for r in doubtful:
            print(f"doubtful: {r.trial}: {'; '.join(r.verdict_reasons)}", file=sys.stderr)
        raise typer.Exit(EXIT_DOUBTFUL)


#: ``mocap run --strict``: some trial's verdict is doubtful (docs/errors.md).
EXIT_DOUBTFUL = 3


def one_blas_thread_per_process():
    """With --jobs N the trials already keep the cores busy: numpy's OpenBLAS (and OpenMP)
    threads on top of them would only spin (Dask's workers do the same). Set before numpy
    is imported, so the forked workers inherit it; a user's own setting is kept."""
    import os

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _run_interruptibly(spec, trials, *, jobs, force, quiet, cluster=None):
    """Sweep staging folders of dead runs (one line), then run; an interrupt is one line
    saying how many trials finished, exit 130 (SIGINT) or 143 (SIGTERM)."""
    from mocap.pipeline.interrupt import signals_raise
    from mocap.pipeline.runner import sweep_stale_staging

    try:
        with signals_raise(final=True):
            swept = sweep_stale_staging(trials)
            if swept:
                print(f"note: removed {len(swept)} staging folder(s) left by interrupted runs: "
                      f"{', '.join(str(p) for p in swept)}", file=sys.stderr)
            return _run_with_progress(spec, trials, jobs=jobs, force=force, quiet=quiet, cluster=cluster)
    except KeyboardInterrupt as exc:
        what = _unfinished(getattr(exc, "finished", None), len(trials))
        if cluster is not None:
            from mocap.pipeline.cluster import local_workers

            if local_workers(cluster) is None:    # a running cluster: its started tasks go on (docs/cluster.md)
                what += "; trials already running on the cluster's workers will still publish theirs"
        _interrupted(exc, what)


def _unfinished(finished, total) -> str:
    """What an interrupt of a batch left: how many trials finished, the others' outputs kept."""
    if finished is None:
        return "unfinished trials were not published; their previous outputs in out/ were kept"
    n, rest = len(finished), total - len(finished)
    if total == 1 and rest == 1:
        return "the trial was not published; its previous outputs in out/ were kept"
    of = f"{n} of {total} trial{'s' if total != 1 else ''} finished"
    if rest == 0:
        return f"{of}; nothing was left unpublished"
    if n == 0:
        return f"{of}; their previous outputs in out/ were kept"
    return (f"{of}; the other {rest} {'was' if rest == 1 else 'were'} not published, "
            f"{'its' if rest == 1 else 'their'} previous outputs in out/ were kept")


def _cluster_target(scheduler, cluster, jobs):
    """The Dask target of --scheduler / --cluster (None: this machine's processes), checked."""
    from mocap.core.errors import MocapValueError

    if jobs < 1:
        raise MocapValueError(f"--jobs: expected a number of worker processes >= 1, got {jobs}")
    if scheduler is None and cluster is None:
        return None
    if scheduler is not None and cluster is not None:
        raise MocapValueError("--scheduler and --cluster: give one of them (a running cluster, or local:N)")
    if jobs != 1:
        raise MocapValueError("--jobs: the Dask cluster's workers run the trials; drop --jobs with "
                              + ("--scheduler" if scheduler is not None else "--cluster"))
    from mocap.pipeline.cluster import check_target

    return check_target(scheduler, "--scheduler") if scheduler is not None else check_target(cluster, "--cluster")


def _run_with_progress(spec, trials, *, jobs, force, quiet, cluster=None):
    """Run with a progress display for a batch: a live bar on a terminal (stderr, else stdout),
    else one line per finished trial on stderr (``trial: status, seconds (k/n)``), for logs."""
    from mocap.pipeline.runner import run_pipeline

    stderr = sys.stderr  # the real one: rich's live display redirects sys.stderr to its console

    def note(message):
        print(f"note: {message}", file=stderr)

    if quiet or len(trials) == 1:
        return run_pipeline(spec, trials, jobs=jobs, force=force, cluster=cluster, on_note=note)
    console = _progress_console()
    if console is None:         # a log file or a pipe: lines, as the trials finish
        done = []

        def line(r):
            done.append(r)
            status = r.status + (" (doubtful)" if r.verdict == "doubtful" else "")
            print(f"{r.trial}: {status}, {r.seconds:.2f} s ({len(done)}/{len(trials)})", file=stderr, flush=True)

        return run_pipeline(spec, trials, jobs=jobs, force=force, cluster=cluster, on_note=note, on_result=line)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  transient=True, console=console, **_redirects(console)) as bar:
        task = bar.add_task(spec.name, total=len(trials))
        return run_pipeline(spec, trials, jobs=jobs, force=force, cluster=cluster, on_note=note,
                            on_result=lambda r: bar.update(task, advance=1, description=f"{spec.name}: {r.trial}"))


def _print_results(results):
    from rich.console import Console
    from rich.table import Table

    table = Table(show_edge=False, pad_edge=False, box=None)
    for col in ("trial", "status", "verdict", "n_warnings", "reason"):
        table.add_column(col, justify="right" if col == "n_warnings" else "left")
    keys = []
    for r in results:
        keys += [k for k in r.figures if k not in keys]
    for k in keys:
        table.add_column(k, justify="right")
    for r in results:
        reason = r.first_reason if len(r.first_reason) <= 60 else r.first_reason[:57] + "..."
        table.add_row(r.trial, r.status, r.verdict, str(r.n_warnings), reason, *[_fmt(r.figures.get(k)) for k in keys])
    Console(width=200, markup=False).print(table)   # a reason or trial name with [brackets] kept as written


def _write_batch_table(path, results):
    import json

    import pandas as pd

    from mocap.io.tables import write_table

    rows = []
    for r in results:
        row = {"trial": r.trial, "status": r.status, "verdict": r.verdict, "n_warnings": r.n_warnings,
               "reason": r.first_reason}
        for k, v in r.figures.items():
            row[k] = v
            if k == "triangulated_%":       # the column's round-1 name, kept for scripts that read it
                row["reconstructed_%"] = v
        m = Path(r.trial) / "out" / "metrics.json"
        if m.is_file():
            try:
                body = json.loads(m.read_text())
                row.update({k: v for k, v in body.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
            except ValueError:
                pass
        rows.append(row)
    write_table(path, pd.DataFrame(rows), float_format="%.6g")


def _fmt(x):
    if x is None:
        return "-"
    return f"{x:.3g}" if isinstance(x, float) else str(x)


@app.command()
@_guarded
def dynamics(
    trial_dir: Path = typer.Argument(..., help="Trial folder with out/joints.csv (from the joint-inputs pipeline)."),
    robot: str = typer.Option("rcm", help="rcm, sar (needs out/sar_joints.csv) or a robot TOML file."),
    mode: Optional[str] = typer.Option(None, help="decoupled (load from inverse dynamics) or coupled; default: the robot file's."),
    method: Optional[str] = typer.Option(None, help="servo (discrete PID at the servo rate; the shipped robots' "
                                         "default) or a continuous solve_ivp method, which the coupled mode needs: RK45 "
                                         "(Dormand-Prince 5(4)), RK23 (Bogacki-Shampine 3(2)), DOP853 (Dormand-Prince 8), "
                                         "Radau, BDF, LSODA; default: the robot file's."),
    simulate: bool = typer.Option(True, "--simulate/--no-simulate", help="Drive simulation (else inverse dynamics only)."),
    gaps: str = typer.Option("bridge", help="bridge interior gaps with a cubic spline, or error."),
    servo_rate: Optional[float] = typer.Option(None, help="Servo rate, Hz (method servo; default 1 kHz, docs/dynamics.md)."),
    reference: str = typer.Option("samples", help="samples (the joints as they are) or smoothed (local cubic fit)."),
):
    """Inverse dynamics and DC-motor + PID drives along a trial's joints: out/torques.csv, out/motors.csv."""
    import json

    from mocap.core.errors import InputFileError, MocapValueError, OptionError
    from mocap.core.robots import METHODS, MODES

    # The options first, those of the robot configuration included: refused before any data
    # is read, so that no warning about the data comes before the error (docs/errors.md).
    if mode is not None and mode not in MODES:
        raise OptionError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if method is not None and method not in METHODS:
        raise OptionError(f"--method: expected one of {', '.join(METHODS)}, got {method!r}")
    if gaps not in ("bridge", "error"):
        raise OptionError(f"--gaps: expected 'bridge' or 'error', got {gaps!r}")
    from mocap.io.robot import load_robot_config
    from mocap.pipeline.steps_robot import _resolve_robot
    from mocap.robot.drives import check_servo_mode
    from mocap.robot.dynamics import REFERENCES

    if reference not in REFERENCES:
        raise OptionError(f"--reference: expected one of {', '.join(REFERENCES)}, got {reference!r}")
    trial_dir = Path(trial_dir)
    sim = load_robot_config(_resolve_robot(robot, trial_dir)).simulation
    try:
        check_servo_mode(sim.mode if mode is None else mode, sim.method if method is None else method)
    except OptionError as exc:
        given = " ".join(f"--{k} {v}" for k, v in (("mode", mode), ("method", method)) if v is not None)
        default = "" if method is not None else f" with --method (robot {robot}'s default method is '{sim.method}')"
        raise OptionError(f"{given or '--robot ' + str(robot)}: {exc}{default}") from None
    from mocap.io.atomic import write_json_atomic
    from mocap.io.results import read_result_table
    from mocap.pipeline.steps_robot import dynamics_of_joints, recorded_stick

    src = trial_dir / "out" / ("sar_joints.csv" if robot == "sar" else "joints.csv")
    table = read_result_table(src)
    R, stick = None, None
    q = trial_dir / "out" / "quality.json"
    if q.is_file():
        try:
            recorded = json.loads(q.read_text())
            R = recorded.get("rcm", {}).get("frame_rotation") if robot != "sar" else None
            stick = recorded_stick(recorded.get("sar")) if robot == "sar" else None   # sar_joints.csv's stick
        except (ValueError, AttributeError) as exc:
            raise InputFileError(q, f"not valid JSON ({exc})") from None
    try:
        summary, paths = dynamics_of_joints(table, trial_dir, robot=robot, mode=mode, method=method,
                                            servo_rate_hz=servo_rate, reference=reference,
                                            simulate=simulate, gaps=gaps, frame_rotation=R, stick=stick)
    except (InputFileError, OptionError):   # an option error is no fault of joints.csv
        raise
    except MocapValueError as exc:
        raise InputFileError(src, str(exc)) from None
    write_json_atomic(trial_dir / "out" / "dynamics.json", summary)
    stale = trial_dir / "out" / "motors.csv"
    removed = []
    if not simulate and stale.is_file():     # drives of an earlier run: they would not match torques.csv
        stale.unlink()
        removed = [f"{Path('out') / stale.name} (removed: no drive simulation)"]
    # before any printing: a closed stdout (`| head`) must not leave quality.json unmarked
    recorded = _record_standalone(trial_dir, "dynamics", {"robot": (robot, "rcm"), "mode": (mode, None),
                                                          "method": (method, None), "simulate": (simulate, True),
                                                          "gaps": (gaps, "bridge"), "servo_rate": (servo_rate, None),
                                                          "reference": (reference, "samples")},
                                  [*paths, trial_dir / "out" / "dynamics.json", *removed], section="dynamics",
                                  summary=summary)
    print(f"robot {summary['robot']}, {summary['n_frames']} frames ({summary['duration_s']:.2f} s)"
          + (f", {summary['mode']} drives, {summary['method']}" if simulate else ", inverse dynamics only"))
    for j, t in summary["torques"].items():
        unit = "nm" if "peak_nm" in t else "n"
        print(f"  {j}: peak {t['peak_' + unit]:.3g} {'N·m' if unit == 'nm' else 'N'}, RMS {t['rms_' + unit]:.3g}")
    for msg in summary.get("exceeded", []):
        print(f"  sizing: {msg}")
    if simulate and summary.get("ok", True) and not summary.get("exceeded"):
        print("  drives within their ratings")
    for p in paths + [trial_dir / "out" / "dynamics.json"]:
        print(f"wrote {p}")
    if removed:
        print(f"removed {stale} (from an earlier run with a drive simulation)")
    if recorded:
        print(f"updated {recorded} (outputs changed after the pipeline run: the next `mocap run` runs this trial again)")


@app.command()
@_guarded
def digitize(
    folder: Path = typer.Argument(..., help="Trial folder (videos in trial.toml [video]) or, with --calibration, "
                                  "the calib/ folder (one video or image per camera in calib/video/)."),
    calibration: bool = typer.Option(False, "--calibration/--no-calibration", help="Digitise the calibration object instead of a trial."),
    seed: Optional[Path] = typer.Option(None, "--seed", help="Calibration: JSON {camera: {point: [u, v]}} of "
                                        "clicked points (default calib/video/seed.json when present)."),
    overlay: Optional[bool] = typer.Option(None, "--overlay/--no-overlay", show_default=False,
                                           help="Draw the detections for checking: "
                                           "out/overlay/<camera>.avi for a trial (default: trial.toml [video] "
                                           "overlay, true), CALIB_DIR/overlay/<camera>.png with --calibration "
                                           "(default: on)."),
    overwrite: bool = typer.Option(False, "--overwrite/--no-overwrite", help="Replace an existing points2d.csv (refused without it: "
                                   "it is the input of the pipeline / of mocap calibrate)."),
):
    """Find the reflective markers in the videos and write points2d.csv."""
    if seed is not None and not calibration:
        from mocap.core.errors import OptionError

        raise OptionError("--seed: a file of clicked cube points, for --calibration only (a trial's clicks go in "
                          "trial.toml [video.seed])")
    import json

    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

    from mocap.pipeline.digitize import digitize_calibration, digitize_trial, refuse_existing_points, sightings_summary
    from mocap.core.errors import InputFileError

    folder = Path(folder)
    out = folder / "points2d.csv"
    if not overwrite:
        refuse_existing_points(out)          # before the progress bar: one line, exit 2
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with _progress_bar(*columns) as bar:
        task = bar.add_task(f"digitising {folder}", total=None)

        def progress(done, total):
            bar.update(task, completed=done, total=total)

        if calibration:
            seed_path = seed if seed is not None else folder / "video" / "seed.json"
            clicks = None
            if seed is not None or seed_path.is_file():
                try:
                    clicks = json.loads(Path(seed_path).read_text())
                except FileNotFoundError:
                    raise InputFileError(seed_path, "file not found") from None
                except ValueError as exc:
                    raise InputFileError(seed_path, f"not valid JSON ({exc})") from None
            obs = digitize_calibration(folder, seed=clicks, overlay=overlay is not False, progress=progress, overwrite=overwrite)
            found = sightings_summary(obs.seen)
        else:
            obs, rep = digitize_trial(folder, overlay=overlay, progress=progress, overwrite=overwrite,
                                      return_report=True)
            found = rep["sightings"]
    seen = obs.seen
    head = f"{len(obs.cameras)} cameras x {seen.shape[1]} frames x {len(obs.markers)} markers: "
    if found["denominator"] == "visible":
        extra = found["found_not_visible"]
        print(head + f"{found['found_visible']} of {found['visible']} visible marker sightings found"
              + (f" ({100 * found['found_share']:.2f} %)" if found["found_share"] is not None else "")
              + f"; visibility from the synthetic truth {found['visibility_from']}"
              + (f"; {extra} found where the truth has the marker occluded" if extra else ""))
    else:
        print(head + f"{found['found']} marker sightings found, {100 * found['found_share']:.1f} % of the "
              f"{found['slots']} camera-frame-marker slots (occluded markers count in this denominator: "
              "the video cannot tell them from missed ones)")
    for c, cam in enumerate(obs.cameras):
        print(f"  {cam}: {int(seen[c].sum())} observations")
    print(f"wrote {out}")


@app.command()
@_guarded
def report(
    ctx: typer.Context,
    trial_dirs: list[Path] = typer.Argument(..., help="Processed trial folder(s)."),
    html_only: bool = typer.Option(False, "--html-only/--no-html-only", help="Only report.html (figures embedded), no PNG files."),
):
    """Figures (PNG), one self-contained HTML page and out/metrics.json for each trial."""
    _refuse_flag_values(ctx, trial_dirs, "trial folder")
    from mocap.report import write_report
    from mocap.pipeline.steps_output import metrics_from_outputs

    for trial in trial_dirs:
        if not (Path(trial) / "out" / "metrics.json").is_file():
            m = metrics_from_outputs(trial)
            if m is not None:
                print(f"wrote {m}")
        from mocap.report import FIGURES

        earlier = [n for n in FIGURES if (Path(trial) / "out" / "report" / f"{n}.png").is_file()] if html_only else []
        paths = write_report(trial, formats=("html",) if html_only else ("png", "html"))
        n_png = len(paths) - 1
        print(f"{trial}: wrote {paths['html']}" + (f" and {n_png} figures (PNG)" if n_png else "")
              + (f"; removed the {len(earlier)} figure PNGs of an earlier report (the page embeds its own)"
                 if earlier else ""))


@app.command()
@_guarded
def study(
    ctx: typer.Context,
    trial_dirs: list[Path] = typer.Argument(..., help="Processed trial folders (their out/ from mocap run)."),
    out: Path = typer.Option(..., "--out", help="Study folder: study.json, study.csv, report.html (and cache/)."),
    robot: Optional[str] = typer.Option(None, "--robot", help="rcm, sar or a robot TOML file: joints, limits, "
                                        "ratings; default: the robot of the first trial's dynamics."),
    motors: Optional[Path] = typer.Option(None, "--motors", help="MOTORS.toml: candidate drives per joint "
                                          "(format mocap.motors/1) to size against the study."),
    group_by: Optional[str] = typer.Option(None, "--group-by", help="A key of trial.toml's [study] table "
                                           "(e.g. surgeon): the study per value too."),
    include_doubtful: bool = typer.Option(False, "--include-doubtful/--no-include-doubtful",
                                          help="Aggregate trials whose verdict is doubtful too (default: listed, "
                                          "left out)."),
    window: float = typer.Option(30.0, "--window", help="Sliding window of the thermal RMS checks, s."),
):
    """Joint envelopes and drive sizing across processed trials: study.json, study.csv, report.html."""
    _refuse_flag_values(ctx, trial_dirs, "trial folder")
    from mocap.pipeline.study import run_study

    def told(trial, error):
        if error is not None:
            print(f"error: {error}", file=sys.stderr)

    res = run_study(trial_dirs, out, robot=robot, motors=motors, group_by=group_by,
                    include_doubtful=include_doubtful, window_s=window, on_trial=told)
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for e in res.excluded:
        why = e["reasons"][0] if e["reasons"] else ""
        print(f"left out: {e['trial']} (verdict {e['verdict']}{': ' + why if why else ''}; --include-doubtful "
              "takes it)")
    for j, name in res.lightest.items():
        print(f"{j}: lightest passing candidate: {name or 'none'}")
    print(f"study of {len(res.included)} trial(s): wrote " + ", ".join(str(p) for p in res.files.values()))
    if res.unreadable:
        raise typer.Exit(1)


sar_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Surgical assistance robot: inertial identification and tip force.")
app.add_typer(sar_app, name="sar")


@sar_app.command("identify")
@_guarded
def sar_identify(
    samples: Path = typer.Argument(..., help="CSV of static poses: ax_m..az_m, bx_m..bz_m, fx_n..fz_n (frame 0, Y up)."),
    method: str = typer.Option("lstsq", help="lstsq (stacked 2n x 2, §c) or regression (horizontal protocol, eqs 25-28)."),
    g: float = typer.Option(9.81, help="Gravity, m/s^2."),
    sensor_sd_n: Optional[str] = typer.Option(None, "--sensor-sd-n", help="Sensor noise SD per sensor axis, N "
                                              "('0.2,0.2,0.8' for the HEX-6, or one number): standard errors "
                                              "propagated from it instead of from the residual scatter."),
    sensor_mount: str = typer.Option("Zhoriz", help="Sensor mounting for --sensor-sd-n: Zhoriz or Zvert."),
):
    """Identify the manipulator's mass and centre of mass; prints JSON."""
    import json

    from mocap.core.errors import InputFileError, MocapValueError, OptionError
    from mocap.io.atomic import to_jsonable
    from mocap.io.sar import read_sar_samples
    from mocap.robot.sar import SENSOR_MOUNTINGS, identify_inertial, sensor_noise_cov

    if method not in ("lstsq", "regression"):
        raise MocapValueError(f"--method: expected 'lstsq' or 'regression', got {method!r}")
    force_cov = None
    if sensor_sd_n is not None:
        if sensor_mount not in SENSOR_MOUNTINGS:
            raise OptionError(f"--sensor-mount: expected {' or '.join(SENSOR_MOUNTINGS)}, got {sensor_mount!r}")
        try:
            sd = [float(v) for v in sensor_sd_n.split(",")]
        except ValueError:
            sd = []
        if len(sd) not in (1, 3) or not all(math.isfinite(v) and v > 0 for v in sd):
            raise OptionError(f"--sensor-sd-n: expected one or three positive numbers (N), got {sensor_sd_n!r}")
        force_cov = sensor_noise_cov(R_0S=sensor_mount, sigma_n=sd if len(sd) == 3 else sd[0])
    A, B, F, _ = read_sar_samples(samples)
    try:
        est = identify_inertial(A, B, F, method=method, g=g, force_cov_n2=force_cov)
    except MocapValueError as exc:
        raise InputFileError(samples, str(exc)) from None
    out = {k: getattr(est, k) for k in ("mass_kg", "com_m", "mass_se_kg", "com_se_m", "correlation",
                                         "residual_rms_n", "lateral_rms_n", "condition_number", "b0_n", "b1_nm",
                                         "sign_ok", "method", "n_poses", "se_source", "se_dof")}
    out["samples"] = str(samples)
    print(json.dumps(to_jsonable(out), indent=2))


@sar_app.command("tip-force")
@_guarded
def sar_tip_force(
    trajectory: Path = typer.Argument(..., help="CSV like the identification samples, one row per sample (frame, time_s optional)."),
    mass_kg: Optional[float] = typer.Option(None, "--mass-kg", help="Manipulator mass, kg."),
    com_m: Optional[float] = typer.Option(None, "--com-m", help="|AC|, COM distance from the U-joint centre, m."),
    length_m: float = typer.Option(..., "--length-m", help="Manipulator length |AD|, m."),
    identification: Optional[Path] = typer.Option(None, "--identification", help="JSON from `mocap sar identify` "
                                                  "(instead of --mass-kg/--com-m)."),
    method: str = typer.Option("lstsq", help="lstsq (6 x 5, §d.1) or closed-form (§d.2)."),
    margin_m: float = typer.Option(0.05, "--margin-m", help="Flag poses with L - |AB| below this (tip near the support)."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Default: TRAJECTORY with suffix _tipforce.csv."),
):
    """Estimate the force at the manipulator's tip from the sensor force along a trajectory."""
    import json

    import numpy as np
    import pandas as pd

    from mocap.core.errors import InputFileError, MocapValueError
    from mocap.io.sar import read_sar_samples, vector_columns
    from mocap.io.tables import write_table
    from mocap.robot.sar import estimate_tip_force

    if method not in ("lstsq", "closed-form", "closed_form"):
        raise MocapValueError(f"--method: expected 'lstsq' or 'closed-form', got {method!r}")
    if identification is not None:
        try:
            ident = json.loads(Path(identification).read_text())
            mass_kg = float(ident["mass_kg"]) if mass_kg is None else mass_kg
            com_m = float(ident["com_m"]) if com_m is None else com_m
        except FileNotFoundError:
            raise InputFileError(identification, "file not found") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise InputFileError(identification, f"expected JSON with mass_kg and com_m ({exc})") from None
    if mass_kg is None or com_m is None:
        raise MocapValueError("give --mass-kg and --com-m, or --identification FILE.json")
    A, B, F, extra = read_sar_samples(trajectory)
    try:
        est = estimate_tip_force(A, B, F, mass_kg=mass_kg, com_m=com_m, L=length_m,
                                 method=method.replace("-", "_"), margin_m=margin_m)
    except MocapValueError as exc:
        raise InputFileError(trajectory, str(exc)) from None
    df = pd.concat([extra.reset_index(drop=True), pd.DataFrame({
        **vector_columns("fd", "n", est.force_n), **vector_columns("fb", "n", est.support_force_n),
        "valid": est.valid.astype(int), "reason": est.reason, "noise_gain": est.noise_gain})], axis=1)
    output = Path(output) if output else trajectory.with_name(trajectory.stem + "_tipforce.csv")
    write_table(output, df)
    n_bad = int((~est.valid).sum())
    mag = np.linalg.norm(est.force_n[est.valid], axis=1)
    print(f"{len(df)} samples, {n_bad} flagged singular (not solved)"
          + (f"; |F_D| median {np.median(mag):.3f} N, max {mag.max():.3f} N" if mag.size else ""))
    print(f"wrote {output}")


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
