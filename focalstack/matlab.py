r"""Import light fields and focal stacks made by the original study's MATLAB code.

The study (Lien et al., "Ranging and light field imaging with transparent photodetectors")
published its simulations as MATLAB code (GitHub
``miaobinlien/ranging-and-light-field-imaging-with-transparent-photodetectors``). Its
``calculate.m`` builds a ``Camera``, a light field ``trueLF`` and the stack
``trueFS = A*trueLF`` of ``A = GfocalStack('camera', cam)``, and saves the whole workspace
(``trueLF``, ``trueFS``, the camera arguments ``argCam``, ``fsDis`` ...) to
``lf_<scene>.mat``. :func:`read_matlab` reads such arrays and returns our
:class:`~focalstack.files.LightField` and :class:`~focalstack.files.FocalStack` on an
equivalent :class:`~focalstack.camera.Camera`.

Their conventions (file and line of their code)
-----------------------------------------------
- Arrays are x first, MATLAB column-major: ``lf(x, y, u, v)`` and ``fs(x, y, i)``
  (``GfocalStack.m`` 16-17 and 69, ``cmpDiscLF.m`` 5, ``compute_g`` 26: ``ndgrid(x, y, u, v)``).
  :func:`scipy.io.loadmat` keeps that index order: ``array[ix, iy, iu, iv]``.
- Grids are centred: ``x = dx*(-(nx-1)/2 : (nx-1)/2)``, the same for ``y, u, v``
  (``Camera.m`` 35-40), as ours (``DESIGN.md`` section 2).
- Lengths are in the camera's ``unit``, ``'mm'`` by default (``Camera.m`` 6); all of
  ``calculate.m``'s cameras are in millimetres (``f = 50``, ``dx = 0.04``).
- ``du``, ``dv`` are camera arguments, not derived (``Camera.m`` 3-4). Their cameras
  choose ``du = apeSize/(nu - 1)`` (``calculate.m`` 13 and 29, ``main.m`` 73), which puts
  the outer cell centres on the rim; ours tile the diameter, ``du = D / n_views``,
  unless the camera gives ``du``: the import gives it.
- A cell is open when its centre lies in the disc, ``u^2 + v^2 <= (apeSize/2)^2``
  (``Camera.m`` 21, ``GfocalStack.m`` 14): our rule too; the import checks that both
  masks agree cell by cell, computed in their unit and in ours.
- The light field lies on the reference plane ``refDis``, by default the last plane
  ``max(focalStackDis)`` (``Camera.m`` 15-16); ``calculate.m`` 14 (the sideboard camera)
  sets ``refDis = 1/(1/f - 1/2200)``, focused at 2.2 m, which is none of the planes.
- Plane ``i`` shears by ``b = D/f_i - D/focalLen = 1 - F_ref/F_i`` (``compute_g`` 37-42,
  ``D = refDis``), the opposite sign of ours, ``b_i = F_ref/F_i - 1``.
- The kernel is the exact integral of a pixel box against the sheared basis box over
  a cell, unnormalised: area ``dx du`` along x times ``dy dv`` along y (``compute_g``
  49-57), and the stack is the *sum* over the open cells (``GfocalStack.m`` 76-77), with
  no magnification (the synthetic-focal-length form, our ``"matched"`` grid) and no
  absorption or transmission. A uniform radiance 1 gives ``fs = n_open dx dy du dv``.
- View ``(iu, iv)`` is convolved with the kernel of cell ``(nu+1-iu, nv+1-iv)``
  (``GfocalStack.m`` 77), i.e. of ``-u``: the stack at ``x`` reads view ``u`` at
  ``x + (1 - F_ref/F_i) u``. ``conv2(..., 'same')`` centres the kernel, which is sampled on
  the image grid itself (``compute_g`` 25-26), only for odd pixel counts; their importer
  crops the 512-pixel benchmark views to 511 (``importLF.m`` 19).
- Their ``x, u`` are physical coordinates in one frame: the image is inverted.
  ``cmpContLF.m`` 32 samples the object at ``-(d/D) x + (1 - d/f + d/D) u``, and
  ``importLF.m`` 19 rotates each upright benchmark view by 180 degrees before
  transposing it to x first (``camLF(:, :, iv, iu) = rot90(img, 2).'``), keeping the
  view order. A near object moves towards ``+x`` as ``u`` grows.
- ``cmpDiscLF.m`` 6 point-samples the continuous light field at the pixel and cell
  centres; the forward model treats the samples as rect-basis coefficients, as ours does.

Their camera and ours
---------------------
Theirs (``Camera(...)`` argument, in ``unit``) -> ours (SI metres):

=====================  =================================================================
``focalLen``           ``focal_length`` [m]
``apeSize``            ``aperture_diameter`` ``D`` [m]
``dx`` (= ``dy``)      ``pixel_pitch`` [m] (ours has square pixels: ``dx`` must equal ``dy``)
``nx``, ``ny``         ``resolution = (ny, nx)``
``nu``, ``nv``         ``views = (nv, nu)``
``du`` (= ``dv``)      ``du`` [m] (one cell pitch: ``du`` must equal ``dv``)
``focalStackDis``      plane distances ``F_i`` [m], strictly increasing
``refDis``             ``reference_distance`` [m] (default ``max(focalStackDis)``)
``workRange``          ``working_range`` (object distances [m]; ``calculate.m`` 9 and 25)
``unit``               ``m``, ``cm``, ``mm`` (their default) or ``um``
=====================  =================================================================

Their model has no detectors, so the planes are ours (:class:`DetectorModel`): by
default every plane but the last is one graphene layer (absorption ``A1 = 0.023``,
transmission ``1 - a``), the last an opaque sensor of quantum efficiency 1: the
weights ``w_i`` of ``DESIGN.md`` section 1 for that equivalent camera.

Our reference plane must be a detector plane. When ``refDis`` is one of the planes,
one camera serves both files. When it is not (their sideboard camera), the light field
keeps its plane: its camera has the one opaque plane ``refDis`` (as an imported HCI
light field has); the stack's camera takes its last plane ``F_N`` as reference with the
pixel pitch ``dx F_N / refDis``. A matched-grid stack is a grid of chief-ray angles
``x / F_ref``, so this is the same stack, exactly; its weights are referred to ``F_N``.

The conversion
--------------
With ``orientation="inverted"`` (their code's, the default), each view and plane is
rotated by 180 degrees (their inverted image made upright) and the views keep their
order; with ``"upright"`` (arrays whose images are already upright) the view order is
reversed instead. Both make their shear ours; they differ by a point reflection of the
whole light field and stack, which the forward model cannot tell apart. In indices
(``n_open`` open cells, lengths in their unit)::

    inverted:  L[q, p, k, j] = lf[nx-1-j, ny-1-k, p, q]
               S[i, k, j]    = w_i fs[nx-1-j, ny-1-k, i] / (n_open dx dy du dv)
    upright:   L[q, p, k, j] = lf[j, k, nu-1-p, nv-1-q]
               S[i, k, j]    = w_i fs[j, k, i] / (n_open dx dy du dv)

so that ``S = W A L`` of :class:`~focalstack.recon.operators.FocalStackOperator`
(margin 0: both models take the light field as zero outside its grid) reproduces their
stack. Closed cells of the light field are set to zero (their model ignores them). The
stack is on the ``"matched"`` grid and carries no noise record. MATLAB drops trailing
singleton dimensions (one plane, one view row): such arrays are accepted.

MATLAB v7.3 files (HDF5) are refused with a hint: ``calculate.m`` saves in MATLAB's
default v7 format, which holds its arrays (below 2 GB each).

The unit must be the one their code ran in: their stack is a sum in ``unit^4``, so the
same camera described in metres would scale it by ``1e12``.

A camera file
-------------
Their sideboard camera (``calculate.m`` lines 8-15, with ``nF = 5`` as in ``main.m``)::

    unit = "mm"
    nx = 511
    ny = 511
    dx = 0.04
    dy = 0.04
    nu = 9
    nv = 9
    du = 20
    dv = 20
    focalLen = 50
    apeSize = 160
    focalStackDis = [51.02798, 51.08841, 51.14897, 51.20968, 51.27053]  # their fsDis
    refDis = 51.16279069767442                                           # 1/(1/50 - 1/2200)
    workRange = [1971.58, 2555.45]

    [planes]            # ours: their model has no detectors
    layers = 1
    quantum_efficiency = 1.0

(``calculate.m`` saves ``fsDis`` and ``argCam`` with the arrays: ``--camera-variable argCam``
reads the camera from the file itself, with every digit of ``fsDis``.)
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from focalstack.camera import Camera, Plane
from focalstack.checks import check_keys, choice, integer, is_number, number, vector
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.limits import check_memory, format_bytes
from focalstack.provenance import provenance

#: Metres per unit of their camera's lengths.
UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6}
#: Their unit when the camera names none (``Camera.m`` line 6).
DEFAULT_UNIT = "mm"
#: How their images lie: inverted on the detector (their code) or already upright.
ORIENTATIONS = ("inverted", "upright")
#: What an import reads.
WHAT = ("lightfield", "stack", "both")
#: Variable names tried, in order, when none is given (``calculate.m`` saves ``trueLF`` and ``trueFS``).
LIGHTFIELD_VARIABLES = ("trueLF", "lf", "LF", "lightfield", "lightField")
STACK_VARIABLES = ("trueFS", "fs", "FS", "focalStack")
#: Keys of a camera description: their ``Camera(...)`` arguments, the unit, their
#: ``workRange`` and our detector model (table ``planes``).
CAMERA_KEYS = ("unit", "nx", "ny", "nu", "nv", "dx", "dy", "du", "dv", "focalLen", "apeSize", "focalStackDis",
               "refDis", "workRange", "name", "planes")
REQUIRED_KEYS = ("nx", "ny", "nu", "nv", "dx", "du", "focalLen", "apeSize")
PLANE_KEYS = ("layers", "absorption", "transmission", "quantum_efficiency")
_COUNTS = ("nx", "ny", "nu", "nv")
_LENGTHS = ("dx", "dy", "du", "dv", "focalLen", "apeSize")


# ---------------------------------------------------------------------- their camera
@dataclass(frozen=True)
class DetectorModel:
    """Our detector planes for their camera, whose model has none.

    Parameters
    ----------
    layers : int or tuple of int, default 1
        Graphene layers ``k_i`` of each transparent plane (one value for all, or one
        per plane but the last); absorption ``1 - (1 - A1)^k_i``.
    absorption : float, tuple of float or None
        Absorption ``a_i`` of the transparent planes instead of ``layers``.
    transmission : float, tuple of float or None
        Transmission ``gamma_i`` of the transparent planes; default ``1 - a_i``.
    quantum_efficiency : float, default 1
        Absorption of the opaque last plane.
    """

    layers: int | tuple[int, ...] = 1
    absorption: float | tuple[float, ...] | None = None
    transmission: float | tuple[float, ...] | None = None
    quantum_efficiency: float = 1.0

    def planes(self, distances: Sequence[float]) -> tuple[Plane, ...]:
        """Our planes at the image distances ``distances`` [m] (front to back; the last opaque)."""
        n = len(distances) - 1

        def each(name: str, value: Any) -> list[Any]:
            if isinstance(value, tuple):
                if len(value) != n:
                    raise FocalstackError(f"planes.{name} lists {len(value)} values, but there are {n} "
                                          f"transparent planes (all but the last)")
                return list(value)
            return [value] * n

        layers, absorptions, transmissions = (each("layers", self.layers), each("absorption", self.absorption),
                                              each("transmission", self.transmission))
        planes = []
        for d, k, a, t in zip(distances[:-1], layers, absorptions, transmissions):
            if a is None:
                planes.append(Plane.graphene(d, k, t))
            else:
                planes.append(Plane(d, a, 1.0 - a if t is None else t))
        return (*planes, Plane.opaque(distances[-1], self.quantum_efficiency))

    def describe(self) -> str:
        if self.absorption is not None:
            front = f"absorption {self.absorption}"
        else:
            front = f"{self.layers} graphene layer(s) (A1 = 0.023 each)"
        trans = "1 - absorption" if self.transmission is None else str(self.transmission)
        return (f"planes 1..N-1: {front}, transmission {trans}; last plane opaque, quantum efficiency "
                f"{self.quantum_efficiency} (their model has no detectors: these are ours)")

    def to_dict(self) -> dict[str, Any]:
        out = {"layers": self.layers, "absorption": self.absorption, "transmission": self.transmission,
               "quantum_efficiency": self.quantum_efficiency}
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in out.items() if v is not None}


@dataclass(frozen=True)
class MatlabCamera:
    r"""Their ``Camera(...)`` arguments, in their unit, and our detector model.

    Attributes
    ----------
    nx, ny, nu, nv : int
        Pixels along x and y, cells along u and v.
    dx, du : float
        Pixel pitch and aperture-cell pitch [unit] (their ``dy``, ``dv`` must be equal).
    focal_length : float
        ``focalLen`` [unit].
    aperture_size : float
        ``apeSize``, the aperture diameter [unit].
    distances : tuple of float
        ``focalStackDis``, the image distances of the planes [unit], strictly increasing
        (empty for a light field alone).
    reference_distance : float
        ``refDis`` [unit]; their default ``max(focalStackDis)``.
    unit : str
        Their length unit, a key of :data:`UNITS`.
    working_range : (float, float) or None
        ``workRange``, object distances ``(near, far)`` [unit].
    name : str or None
        Their camera's ``name``.
    detectors : DetectorModel
        Our planes.
    """

    nx: int
    ny: int
    nu: int
    nv: int
    dx: float
    du: float
    focal_length: float
    aperture_size: float
    distances: tuple[float, ...]
    reference_distance: float
    unit: str = DEFAULT_UNIT
    working_range: tuple[float, float] | None = None
    name: str | None = None
    detectors: DetectorModel = field(default_factory=DetectorModel)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "camera") -> "MatlabCamera":
        """Check a description with their key names (see :data:`CAMERA_KEYS`) and build the camera.

        ``source`` prefixes every message (a file name, ``"argCam"``, ``"options"``).

        Raises
        ------
        FocalstackError
            Unknown or missing keys, values that are not positive numbers or counts,
            ``dx != dy`` or ``du != dv``, non-increasing ``focalStackDis``, neither
            ``focalStackDis`` nor ``refDis``.
        """
        check_keys(source, table, CAMERA_KEYS, REQUIRED_KEYS)
        unit = choice(f"{source}: unit", table.get("unit", DEFAULT_UNIT), tuple(UNITS))
        counts = {k: integer(f"{source}: {k}", table[k], minimum=1) for k in _COUNTS}
        lengths = {k: number(f"{source}: {k}", table[k], low=0) for k in _LENGTHS if k in table}
        for ours, other, what in (("dx", "dy", "square pixels (one pixel_pitch)"),
                                  ("du", "dv", "square aperture cells (one du)")):
            if other in lengths and not math.isclose(lengths[ours], lengths[other], rel_tol=1e-12):
                raise FocalstackError(f"{source}: {ours} = {lengths[ours]:g} and {other} = {lengths[other]:g} {unit} "
                                      f"differ, but our camera has {what}")
        distances: tuple[float, ...] = ()
        if "focalStackDis" in table:
            raw = table["focalStackDis"]
            raw = [raw] if is_number(raw) else raw
            if not isinstance(raw, (list, tuple)) or not raw:
                raise FocalstackError(f"{source}: focalStackDis must be a non-empty list of image distances, "
                                      f"got {table['focalStackDis']!r}")
            distances = tuple(number(f"{source}: focalStackDis[{k}]", d, low=0) for k, d in enumerate(raw))
            steps = [k for k in range(1, len(distances)) if not distances[k] > distances[k - 1]]
            if steps:
                k = steps[0]
                raise FocalstackError(f"{source}: focalStackDis must increase strictly (planes front to back), but "
                                      f"focalStackDis[{k}] = {distances[k]:g} {unit} is not beyond "
                                      f"focalStackDis[{k - 1}] = {distances[k - 1]:g} {unit}")
        if "refDis" in table:
            reference = number(f"{source}: refDis", table["refDis"], low=0)
        elif distances:
            reference = max(distances)  # Camera.m lines 15-16
        else:
            raise FocalstackError(f"{source}: give focalStackDis (the planes) or refDis (the light field's plane)")
        working_range = None
        if "workRange" in table:
            near, far = sorted(vector(f"{source}: workRange", table["workRange"], 2, low=0))
            working_range = (near, far)
        name = table.get("name")
        if name is not None and not isinstance(name, str):
            raise FocalstackError(f"{source}: name must be a string, got {name!r}")
        return cls(counts["nx"], counts["ny"], counts["nu"], counts["nv"], lengths["dx"], lengths["du"],
                   lengths["focalLen"], lengths["apeSize"], distances, reference, unit, working_range, name,
                   detector_model(table.get("planes", {}), f"{source}: planes"))

    # ------------------------------------------------------------------ derived
    @property
    def metres(self) -> float:
        """Metres per unit."""
        return UNITS[self.unit]

    @property
    def lightfield_shape(self) -> tuple[int, int, int, int]:
        """``(nx, ny, nu, nv)``: their ``lf(x, y, u, v)``."""
        return self.nx, self.ny, self.nu, self.nv

    @property
    def stack_shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nF)``: their ``fs(x, y, i)``."""
        return self.nx, self.ny, len(self.distances)

    @property
    def shears(self) -> np.ndarray:
        """Their shears ``b_i = 1 - refDis/F_i`` (``compute_g`` lines 37-42); ours are ``-b_i``."""
        return 1.0 - self.reference_distance / np.asarray(self.distances, dtype=float)

    def their_open_cells(self) -> np.ndarray:
        """Their aperture mask ``apeMask(iu, iv)``: ``U.^2 + V.^2 <= (apeSize/2)^2`` in their unit (``Camera.m`` 21)."""
        u = self.du * (np.arange(self.nu) - (self.nu - 1) / 2)
        v = self.du * (np.arange(self.nv) - (self.nv - 1) / 2)
        return u[:, None] ** 2 + v[None, :] ** 2 <= (self.aperture_size / 2) ** 2

    @property
    def n_open(self) -> int:
        return int(self.their_open_cells().sum())

    @property
    def cell_volume(self) -> float:
        """``dx dy du dv`` [unit^4]: the kernel's integral over one pixel and one cell."""
        return self.dx**2 * self.du**2

    @property
    def reference_is_a_plane(self) -> bool:
        return any(math.isclose(d, self.reference_distance, rel_tol=1e-9) for d in self.distances)

    def kernel_reach(self) -> float:
        """Largest offset [pixels] below which their kernel is non-zero: ``max_i |b_i| u_edge / dx + 1``.

        ``u_edge`` is the outer edge of the open cells; their kernel spans only
        ``(n - 1)/2`` pixels each way (it is sampled on the image grid).
        """
        if not self.distances:
            return 1.0
        cells = np.argwhere(self.their_open_cells())
        u = self.du * (cells - (np.array([self.nu, self.nv]) - 1) / 2)
        edge = float(np.abs(u).max()) + self.du / 2
        return float(np.abs(self.shears).max()) * edge / self.dx + 1.0

    # ------------------------------------------------------------------ our cameras
    def _camera(self, planes: tuple[Plane, ...], pixel_pitch: float, reference: float | None) -> Camera:
        s = self.metres
        working_range = None if self.working_range is None else tuple(z * s for z in self.working_range)
        try:
            camera = Camera(self.focal_length * s, self.aperture_size * s, pixel_pitch * s, (self.ny, self.nx), planes,
                            views=(self.nv, self.nu), du=self.du * s,
                            reference_distance=None if reference is None else reference * s,
                            working_range=working_range)
        except FocalstackError as exc:
            raise FocalstackError(f"their camera has no equivalent of ours: {exc}") from None
        theirs = self.their_open_cells().T  # apeMask(iu, iv) -> our (q, p) = (iv, iu); the disc is symmetric
        if not np.array_equal(camera.open_cells, theirs):
            q, p = np.argwhere(camera.open_cells != theirs)[0]
            raise FocalstackError(
                f"aperture cell (iu, iv) = ({p + 1}, {q + 1}) is {'open' if theirs[q, p] else 'closed'} in their mask "
                f"but {'open' if camera.open_cells[q, p] else 'closed'} in ours: its centre lies on the rim of the "
                f"{self.aperture_size:g} {self.unit} disc, where rounding decides")
        return camera

    def lightfield_camera(self) -> Camera:
        """Our camera of their light field: reference plane ``refDis``, pixel pitch ``dx``.

        Their planes when ``refDis`` is one of them, else the one opaque plane ``refDis``.
        """
        s = self.metres
        if self.distances and self.reference_is_a_plane:
            return self._camera(self.detectors.planes([d * s for d in self.distances]), self.dx,
                                self.reference_distance)
        return self._camera((Plane.opaque(self.reference_distance * s, self.detectors.quantum_efficiency),),
                            self.dx, None)

    def stack_camera(self) -> Camera:
        """Our camera of their stack (matched grid).

        Reference ``refDis`` when it is a plane; else the last plane ``F_N`` with the pixel
        pitch ``dx F_N / refDis`` (the same chief-ray angles on the matched grid).
        """
        if not self.distances:
            raise FocalstackError("a focal stack needs the plane distances focalStackDis")
        planes = self.detectors.planes([d * self.metres for d in self.distances])
        if self.reference_is_a_plane:
            return self._camera(planes, self.dx, self.reference_distance)
        return self._camera(planes, self.dx * self.distances[-1] / self.reference_distance, None)

    def to_dict(self) -> dict[str, Any]:
        """Their description, with their key names and unit (for the provenance record)."""
        out = {"unit": self.unit, "nx": self.nx, "ny": self.ny, "nu": self.nu, "nv": self.nv, "dx": self.dx,
               "dy": self.dx, "du": self.du, "dv": self.du, "focalLen": self.focal_length,
               "apeSize": self.aperture_size, "focalStackDis": list(self.distances), "refDis": self.reference_distance}
        if self.working_range is not None:
            out["workRange"] = list(self.working_range)
        if self.name is not None:
            out["name"] = self.name
        out["planes"] = self.detectors.to_dict()
        return out

    def describe(self) -> str:
        """One line in their unit."""
        planes = ", ".join(f"{d:g}" for d in self.distances) or "none"
        return (f"{self.nx} x {self.ny} pixels of {self.dx:g} {self.unit}, {self.nu} x {self.nv} cells of {self.du:g} "
                f"{self.unit} ({self.n_open} open), focalLen {self.focal_length:g}, apeSize {self.aperture_size:g}, "
                f"refDis {self.reference_distance:.6g}, planes [{planes}] {self.unit}")


def detector_model(table: Any, source: str = "planes") -> DetectorModel:
    """A :class:`DetectorModel` from a table with the keys :data:`PLANE_KEYS`."""
    check_keys(source, table, PLANE_KEYS)
    if "layers" in table and "absorption" in table:
        raise FocalstackError(f"{source}: give layers or absorption, not both")

    def per_plane(key: str, check) -> Any:
        value = table[key]
        if isinstance(value, (list, tuple)):
            return tuple(check(f"{source}.{key}[{k}]", v) for k, v in enumerate(value))
        return check(f"{source}.{key}", value)

    fraction = lambda name, v: number(name, v, low=0, high=1)  # noqa: E731
    out = {}
    if "layers" in table:
        out["layers"] = per_plane("layers", lambda name, v: integer(name, v, minimum=1))
    if "absorption" in table:
        out["absorption"] = per_plane("absorption", fraction)
    if "transmission" in table:
        out["transmission"] = per_plane("transmission", fraction)
    if "quantum_efficiency" in table:
        out["quantum_efficiency"] = fraction(f"{source}.quantum_efficiency", table["quantum_efficiency"])
    return DetectorModel(**out)


def read_camera_file(path: str | os.PathLike) -> dict[str, Any]:
    """The table of a camera TOML file (their key names, :data:`CAMERA_KEYS`), unchecked."""
    path = Path(path)
    if not path.is_file():
        raise FocalstackError(f"{path}: no such camera file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise FocalstackError(f"{path}: not a valid TOML camera file: {exc}") from None


def merge_camera_tables(*tables: Mapping[str, Any] | None) -> dict[str, Any]:
    """Later tables override earlier ones, key by key (the ``planes`` table too)."""
    out: dict[str, Any] = {}
    for table in tables:
        for key, value in (table or {}).items():
            if key == "planes" and isinstance(value, Mapping) and isinstance(out.get("planes"), Mapping):
                out["planes"] = {**out["planes"], **value}
            else:
                out[key] = value
    return out


# ---------------------------------------------------------------------- the .mat file
def mat_variables(path: str | os.PathLike) -> dict[str, tuple[tuple[int, ...], str]]:
    """``name -> (shape, MATLAB class)`` of every variable of a ``.mat`` file.

    Raises
    ------
    FocalstackError
        When the file is missing, not a MAT file, or a v7.3 (HDF5) file.
    """
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise FocalstackError(f"{path}: no such file")
    try:
        listing = scipy.io.whosmat(str(path))
    except NotImplementedError:
        raise FocalstackError(f"{path}: a MATLAB v7.3 (HDF5) file, which this import does not read: save it "
                              f"again in MATLAB with save(..., '-v7')") from None
    except Exception as exc:  # noqa: BLE001 (scipy raises ValueError, MatReadError, OSError, ...)
        raise FocalstackError(f"{path}: not a readable MAT file: {exc}") from None
    return {name: (tuple(int(n) for n in shape), kind) for name, shape, kind in listing}


def _load(path: Path, names: Sequence[str]) -> dict[str, Any]:
    import scipy.io

    try:
        return scipy.io.loadmat(str(path), variable_names=list(names))
    except Exception as exc:  # noqa: BLE001 (truncated or damaged data: one line)
        raise FocalstackError(f"{path}: cannot read {', '.join(names)}: {exc}") from None


def choose_variable(path: str | os.PathLike, variables: Mapping[str, Any], name: str | None,
                    defaults: Sequence[str], what: str, option: str) -> str:
    """``name`` if the file holds it, else the first of ``defaults`` it holds; refuse otherwise."""
    held = ", ".join(sorted(variables)) or "no variables"
    if name is not None:
        if name not in variables:
            raise FocalstackError(f"{path}: no variable {name!r} (the file holds {held})")
        return name
    for candidate in defaults:
        if candidate in variables:
            return candidate
    raise FocalstackError(f"{path}: no {what} variable (tried {', '.join(defaults)}; the file holds {held}): "
                          f"name it with {option}")


def camera_arguments(path: str | os.PathLike, variable: str = "argCam") -> dict[str, Any]:
    """Their camera from a cell array of ``Camera(...)`` name-value pairs in a ``.mat`` file.

    ``calculate.m`` saves ``argCam = {'nx', 511, 'ny', 511, ...}`` with its workspace.
    Returns a table for :meth:`MatlabCamera.from_table` (their key names).
    """
    path = Path(path)
    variables = mat_variables(path)
    if variable not in variables:
        raise FocalstackError(f"{path}: no variable {variable!r} (the file holds {', '.join(sorted(variables))})")
    cell = _load(path, [variable])[variable]
    if not (isinstance(cell, np.ndarray) and cell.dtype == object):
        raise FocalstackError(f"{path}: {variable} must be a cell array of name-value pairs, like calculate.m's argCam")
    items = list(cell.ravel(order="F"))
    if len(items) % 2:
        raise FocalstackError(f"{path}: {variable} holds {len(items)} entries: name-value pairs need an even number")
    table: dict[str, Any] = {}
    for k in range(0, len(items), 2):
        key, value = items[k], items[k + 1]
        if not (isinstance(key, np.ndarray) and key.dtype.kind == "U" and key.size == 1):
            raise FocalstackError(f"{path}: {variable} entry {k + 1} must be a parameter name, got {key!r}")
        key = str(key.item())
        if isinstance(value, np.ndarray) and value.dtype.kind == "U":
            table[key] = "".join(value.ravel().tolist())
            continue
        if not (isinstance(value, np.ndarray) and value.dtype.kind in "iuf" and value.size):
            raise FocalstackError(f"{path}: {variable}: the value of {key!r} must be numeric, got {value!r}")
        numbers = [float(x) for x in value.ravel()]
        if key in _COUNTS:
            numbers = [int(x) if x.is_integer() else x for x in numbers]
        table[key] = numbers if key in ("focalStackDis", "workRange") else (numbers[0] if len(numbers) == 1 else numbers)
    return table


def _their_array(path: Path, name: str, array: Any, expected: tuple[int, ...], what: str, layout: str) -> np.ndarray:
    """Check a loaded variable against the camera and return it as float64 with ``expected`` shape."""
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "iuf":
        kind = type(array).__name__ if not isinstance(array, np.ndarray) else f"{array.dtype} array"
        raise FocalstackError(f"{path}: variable {name!r} must be a real numeric array ({what} {layout}), got {kind}")
    shape = array.shape
    # MATLAB drops trailing singleton dimensions (one plane, one view row); loadmat keeps at least 2.
    trimmed = list(expected)
    while len(trimmed) > 2 and trimmed[-1] == 1:
        trimmed.pop()
    if shape != expected and shape == tuple(trimmed):
        array = array.reshape(expected, order="F")
    elif array.ndim != len(expected):
        raise FocalstackError(f"{path}: variable {name!r} has {array.ndim} dimensions ({' x '.join(map(str, shape))}), "
                              f"but {what} {layout} has {len(expected)}")
    elif shape != expected:
        raise FocalstackError(f"{path}: variable {name!r} is {' x '.join(map(str, shape))}, but the camera makes "
                              f"{what} {layout} {' x '.join(map(str, expected))}")
    array = np.asarray(array, dtype=np.float64)
    if not np.isfinite(array).all():
        raise FocalstackError(f"{path}: variable {name!r} contains {np.count_nonzero(~np.isfinite(array))} NaN or "
                              f"infinite values")
    return array


# ---------------------------------------------------------------------- conversions
def our_lightfield_order(lf: np.ndarray, orientation: str = "inverted") -> np.ndarray:
    """Their ``lf[x, y, u, v]`` as our ``L[v, u, y, x]`` (upright, our view order); see the module docstring."""
    choice("orientation", orientation, ORIENTATIONS)
    out = np.transpose(lf, (3, 2, 1, 0))
    out = out[:, :, ::-1, ::-1] if orientation == "inverted" else out[::-1, ::-1]
    return np.ascontiguousarray(out)


def our_stack_order(fs: np.ndarray, orientation: str = "inverted") -> np.ndarray:
    """Their ``fs[x, y, i]`` as our ``S[i, y, x]`` (upright); see the module docstring."""
    choice("orientation", orientation, ORIENTATIONS)
    out = np.transpose(fs, (2, 1, 0))
    return np.ascontiguousarray(out[:, ::-1, ::-1] if orientation == "inverted" else out)


def conversion_record(camera: MatlabCamera, orientation: str) -> dict[str, Any]:
    """How their arrays and camera became ours, for the provenance record."""
    unit = camera.unit
    views = ("each view and plane rotated by 180 degrees (their x, y are the inverted image on the detector: "
             "cmpContLF.m, importLF.m); view order kept (their u, v = ours)" if orientation == "inverted" else
             "images kept (declared upright); view order reversed in u and v (their shear b = 1 - F_ref/F_i)")
    record = {
        "axes": "lf(x, y, u, v) -> L[v, u, y, x]; fs(x, y, i) -> S[i, y, x] (MATLAB arrays are x first)",
        "orientation": orientation,
        "views": views,
        "units": f"lengths in {unit} -> metres (x {camera.metres:g})",
        "aperture": (f"du = {camera.du:g} {unit} as given (not D / n_views); open cells u^2 + v^2 <= (apeSize/2)^2 "
                     f"(Camera.m), the same {camera.n_open} cells in their mask and ours"),
        "lightfield": "their samples taken as ours; closed cells set to zero (their model ignores them)",
        "reference_plane": f"refDis = {camera.reference_distance:.9g} {unit}",
    }
    if camera.distances:
        record |= {
            "stack": ("S_i = w_i fs_i / (n_open dx dy du dv): their sum over the open cells of kernels of area "
                      "dx du x dy dv -> our mean over the open aperture times the detection weight"),
            "n_open": camera.n_open,
            "cell_volume": camera.cell_volume,
            "cell_volume_unit": f"{unit}^4",
            "plane_model": camera.detectors.describe(),
            "grid": "matched: their model has no magnification (synthetic focal length)",
        }
        if not camera.reference_is_a_plane:
            record["reference_plane"] += (
                f", none of the planes: the light field's camera has the one opaque plane refDis; the stack's camera "
                f"takes its last plane {camera.distances[-1]:.9g} {unit} as reference with pixel pitch "
                f"dx F_N / refDis = {camera.dx * camera.distances[-1] / camera.reference_distance:.9g} {unit} "
                f"(the same chief-ray angles), its weights referred to that plane")
    return record


def lightfield_from_matlab(lf: np.ndarray, camera: MatlabCamera, *, orientation: str = "inverted",
                           record: Mapping[str, Any] | None = None) -> LightField:
    """Their ``lf[x, y, u, v]`` (shape ``(nx, ny, nu, nv)``) as our light field, margin 0.

    ``record`` is the provenance (default: a fresh one with the conversion).
    """
    lf = np.asarray(lf, dtype=np.float64)
    if lf.shape != camera.lightfield_shape:
        raise FocalstackError(f"the light field is {' x '.join(map(str, lf.shape))}, but the camera makes lf(x, y, u, v) "
                              f"{' x '.join(map(str, camera.lightfield_shape))}")
    our_camera = camera.lightfield_camera()
    data = our_lightfield_order(lf, orientation)
    data[~our_camera.open_cells] = 0.0
    if record is None:
        record = provenance(importer="focalstack.matlab", matlab_camera=camera.to_dict(),
                            matlab_conversion=conversion_record(camera, orientation))
    return LightField(data, our_camera, 0, dict(record))


def stack_from_matlab(fs: np.ndarray, camera: MatlabCamera, *, orientation: str = "inverted",
                      record: Mapping[str, Any] | None = None) -> FocalStack:
    r"""Their ``fs[x, y, i]`` (shape ``(nx, ny, nF)``) as our matched-grid stack ``S_i = w_i J_i``.

    .. math:: S_i = w_i\,\frac{fs_i}{n_{open}\,dx\,dy\,du\,dv}

    Raises
    ------
    FocalstackError
        Even pixel counts (their ``conv2(..., 'same')`` then centres the kernel half a
        pixel off) or a shear beyond their kernel's reach (their stack lost light).
    """
    fs = np.asarray(fs, dtype=np.float64)
    if fs.shape != camera.stack_shape:
        raise FocalstackError(f"the focal stack is {' x '.join(map(str, fs.shape))}, but the camera makes fs(x, y, i) "
                              f"{' x '.join(map(str, camera.stack_shape))}")
    check_their_kernel(camera)
    our_camera = camera.stack_camera()
    data = our_stack_order(fs, orientation) * (our_camera.weights / (camera.n_open * camera.cell_volume))[:, None, None]
    if record is None:
        record = provenance(importer="focalstack.matlab", matlab_camera=camera.to_dict(),
                            matlab_conversion=conversion_record(camera, orientation))
    # Their stack is the sum over the light field's cells (no continuous aperture): say so for the layer solvers.
    return FocalStack(data, our_camera, "matched", dict(record), {"aperture": "cells"})


def check_their_kernel(camera: MatlabCamera) -> None:
    """Refuse a stack that their ``GfocalStack`` could not have computed as our model does.

    Their kernel is sampled on the image grid, ``(n - 1)/2`` pixels each way, and
    ``conv2(..., 'same')`` centres it only for odd ``n``.
    """
    for axis, n in (("nx", camera.nx), ("ny", camera.ny)):
        if n % 2 == 0:
            raise FocalstackError(f"{axis} = {n} is even: their conv2(..., 'same') centres the {n}-pixel kernel half a "
                                  f"pixel off the grid, a stack our model does not describe (use odd sizes, as their "
                                  f"importLF.m does)")
    reach, half = camera.kernel_reach(), (min(camera.nx, camera.ny) - 1) / 2
    if reach - 1 > half:
        raise FocalstackError(f"the planes shear by up to {reach - 1:.1f} pixels over the aperture, but their kernel "
                              f"spans only {half:g} pixels each way: their stack lost light our model keeps "
                              f"(use more pixels)")


# ---------------------------------------------------------------------- the import
@dataclass
class MatlabImport:
    """What :func:`read_matlab` read: the light field and/or the stack, and their variable names."""

    lightfield: LightField | None
    stack: FocalStack | None
    variables: dict[str, str]


def read_matlab(path: str | os.PathLike, camera: MatlabCamera, *, what: str = "both",
                lightfield_variable: str | None = None, stack_variable: str | None = None,
                orientation: str = "inverted", camera_source: Any = None) -> MatlabImport:
    """Read their light field and/or focal stack from a ``.mat`` file (v7 or older).

    Parameters
    ----------
    path : path
        The ``.mat`` file.
    camera : MatlabCamera
        Their camera, from :meth:`MatlabCamera.from_table`.
    what : {"lightfield", "stack", "both"}
        What to read.
    lightfield_variable, stack_variable : str, optional
        Variable names; default the first of :data:`LIGHTFIELD_VARIABLES` /
        :data:`STACK_VARIABLES` the file holds.
    orientation : {"inverted", "upright"}
        How their images lie (module docstring).
    camera_source : object, optional
        Where the camera description came from, for the provenance record.

    Returns
    -------
    MatlabImport
        ``lightfield`` (margin 0, float64) and ``stack`` (matched grid, float64), each
        ``None`` when not asked for; the provenance records the source file, the
        variables, their camera and every conversion.
    """
    path = Path(path)
    what = choice("what", what, WHAT)
    orientation = choice("orientation", orientation, ORIENTATIONS)
    variables = mat_variables(path)
    names: dict[str, str] = {}
    if what in ("lightfield", "both"):
        names["lightfield"] = choose_variable(path, variables, lightfield_variable, LIGHTFIELD_VARIABLES,
                                              "light-field", "--lightfield-variable"
                                              + (" (or import the stack alone: --what stack)" if what == "both" else ""))
    if what in ("stack", "both"):
        if not camera.distances:
            raise FocalstackError("a focal stack needs the camera's plane distances focalStackDis")
        names["stack"] = choose_variable(path, variables, stack_variable, STACK_VARIABLES, "focal-stack",
                                         "--stack-variable"
                                         + (" (or import the light field alone: --what lightfield)" if what == "both" else ""))
    # Refuse what cannot fit before loading: the loaded array, our float64 copy and the float32 file.
    size = sum(math.prod(variables[n][0]) for n in names.values())
    check_memory(size * 20.0, f"{format_bytes(size * 8.0)} of MATLAB arrays", "import a smaller file")
    loaded = _load(path, sorted(set(names.values())))
    record = provenance(source=str(path.resolve()), importer="focalstack.matlab", matlab_variables=names,
                        matlab_camera=camera.to_dict(), matlab_conversion=conversion_record(camera, orientation))
    if camera_source is not None:
        record["matlab_camera_source"] = camera_source
    lightfield = stack = None
    if "lightfield" in names:
        n = names["lightfield"]
        lf = _their_array(path, n, loaded[n], camera.lightfield_shape, "a light field", "lf(x, y, u, v)")
        closed = ~camera.their_open_cells()
        dropped = int(np.count_nonzero(np.any(lf[:, :, closed] != 0, axis=(0, 1))))
        lightfield = lightfield_from_matlab(lf, camera, orientation=orientation,
                                            record=record | {"matlab_closed_cells_with_data": dropped})
    if "stack" in names:
        n = names["stack"]
        fs = _their_array(path, n, loaded[n], camera.stack_shape, "a focal stack", "fs(x, y, i)")
        stack = stack_from_matlab(fs, camera, orientation=orientation, record=record)
    return MatlabImport(lightfield, stack, names)

