r"""Import light fields in the layout of the HCI 4D light-field benchmark.

A benchmark scene folder (Honauer et al., ACCV 2016) holds the views
``input_Cam000.png ... input_Cam{N-1}.png`` (8-bit sRGB, row-major over the camera
grid) and ``parameters.cfg`` with the sections ``[intrinsics]``
(``focal_length_mm``, ``image_resolution_x_px``, ``image_resolution_y_px``,
``sensor_size_mm``, ``fstop``), ``[extrinsics]`` (``num_cams_x``, ``num_cams_y``,
``baseline_mm``, ``focus_distance_m``, ``center_cam_*``) and ``[meta]``
(``disp_min``, ``disp_max``, ``scene``, ...).

The benchmark camera and ours
-----------------------------
The benchmark renders a planar grid of parallel pinhole cameras, ``baseline_mm``
apart, each with its sensor at ``focal_length_mm`` behind the pinhole and shifted
so that objects at ``focus_distance_m`` have zero disparity. Camera ``k`` sits in
row ``k // num_cams_x`` (row 0 the top one) and column ``k % num_cams_x`` (column
0 the leftmost, seen from behind the cameras); its images are upright. An
object at depth ``Z`` moves by the disparity

.. math:: d = \frac{b\,f_n}{p}\Big(\frac1Z - \frac1{Z_f}\Big)

pixels per camera step, to the left as the column grows when ``d > 0`` (near
objects), with ``b`` the baseline, ``f_n`` the focal length, ``Z_f`` the focus
distance and ``p = sensor_size / max(resolution)`` the pixel pitch.

Our light field of ``DESIGN.md`` section 2 moves an object by
``(F_ref/F_obj - 1) du/dx = -(F_ref du / dx)(1/z - 1/z_ref)`` pixels per view
step, so the two agree exactly for

- ``du = b``: each camera is one aperture cell (camera row -> view row ``v``,
  camera column -> view column ``u``, orientations unchanged);
- ``F_ref = f_n`` and ``dx = p``: the reference plane is the benchmark sensor, so the
  central view has the benchmark's field of view;
- ``z_ref = Z_f``: the reference plane is focused on the benchmark focus distance,
  which makes the equivalent thin lens ``f = 1 / (1/f_n + 1/Z_f)``;
- the aperture is the disc circumscribing the camera centres,
  ``D = b sqrt((n_x - 1)^2 + (n_y - 1)^2)``, so every camera is an open cell;
- the working range is the benchmark's ``[disp_min, disp_max]`` converted to
  depths by the relation above (``disp_max`` is the near end).

The views are decoded from sRGB to linear RGB. They are pinhole samples of the
aperture (the benchmark renders at ``fstop`` 100), not means over an aperture
cell. A focus distance of 0 (the benchmark's "focused at infinity") has no
thin-lens equivalent with a real reference plane and is refused.

Where the folder holds the benchmark's ground truth ``gt_disp_lowres.pfm`` (the centre
camera's disparity ``d`` at the views' resolution), :func:`read_hci_truth` reads it as a
:class:`focalstack.files.DepthTruth`: the benchmark's ``d`` is the HCI disparity of our
depth files as it is (same sign and unit), and the depth is ``Z`` of the relation above
(:func:`focalstack.files.depth_of_disparity` on the mapped camera, equal to
:meth:`HCIParameters.depth`).
"""

from __future__ import annotations

import configparser
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from focalstack.camera import Camera, Plane
from focalstack.checks import number
from focalstack.errors import FocalstackError
from focalstack.files import DepthTruth, LightField
from focalstack.provenance import provenance

#: Keys of parameters.cfg the import needs: section -> keys.
REQUIRED = {
    "intrinsics": ("focal_length_mm", "image_resolution_x_px", "image_resolution_y_px", "sensor_size_mm"),
    "extrinsics": ("num_cams_x", "num_cams_y", "baseline_mm", "focus_distance_m"),
}
_VIEW = re.compile(r"input_Cam(\d{3})\.png$")
#: The benchmark's ground-truth disparity of the centre camera, at the views' resolution.
HCI_DISPARITY = "gt_disp_lowres.pfm"
#: Largest PFM header line read (a PFM header is three short lines).
_PFM_LINE = 256


@dataclass(frozen=True)
class HCIParameters:
    """The camera of a benchmark scene, in SI units.

    Attributes
    ----------
    focal_length : float
        Pinhole-to-sensor distance ``f_n`` [m] (``focal_length_mm``).
    sensor_size : float
        Sensor side along the larger image dimension [m] (``sensor_size_mm``).
    resolution : (int, int)
        ``(height, width)`` in pixels.
    cameras : (int, int)
        ``(num_cams_y, num_cams_x)``: camera rows and columns.
    baseline : float
        Distance between neighbouring cameras [m].
    focus_distance : float
        Depth of zero disparity ``Z_f`` [m].
    disparity_range : (float, float) or None
        ``(disp_min, disp_max)`` [pixels per camera step], when given.
    raw : dict
        Every entry of parameters.cfg as text, by section.
    """

    focal_length: float
    sensor_size: float
    resolution: tuple[int, int]
    cameras: tuple[int, int]
    baseline: float
    focus_distance: float
    disparity_range: tuple[float, float] | None
    raw: dict[str, dict[str, str]]

    @property
    def pixel_pitch(self) -> float:
        """``p = sensor_size / max(resolution)`` [m]."""
        return self.sensor_size / max(self.resolution)

    def depth(self, disparity: float | np.ndarray) -> np.ndarray:
        r"""Depth ``Z`` [m] of a disparity ``d`` [px]: :math:`1/Z = 1/Z_f + d p / (b f_n)` (``inf`` beyond)."""
        inverse = 1.0 / self.focus_distance + np.asarray(disparity, dtype=float) * self.pixel_pitch / (
            self.baseline * self.focal_length)
        with np.errstate(divide="ignore"):
            return np.where(inverse > 0, 1.0 / np.where(inverse > 0, inverse, 1.0), np.inf)

    def camera(self) -> Camera:
        """Our equivalent camera (see the module docstring for the mapping)."""
        n_v, n_u = self.cameras
        lens = 1.0 / (1.0 / self.focal_length + 1.0 / self.focus_distance)
        # The 1e-9 keeps the corner cameras, whose centres lie on the circle, inside it.
        diameter = self.baseline * math.hypot(n_u - 1, n_v - 1) * (1 + 1e-9)
        working_range = None
        if self.disparity_range is not None:
            far, near = (float(z) for z in self.depth(np.array(self.disparity_range)))
            if not near > lens:
                raise FocalstackError(f"parameters.cfg: disp_max {self.disparity_range[1]} puts the near end of the "
                                      f"working range at {near:.4g} m, inside the focal length")
            working_range = (near, far)
        return Camera(lens, diameter, self.pixel_pitch, self.resolution, (Plane.opaque(self.focal_length),),
                      views=self.cameras, du=self.baseline, working_range=working_range)

    def mapping(self) -> dict[str, Any]:
        """How the benchmark camera became ours, for the provenance record."""
        return {
            "du": "baseline_mm (one camera = one aperture cell)",
            "reference_distance": "focal_length_mm (the benchmark sensor is the reference plane)",
            "pixel_pitch": "sensor_size_mm / max(image_resolution_x_px, image_resolution_y_px)",
            "focal_length": "thin lens 1/(1/focal_length_mm + 1/focus_distance_m): the reference plane "
                            "is focused at focus_distance_m",
            "aperture_diameter": "disc circumscribing the camera centres (every camera is an open cell)",
            "views": "camera k -> view row k // num_cams_x (top first), view column k % num_cams_x (left first)",
            "working_range": "[disp_max, disp_min] through 1/Z = 1/focus_distance + d p / (baseline f)",
            "colour": "8-bit sRGB PNG decoded to linear RGB",
        }


def _number(parser: configparser.ConfigParser, section: str, key: str, kind: type, path: Path) -> Any:
    text = parser.get(section, key)
    try:
        value = kind(text)
    except ValueError:
        raise FocalstackError(f"{path}: [{section}] {key} = {text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise FocalstackError(f"{path}: [{section}] {key} = {text!r} is not finite")
    return value


def read_parameters(folder: str | os.PathLike) -> HCIParameters:
    """Parse ``parameters.cfg`` of a benchmark folder and check its camera.

    Raises
    ------
    FocalstackError
        When the file is missing or malformed, a required key is missing, or a
        value is not a positive number (focus distance 0 included, see the module
        docstring).
    """
    path = Path(folder) / "parameters.cfg"
    if not path.is_file():
        raise FocalstackError(f"{path}: no such file (an HCI benchmark folder has parameters.cfg)")
    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read_string(path.read_text(encoding="utf-8", errors="replace"), source=str(path))
    except configparser.Error as exc:
        first = str(exc).replace("\n", " ")
        raise FocalstackError(f"{path}: malformed parameters file: {first}") from None
    for section, keys in REQUIRED.items():
        if not parser.has_section(section):
            raise FocalstackError(f"{path}: missing section [{section}]")
        for key in keys:
            if not parser.has_option(section, key):
                raise FocalstackError(f"{path}: [{section}] is missing {key}")
    get = lambda s, k, kind=float: _number(parser, s, k, kind, path)  # noqa: E731
    values = {
        "focal_length_mm": get("intrinsics", "focal_length_mm"),
        "sensor_size_mm": get("intrinsics", "sensor_size_mm"),
        "image_resolution_x_px": get("intrinsics", "image_resolution_x_px", int),
        "image_resolution_y_px": get("intrinsics", "image_resolution_y_px", int),
        "num_cams_x": get("extrinsics", "num_cams_x", int),
        "num_cams_y": get("extrinsics", "num_cams_y", int),
        "baseline_mm": get("extrinsics", "baseline_mm"),
    }
    for key, value in values.items():
        number(f"{path}: {key}", value, low=0)
    focus = get("extrinsics", "focus_distance_m")
    if focus == 0:
        raise FocalstackError(f"{path}: focus_distance_m = 0 (focused at infinity) is not supported: "
                              "the equivalent thin lens needs a finite focus distance")
    number(f"{path}: focus_distance_m", focus, low=0)
    if values["num_cams_x"] * values["num_cams_y"] < 2:
        raise FocalstackError(f"{path}: a light field needs at least 2 cameras, got "
                              f"{values['num_cams_x']} x {values['num_cams_y']}")
    disparity = None
    if parser.has_option("meta", "disp_min") and parser.has_option("meta", "disp_max"):
        disparity = (get("meta", "disp_min"), get("meta", "disp_max"))
        if not disparity[0] < disparity[1]:
            raise FocalstackError(f"{path}: disp_min {disparity[0]} must be smaller than disp_max {disparity[1]}")
    raw = {s: dict(parser.items(s)) for s in parser.sections()}
    return HCIParameters(
        focal_length=values["focal_length_mm"] * 1e-3,
        sensor_size=values["sensor_size_mm"] * 1e-3,
        resolution=(values["image_resolution_y_px"], values["image_resolution_x_px"]),
        cameras=(values["num_cams_y"], values["num_cams_x"]),
        baseline=values["baseline_mm"] * 1e-3,
        focus_distance=focus,
        disparity_range=disparity,
        raw=raw,
    )


def _read_view(path: Path, resolution: tuple[int, int]) -> np.ndarray:
    """One view as linear RGB float64 in [0, 1]."""
    import colour
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode in ("I;16", "I;16B", "I"):
                pixels = np.asarray(img, dtype=np.float64) / 65535.0
            else:
                pixels = np.asarray(img.convert("RGB"), dtype=np.float64) / 255.0
    except (OSError, UnidentifiedImageError) as exc:
        raise FocalstackError(f"{path}: not a readable PNG: {exc}") from None
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[..., None], 3, axis=-1)
    if pixels.shape[:2] != resolution:
        raise FocalstackError(f"{path}: {pixels.shape[1]} x {pixels.shape[0]} pixels, but parameters.cfg says "
                              f"{resolution[1]} x {resolution[0]}")
    return colour.cctf_decoding(pixels, function="sRGB")


def read_hci(folder: str | os.PathLike, *, parameters: HCIParameters | None = None, progress=None) -> LightField:
    """Read a benchmark scene folder as an RGB light field on our camera (margin 0).

    Parameters
    ----------
    folder : path
        Folder with ``parameters.cfg`` and ``input_Cam000.png ...``.
    parameters : HCIParameters, optional
        The folder's :func:`read_parameters`, where the caller has read them already.
    progress : callable, optional
        Wraps the iterable of view indices (e.g. ``tqdm``) to report progress.

    Returns
    -------
    LightField
        ``data[v, u, y, x, c]``, linear RGB, with the mapping of the module
        docstring in its provenance.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FocalstackError(f"{folder}: not a folder")
    params = read_parameters(folder) if parameters is None else parameters
    camera = params.camera()
    n_v, n_u = params.cameras
    found = sorted(int(m.group(1)) for p in folder.iterdir() if (m := _VIEW.match(p.name)))
    expected = n_v * n_u
    missing = sorted(set(range(expected)) - set(found))
    if missing:
        raise FocalstackError(f"{folder}: input_Cam{missing[0]:03d}.png is missing ({n_u} x {n_v} cameras "
                              f"need input_Cam000.png to input_Cam{expected - 1:03d}.png)")
    if len(found) != expected:
        extra = sorted(set(found) - set(range(expected)))
        raise FocalstackError(f"{folder}: input_Cam{extra[0]:03d}.png lies beyond the {n_u} x {n_v} cameras of parameters.cfg")
    data = np.empty((n_v, n_u, *params.resolution, 3), dtype=np.float32)
    indices = range(expected) if progress is None else progress(range(expected))
    for k in indices:
        data[k // n_u, k % n_u] = _read_view(folder / f"input_Cam{k:03d}.png", params.resolution)
    record = provenance(source=str(folder.resolve()), importer="focalstack.hci", hci_parameters=params.raw,
                        hci_mapping=params.mapping())
    return LightField(data, camera, 0, record)


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """A one-channel PFM image (``Pf``) as float64 ``[row, column]``, top row first.

    PFM stores rows bottom to top, little-endian for a negative scale, big-endian
    for a positive one. A colour PFM (``PF``), a malformed header or too few or too
    many bytes are refused in one line naming the file.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            lines = [fh.readline(_PFM_LINE) for _ in range(3)]
            body = fh.read()
    except OSError as exc:
        raise FocalstackError(f"{path}: cannot read: {exc.strerror or exc}") from None
    magic = lines[0].strip()
    if magic == b"PF":
        raise FocalstackError(f"{path}: a colour PFM (PF); a disparity map has one channel (Pf)")
    try:
        if magic != b"Pf":
            raise ValueError
        width, height = (int(v) for v in lines[1].split())
        scale = float(lines[2])
        if width < 1 or height < 1 or not math.isfinite(scale) or scale == 0:
            raise ValueError
    except ValueError:
        raise FocalstackError(f"{path}: not a PFM image (its header must be 'Pf', 'width height' and a "
                              f"non-zero scale)") from None
    expected = 4 * width * height
    if len(body) != expected:
        raise FocalstackError(f"{path}: {width} x {height} PFM pixels need {expected} bytes of data, the file has "
                              f"{len(body)} (truncated or not a PFM?)")
    data = np.frombuffer(body, dtype="<f4" if scale < 0 else ">f4").reshape(height, width)
    return np.flipud(data).astype(np.float64)


def read_hci_truth(folder: str | os.PathLike, camera: Camera | None = None) -> DepthTruth | None:
    """The ground-truth depth of a benchmark folder from its :data:`HCI_DISPARITY`, or ``None`` without one.

    ``camera`` is the light field's (default: that of the folder's ``parameters.cfg``).
    The disparity must have the views' size and be finite.
    """
    folder = Path(folder)
    path = folder / HCI_DISPARITY
    if not path.is_file():
        return None
    if camera is None:
        camera = read_parameters(folder).camera()
    disparity = read_pfm(path)
    if disparity.shape != camera.resolution:
        raise FocalstackError(f"{path}: {disparity.shape[1]} x {disparity.shape[0]} pixels, but the views are "
                              f"{camera.resolution[1]} x {camera.resolution[0]}")
    if not np.isfinite(disparity).all():
        raise FocalstackError(f"{path}: the disparity holds NaN or infinite values")
    record = provenance(source=str(path.resolve()), importer="focalstack.hci",
                        method=f"{HCI_DISPARITY}: the benchmark's disparity of the centre camera, taken as it is; "
                               "Z from it through the camera mapping (1/Z = 1/focus_distance + d p / (baseline f))")
    try:
        return DepthTruth.from_disparity(disparity, camera, record)
    except FocalstackError as exc:
        raise FocalstackError(f"{path}: {exc}") from None
