"""A wand-only calibration folder: ``calib.toml``, the wand, background and axis points.

docs/formats.md ("Wand-only calibration folder") describes the files:

* ``calib.toml``: ``[wand] length_m`` (required), ``markers`` (the two markers of a
  ``points2d.csv``); ``[cameras] image_size_px`` (one ``[W, H]`` or one per camera),
  ``camera_profile`` (read by :mod:`mocap.io.camera_profile`; it also gives the image sizes)
  and ``intrinsics`` (``"refine"`` / ``"fixed"``); ``[frame] axes``;
  ``[dltdv] image_height_px`` (xypts files with the lower-left pixel origin).
* ``wand_xypts.csv`` (DLTdv/Argus layout, ``pt1`` and ``pt2`` the wand's ends) or
  ``points2d.csv`` (long layout, the two ``[wand] markers``, default the first two).
* ``background_xypts.csv``: one unpaired point per row (``pt1_cam*`` columns).
* ``axis_xypts.csv``: the origin then the axis points, either as ``pt1, pt2, ...`` columns
  (averaged over rows) or, with ``pt1`` columns only, one point per row (easyWand's layout).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from .toml import read_toml

CALIB_TOML = "calib.toml"
WAND_FILES = ("wand_xypts.csv", "points2d.csv")
BACKGROUND_FILE = "background_xypts.csv"
AXIS_FILE = "axis_xypts.csv"
INTRINSICS = ("refine", "fixed")
#: The tables of calib.toml and their keys (docs/formats.md); anything else is refused.
CALIB_KEYS = {"wand": ("length_m", "markers"), "cameras": ("image_size_px", "camera_profile", "intrinsics"),
              "frame": ("axes", "origin_m"), "dltdv": ("image_height_px",)}


@dataclass(frozen=True)
class WandFolder:
    """What a wand-only calibration folder holds (pixels with the upper-left origin).

    Attributes
    ----------
    folder : Path
    config_path : Path
    wand_path : Path
    length_m : float
    cameras : tuple of str
    uv_px : ndarray, shape (C, T, 2, 2)
        The wand's two ends.
    frames : ndarray of int, shape (T,)
    image_size_px : list of (int, int)
        One per camera.
    profile_path : Path or None
    profiles : tuple of mocap.io.camera_profile.CameraProfile or None
        The lab's camera profile, one per camera, in mocap's upper-left pixels like ``uv_px``: the
        file is in the pixel origin of the folder's points, so with ``[dltdv] image_height_px`` it
        is flipped with them (:meth:`CameraProfile.flipped`).
    intrinsics : str
    axes : str or None
        ``[frame] axes`` text.
    origin_m : ndarray, shape (3,)
        ``[frame] origin_m``: the origin point's lab coordinates, metres (default zeros).
    background_uv_px : ndarray, shape (C, B, 2) or None
    axis_uv_px : ndarray, shape (C, K, 2) or None
    axis_path : Path or None
    image_height_px : float or None
    """

    folder: Path
    config_path: Path
    wand_path: Path
    length_m: float
    cameras: tuple
    uv_px: np.ndarray
    frames: np.ndarray
    image_size_px: list
    profile_path: Path | None
    profiles: tuple | None
    intrinsics: str
    axes: str | None
    origin_m: np.ndarray
    background_uv_px: np.ndarray | None
    axis_uv_px: np.ndarray | None
    axis_path: Path | None
    image_height_px: float | None


def is_wand_folder(folder) -> bool:
    """True for a calibration folder without ``object.csv`` that has ``calib.toml`` with ``[wand]``
    or a ``wand_xypts.csv``."""
    folder = Path(folder)
    if (folder / "object.csv").is_file():
        return False
    if (folder / "wand_xypts.csv").is_file():
        return True
    cfg = folder / CALIB_TOML
    return cfg.is_file() and "wand" in read_toml(cfg)


def _number(path, table, key, value, *, positive=True):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or \
            (positive and value <= 0):
        raise InputFileError(path, f"expected a positive number, got {value!r}", field=f"{table}.{key}")
    return float(value)


def _image_sizes(path, value, n_cameras):
    field = "cameras.image_size_px"
    if value is None:
        raise InputFileError(path, "missing: the image size [W, H] of the cameras (one pair, or one per camera; "
                                   "or a [cameras] camera_profile, which states it) starts the intrinsics",
                             field=field)
    arr = value if isinstance(value, list) else None
    if arr and len(arr) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in arr):
        pairs = [arr] * n_cameras
    elif arr and all(isinstance(p, list) and len(p) == 2 for p in arr):
        pairs = arr
        if len(pairs) != n_cameras:
            raise InputFileError(path, f"{len(pairs)} image sizes for {n_cameras} cameras", field=field)
    else:
        raise InputFileError(path, f"expected [W, H] or [[W, H], ...] in pixels, got {value!r}", field=field)
    out = []
    for p in pairs:
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in p):
            raise InputFileError(path, f"expected positive pixel sizes, got {p!r}", field=field)
        out.append((int(p[0]), int(p[1])))
    return out


def _xypts(path, image_height_px):
    from .points2d import read_xypts

    return read_xypts(path, image_height_px=image_height_px)


def read_wand_folder(folder) -> WandFolder:
    """Read a wand-only calibration folder (one-line :class:`InputFileError` naming the file and field)."""
    from .points2d import read_points2d

    folder = Path(folder)
    cfg_path = folder / CALIB_TOML
    if not cfg_path.is_file():
        raise InputFileError(cfg_path, "missing: a wand-only calibration needs calib.toml with [wand] length_m and "
                                       "[cameras] image_size_px (or camera_profile)")
    cfg = read_toml(cfg_path)
    for table, value in cfg.items():
        if table not in CALIB_KEYS:
            raise InputFileError(cfg_path, f"unknown table [{table}] (expected {', '.join(CALIB_KEYS)})", field=table)
        if not isinstance(value, dict):
            raise InputFileError(cfg_path, "expected a table", field=table)
        for key in value:
            if key not in CALIB_KEYS[table]:
                raise InputFileError(cfg_path, f"unknown key (expected one of {', '.join(CALIB_KEYS[table])})",
                                     field=f"{table}.{key}")
    wand = cfg.get("wand", {})
    if "length_m" not in wand:
        raise InputFileError(cfg_path, "missing: the wand's length (distance between its two markers), metres",
                             field="wand.length_m")
    length = _number(cfg_path, "wand", "length_m", wand["length_m"])
    dltdv = cfg.get("dltdv", {})
    height = dltdv.get("image_height_px")
    if height is not None:
        height = _number(cfg_path, "dltdv", "image_height_px", height)
    wand_path = next((folder / n for n in WAND_FILES if (folder / n).is_file()), None)
    if wand_path is None:
        raise InputFileError(folder, "no wand observations: expected wand_xypts.csv or points2d.csv")
    if wand_path.name == "wand_xypts.csv":
        obs = _xypts(wand_path, height)
        if len(obs.markers) != 2:
            raise InputFileError(wand_path, f"expected the wand's two ends pt1 and pt2, got {len(obs.markers)} "
                                            "points", field="pt3_cam1_X" if len(obs.markers) > 2 else "pt2_cam1_X")
        uv = obs.uv
    else:
        obs = read_points2d(wand_path, image_height_px=height)
        names = wand.get("markers")
        if names is None:
            names = list(obs.markers[:2])
        if not isinstance(names, list) or len(names) != 2 or any(m not in obs.markers for m in names):
            raise InputFileError(cfg_path, f"expected the two wand markers of {wand_path.name} (it has "
                                           f"{', '.join(obs.markers)}), got {names!r}", field="wand.markers")
        uv = obs.uv[:, :, [obs.markers.index(m) for m in names]]
    C = len(obs.cameras)
    cams_t = cfg.get("cameras", {})
    intr = cams_t.get("intrinsics", "refine")
    if intr not in INTRINSICS:
        raise InputFileError(cfg_path, f"expected 'refine' or 'fixed', got {intr!r}", field="cameras.intrinsics")
    prof_path, profiles = _profiles(cfg_path, folder, cams_t.get("camera_profile"), obs.cameras)
    if profiles is not None and height is not None:
        # easyWand / DLTdv7 folders are lower-left for the points and the profile alike
        profiles = tuple(p.flipped(height) for p in profiles)
    if profiles is None and intr == "fixed":
        raise InputFileError(cfg_path, "intrinsics = \"fixed\" needs [cameras] camera_profile (the intrinsics to "
                                       "hold)", field="cameras.intrinsics")
    if cams_t.get("image_size_px") is None and profiles is not None:
        sizes = [(int(p.width_px), int(p.height_px)) for p in profiles]
    else:
        sizes = _image_sizes(cfg_path, cams_t.get("image_size_px"), C)
        for c, p in enumerate(profiles or ()):
            if (int(p.width_px), int(p.height_px)) != sizes[c]:
                raise InputFileError(cfg_path, f"camera {c + 1}: image size {list(sizes[c])}, its profile "
                                               f"{prof_path.name} says {[int(p.width_px), int(p.height_px)]}",
                                     field="cameras.image_size_px")
    axes = cfg.get("frame", {}).get("axes")
    if axes is not None and not isinstance(axes, str):
        raise InputFileError(cfg_path, f"expected text such as \"origin,+z\", got {axes!r}", field="frame.axes")
    origin = cfg.get("frame", {}).get("origin_m", [0.0, 0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in origin)):
        raise InputFileError(cfg_path, f"expected the origin point's lab coordinates [x, y, z] in metres, got "
                                       f"{origin!r}", field="frame.origin_m")
    bg = None
    bg_path = folder / BACKGROUND_FILE
    if bg_path.is_file():
        b = _xypts(bg_path, height)
        if len(b.cameras) != C:
            raise InputFileError(bg_path, f"{len(b.cameras)} cameras, the wand file has {C}")
        if len(b.markers) != 1:
            raise InputFileError(bg_path, "expected one point per row (pt1 columns only)", field="pt2_cam1_X")
        bg = b.uv[:, :, 0]
    ax = None
    ax_path = folder / AXIS_FILE
    if ax_path.is_file():
        a = _xypts(ax_path, height)
        if len(a.cameras) != C:
            raise InputFileError(ax_path, f"{len(a.cameras)} cameras, the wand file has {C}")
        if axes is None:
            raise InputFileError(cfg_path, f"missing: {AXIS_FILE} is given, name its points in order, e.g. "
                                           "axes = \"origin,+z\" or \"origin,+x,+y\"", field="frame.axes")
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ax = np.nanmean(a.uv, axis=1) if len(a.markers) > 1 else a.uv[:, :, 0]
        _check_axis_seen(ax_path, ax, by_columns=len(a.markers) > 1)
    else:
        ax_path = None
    return WandFolder(folder=folder, config_path=cfg_path, wand_path=wand_path, length_m=length,
                      cameras=tuple(obs.cameras), uv_px=uv, frames=np.asarray(obs.frames), image_size_px=sizes,
                      profile_path=prof_path, profiles=profiles, intrinsics=intr, axes=axes,
                      origin_m=np.asarray(origin, dtype=float), background_uv_px=bg, axis_uv_px=ax,
                      axis_path=ax_path, image_height_px=height)


def _check_axis_seen(path, ax, *, by_columns):
    """Every axis point (C, K, 2) needs two or more cameras to be rebuilt: else name it."""
    n_seen = np.isfinite(ax).all(axis=-1).sum(axis=0)
    for k in np.flatnonzero(n_seen < 2):
        what = "the origin" if k == 0 else f"axis point {k}"
        if by_columns:
            raise InputFileError(path, f"{what} (pt{k + 1}) is seen by {int(n_seen[k])} camera(s), two or more "
                                       "needed to rebuild it", field=f"pt{k + 1}_cam1_X")
        raise InputFileError(path, f"{what} (pt1 of this row) is seen by {int(n_seen[k])} camera(s), two or more "
                                   "needed to rebuild it", row=int(k) + 2)


def _profiles(cfg_path, folder, name, cameras):
    """``[cameras] camera_profile``: its path and one :class:`CameraProfile` per camera, or (None, None)."""
    if name is None:
        return None, None
    from .camera_profile import read_camera_profile

    if not isinstance(name, str):
        raise InputFileError(cfg_path, f"expected a file name, got {name!r}", field="cameras.camera_profile")
    path = Path(name) if Path(name).is_absolute() else folder / name
    if not path.is_file():
        raise InputFileError(path, f"camera profile not found (named by [cameras] camera_profile in {cfg_path})")
    profiles = read_camera_profile(path)
    if len(profiles) != len(cameras):
        raise InputFileError(path, f"{len(profiles)} camera(s) in the profile, {len(cameras)} in the wand file "
                                   f"({', '.join(cameras)}): one line per camera, in the wand file's order")
    return path, profiles
