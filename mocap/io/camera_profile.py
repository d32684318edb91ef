"""Camera profiles of easyWand, DLTdv8 and Argus: one camera's lens per line.

A profile is a text file with one line per camera and twelve numbers on each line::

    cam  f  width  height  ppx  ppy  AR  k1  k2  t1  t2  k3

``cam`` is the camera's number (1, 2, ...), ``f`` the focal length in pixels, ``width``
and ``height`` the image size in pixels, ``ppx, ppy`` the principal point in pixels,
``AR`` the pixel aspect ratio (``fy = AR · f``;
1 for square pixels), ``k1 k2 k3`` the radial and ``t1 t2`` the tangential distortion
coefficients in normalised image coordinates. ``k1 k2 t1 t2 k3`` is OpenCV's
``distCoeffs`` order (``t1, t2`` = OpenCV's ``p1, p2``), so :meth:`CameraProfile.camera_matrix`
and :meth:`CameraProfile.distortion` go to :mod:`mocap.camera.distortion` unchanged.

easyWand and DLTdv8 write and read this layout; Argus's pinhole profiles are the same
twelve columns (Argus also has omnidirectional profiles, with more columns, which are not
read here). Numbers are separated by spaces, tabs or commas; blank lines and lines
starting with ``#`` are skipped.

A profile is in the pixel origin of the points it comes with: DLTdv7 and easyWand work
in lower-left pixels, for the points and the profile alike, DLTdv8 in upper-left ones.
Where the points are lower-left (``[dltdv] image_height_px``) and flipped to mocap's
upper-left origin, the profile is flipped with them (:meth:`CameraProfile.flipped`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from .atomic import write_text_atomic
from .tables import check_input_file

#: The twelve fields of a profile line, in order.
PROFILE_FIELDS = ("cam", "f", "width", "height", "ppx", "ppy", "AR", "k1", "k2", "t1", "t2", "k3")

_SEP = re.compile(r"[\s,;]+")


@dataclass(frozen=True)
class CameraProfile:
    """One camera's lens, as a profile line states it.

    Attributes
    ----------
    camera : int
        The camera's number in the profile (1-based).
    focal_px : float
        Focal length ``f``, pixels (horizontal; vertical is ``aspect_ratio · f``).
    width_px, height_px : float
        Image size, pixels.
    ppx_px, ppy_px : float
        Principal point, pixels (in the pixel origin of the points the profile is used with).
    aspect_ratio : float
        ``fy / fx``.
    k1, k2, t1, t2, k3 : float
        Distortion coefficients (normalised coordinates; ``t1, t2`` = OpenCV's ``p1, p2``).
    """

    camera: int
    focal_px: float
    width_px: float
    height_px: float
    ppx_px: float
    ppy_px: float
    aspect_ratio: float = 1.0
    k1: float = 0.0
    k2: float = 0.0
    t1: float = 0.0
    t2: float = 0.0
    k3: float = 0.0

    def camera_matrix(self) -> np.ndarray:
        """``K = [[f, 0, ppx], [0, AR f, ppy], [0, 0, 1]]``, shape (3, 3), pixels."""
        return np.array([[self.focal_px, 0.0, self.ppx_px],
                         [0.0, self.aspect_ratio * self.focal_px, self.ppy_px],
                         [0.0, 0.0, 1.0]])

    def distortion(self) -> np.ndarray:
        """``k1, k2, p1, p2, k3`` (OpenCV's order, :data:`mocap.camera.distortion.DISTORTION_NAMES`), shape (5,)."""
        return np.array([self.k1, self.k2, self.t1, self.t2, self.k3], dtype=float)

    @property
    def image_size_px(self) -> tuple:
        """``(width, height)``, pixels."""
        return (self.width_px, self.height_px)

    def flipped(self, image_height_px: float) -> "CameraProfile":
        """This profile in the other vertical pixel origin (lower-left <-> upper-left).

        The same flip as the points' ``v -> H - v``: ``ppy -> H - ppy``, and ``t1 -> -t1``
        (the tangential term ``2 t1 x y`` in x changes sign with y, and ``t1 (r² + 2y²)``
        in y must follow y). Focal length, aspect ratio, ``k1 k2 k3`` and ``t2`` are unchanged.

        Parameters
        ----------
        image_height_px : float
            ``H``, pixels (``[dltdv] image_height_px``).
        """
        from dataclasses import replace

        return replace(self, ppy_px=float(image_height_px) - self.ppy_px, t1=-self.t1)

    def values(self) -> tuple:
        """The twelve numbers of the profile line, in :data:`PROFILE_FIELDS` order."""
        return (self.camera, self.focal_px, self.width_px, self.height_px, self.ppx_px, self.ppy_px,
                self.aspect_ratio, self.k1, self.k2, self.t1, self.t2, self.k3)


def profile_from_camera(K, dist, image_size_px, *, camera: int = 1) -> CameraProfile:
    """The profile line of a pinhole ``K`` with OpenCV distortion ``dist``.

    Parameters
    ----------
    K : array_like, shape (3, 3)
        Zero skew; ``f = K[0, 0]``, ``AR = K[1, 1] / K[0, 0]``.
    dist : array_like, shape (5,)
        ``k1, k2, p1, p2, k3``.
    image_size_px : (width, height)
    camera : int
        The camera's number in the profile.
    """
    K = np.asarray(K, dtype=float)
    d = np.zeros(5)
    given = np.asarray(dist, dtype=float).ravel()
    d[: given.size] = given
    w, h = image_size_px
    return CameraProfile(int(camera), float(K[0, 0]), float(w), float(h), float(K[0, 2]), float(K[1, 2]),
                         float(K[1, 1] / K[0, 0]), *(float(x) for x in d[[0, 1, 2, 3, 4]]))


def read_camera_profile(path) -> tuple:
    """Read an easyWand / DLTdv8 / Argus camera profile.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    tuple of CameraProfile
        One per camera, ordered by camera number (which must be 1..C, each once).

    Raises
    ------
    InputFileError
        Naming the file, the line (``row``) and the field: a line without twelve numbers,
        a value that is no number, a focal length, image size or aspect ratio that is not
        positive, a camera number listed twice or missing.
    """
    path = check_input_file(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputFileError(path, "not a text camera profile (expected lines of 12 numbers: "
                                   f"{' '.join(PROFILE_FIELDS)})") from None
    profiles, lines = [], {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        cells = [c for c in _SEP.split(stripped) if c]
        if len(cells) != len(PROFILE_FIELDS):
            extra = (" (an Argus omnidirectional profile? only pinhole profiles are read)"
                     if len(cells) > len(PROFILE_FIELDS) else "")
            raise InputFileError(path, f"{len(cells)} values, expected 12: {' '.join(PROFILE_FIELDS)}{extra}",
                                 row=lineno)
        values = []
        for name, cell in zip(PROFILE_FIELDS, cells):
            try:
                v = float(cell)
            except ValueError:
                raise InputFileError(path, f"{cell!r} is not a number", row=lineno, field=name) from None
            if not np.isfinite(v):
                raise InputFileError(path, f"{cell!r} is not a finite number", row=lineno, field=name)
            values.append(v)
        cam = values[0]
        if cam != int(cam) or cam < 1:
            raise InputFileError(path, f"{cells[0]!r}: expected a camera number 1, 2, ...", row=lineno, field="cam")
        for name in ("f", "width", "height", "AR"):
            v = values[PROFILE_FIELDS.index(name)]
            if v <= 0:
                raise InputFileError(path, f"{v:g}: expected a positive number", row=lineno, field=name)
        cam = int(cam)
        if cam in lines:
            raise InputFileError(path, f"camera {cam} listed twice (first on row {lines[cam]})", row=lineno,
                                 field="cam")
        lines[cam] = lineno
        profiles.append(CameraProfile(cam, *values[1:]))
    if not profiles:
        raise InputFileError(path, f"no camera in the profile (expected lines of 12 numbers: {' '.join(PROFILE_FIELDS)})")
    profiles.sort(key=lambda p: p.camera)
    missing = [k for k in range(1, len(profiles) + 1) if k not in lines]
    if missing:
        raise InputFileError(path, f"no line for camera {missing[0]} (cameras must be numbered 1..{len(profiles)})",
                             field="cam")
    return tuple(profiles)


def write_camera_profile(path, profiles) -> None:
    """Write profiles (a sequence of :class:`CameraProfile`) as easyWand / DLTdv8 lines, atomically.

    Numbers are written in the shortest form that reads back to the same double, separated
    by single spaces.
    """
    lines = []
    for p in profiles:
        vals = p.values()
        lines.append(" ".join([str(int(vals[0]))] + [repr(float(v)) for v in vals[1:]]))
    write_text_atomic(Path(path), "\n".join(lines) + "\n")
