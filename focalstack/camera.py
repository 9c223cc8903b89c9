"""Camera description: a thin lens followed by a stack of partially transparent planes.

Everything here follows ``DESIGN.md`` sections 1 and 2: SI metres, the lens at the
origin, image distances ``F_1 < ... < F_N`` behind it, the light field on the
reference plane ``F_ref`` (the last plane unless stated) and the aperture sampled
on a regular ``n_v x n_u`` grid of cells of pitch ``du``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from focalstack.checks import check_keys, integer, integer_pair, number
from focalstack.errors import FocalstackError
from focalstack.limits import check_memory
from focalstack.placement import image_distance, object_distance, place_planes

#: Fraction of normally incident light absorbed by one graphene layer.
GRAPHENE_ABSORPTION = 0.023
#: Pixel grids of a stack: identical pixels on every plane, or every plane on the reference field of view.
GRIDS = ("physical", "matched")
#: Aperture models of a rendered stack: the continuous disc, or the union of the open light-field cells.
APERTURES = ("disc", "cells")


def shear_of_distance(reference_distance: float, image_distance: float | np.ndarray) -> np.ndarray:
    r"""Shear :math:`b = F_{ref}/F - 1` (dimensionless) of a plane, or of the image of an object, at ``F`` [m].

    A point imaged at ``F`` appears in view ``u`` of the reference-plane light field
    at ``x_0 + b u`` (``DESIGN.md`` section 3); ``b = 0`` on the reference plane.
    """
    return reference_distance / np.asarray(image_distance, dtype=float) - 1.0


def grid_centres(count: int, pitch: float) -> np.ndarray:
    """Centres ``pitch (m - (count - 1)/2)``, ``m = 0 .. count-1``, of a grid centred on the axis [m]."""
    return pitch * (np.arange(count) - (count - 1) / 2)


def open_aperture_cells(views: tuple[int, int], du: float, aperture_diameter: float) -> np.ndarray:
    """Boolean ``(n_v, n_u)`` mask of the cells whose centre lies in the aperture disc.

    Cell ``(q, p)`` is open when ``u_p^2 + v_q^2 <= (D/2)^2`` (``DESIGN.md`` section 2),
    with a relative tolerance of ``1e-12`` so that centres on the rim count as inside.
    """
    v, u = np.meshgrid(grid_centres(views[0], du), grid_centres(views[1], du), indexing="ij")
    return u**2 + v**2 <= (aperture_diameter / 2) ** 2 * (1 + 1e-12)


@dataclass(frozen=True)
class Plane:
    """One detector plane.

    Parameters
    ----------
    distance : float
        Image distance ``F_i`` behind the lens [m].
    absorption : float
        Fraction ``a_i`` of the incident light the plane detects, in (0, 1].
    transmission : float
        Fraction ``gamma_i`` passed on to the planes behind, in (0, 1]; 0 for the
        opaque last plane.
    layers : int or None
        Graphene layers, when ``absorption`` was derived as ``1 - (1 - A1)^k``.
    """

    distance: float
    absorption: float
    transmission: float
    layers: int | None = None

    @classmethod
    def graphene(cls, distance: float, layers: int = 1, transmission: float | None = None) -> "Plane":
        """A transparent plane of ``layers`` graphene sheets (``transmission`` defaults to ``1 - a``).

        The values are checked (and made floats) by :class:`Camera`, which names the plane.
        """
        layers = integer("layers", layers, minimum=1)
        absorption = 1.0 - (1.0 - GRAPHENE_ABSORPTION) ** layers
        if transmission is None:
            transmission = 1.0 - absorption
        return cls(distance, absorption, transmission, layers)

    @classmethod
    def opaque(cls, distance: float, quantum_efficiency: float = 1.0) -> "Plane":
        """The conventional last sensor: absorbs ``quantum_efficiency``, transmits nothing."""
        return cls(distance, quantum_efficiency, 0.0, None)

    def to_dict(self) -> dict[str, Any]:
        out = {"distance": self.distance, "absorption": self.absorption, "transmission": self.transmission}
        if self.layers is not None:
            out["layers"] = self.layers
        return out


@dataclass(frozen=True)
class Camera:
    """A thin lens and ``N`` detector planes, with the light-field sampling grid.

    Parameters
    ----------
    focal_length : float
        Lens focal length ``f`` [m].
    aperture_diameter : float
        Diameter ``D`` of the circular aperture [m].
    pixel_pitch : float
        Pixel pitch ``dx`` shared by every plane [m].
    resolution : (int, int)
        Pixel counts ``(n_y, n_x)`` of every plane (array order: rows, columns).
    planes : tuple of Plane
        Planes in strictly increasing image distance; the last one is opaque.
    views : (int, int), default (1, 1)
        Aperture cells ``(n_v, n_u)`` of the light-field grid.
    du : float or None, default None
        Aperture-cell pitch [m]; ``None`` tiles the diameter, ``du = D / max(n_u, n_v)``.
    reference_distance : float or None, default None
        Image distance of the reference plane, which must be one of the planes;
        ``None`` picks the last plane.
    working_range : (float, float) or None, default None
        Object distances ``(z_near, z_far)`` [m] the camera is designed for.
    """

    focal_length: float
    aperture_diameter: float
    pixel_pitch: float
    resolution: tuple[int, int]
    planes: tuple[Plane, ...]
    views: tuple[int, int] = (1, 1)
    du: float | None = None
    reference_distance: float | None = None
    working_range: tuple[float, float] | None = None
    _open: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        set_("focal_length", number("focal_length", self.focal_length, low=0))
        set_("aperture_diameter", number("aperture_diameter", self.aperture_diameter, low=0))
        set_("pixel_pitch", number("pixel_pitch", self.pixel_pitch, low=0))
        set_("resolution", integer_pair("resolution", self.resolution))
        set_("views", integer_pair("views", self.views))
        if not tuple(self.planes):
            raise FocalstackError("planes: at least one plane is needed")
        planes = []
        for i, plane in enumerate(self.planes):
            name = f"planes[{i}]"
            d = number(f"{name}.distance", plane.distance, low=0)
            if d <= self.focal_length:
                raise FocalstackError(
                    f"{name}.distance {d * 1e3:.4f} mm is at or inside the focal length "
                    f"{self.focal_length * 1e3:.4f} mm: no real image forms there")
            a = number(f"{name}.absorption", plane.absorption, low=0, high=1)
            t = number(f"{name}.transmission", plane.transmission, low=0, high=1,
                       low_inclusive=i == len(self.planes) - 1)
            if a + t > 1 + 1e-12:
                raise FocalstackError(
                    f"{name}: absorption {a} plus transmission {t} exceeds 1 (the plane would create light)")
            planes.append(replace(plane, distance=d, absorption=a, transmission=t))
        planes = tuple(planes)
        distances = [p.distance for p in planes]
        for i in range(1, len(distances)):
            if not distances[i] > distances[i - 1]:
                raise FocalstackError(
                    f"planes: distances must be strictly increasing, but planes[{i}] at "
                    f"{distances[i] * 1e3:.4f} mm is not behind planes[{i - 1}] at {distances[i - 1] * 1e3:.4f} mm")
        set_("planes", planes)
        if self.reference_distance is None:
            set_("reference_distance", distances[-1])
        else:
            ref = number("reference_distance", self.reference_distance, low=0)
            match = [d for d in distances if math.isclose(d, ref, rel_tol=1e-9)]
            if not match:
                raise FocalstackError(
                    f"reference_distance {ref * 1e3:.4f} mm is not one of the planes "
                    f"({', '.join(f'{d * 1e3:.4f}' for d in distances)} mm)")
            set_("reference_distance", match[0])
        if self.du is None:
            set_("du", self.aperture_diameter / max(self.views))
        else:
            set_("du", number("du", self.du, low=0))
        if self.working_range is not None:
            try:
                near, far = (float(z) for z in self.working_range)
            except (TypeError, ValueError):
                raise FocalstackError(f"working_range must be [near, far] in metres, got {self.working_range!r}") from None
            if not (self.focal_length < near < far):
                raise FocalstackError(
                    f"working_range must satisfy focal_length < near < far, got [{near}, {far}] m")
            set_("working_range", (near, far))
        # The mask is built from three float64 grids of the view count: refuse one that cannot fit.
        check_memory(24.0 * self.views[0] * self.views[1],
                     f"a {self.views[0]} x {self.views[1]} view grid (its aperture mask)", "use fewer views")
        is_open = open_aperture_cells(self.views, self.du, self.aperture_diameter)
        if not is_open.any():
            raise FocalstackError(
                f"the aperture is empty: no cell centre of the {self.views[0]} x {self.views[1]} "
                f"grid with du = {self.du * 1e3:.4f} mm lies inside the {self.aperture_diameter * 1e3:.4f} mm disc")
        is_open.setflags(write=False)
        set_("_open", is_open)

    # ------------------------------------------------------------------ geometry
    @property
    def n_planes(self) -> int:
        return len(self.planes)

    @property
    def plane_distances(self) -> np.ndarray:
        """Image distances ``F_i`` [m], ascending."""
        return np.array([p.distance for p in self.planes])

    @property
    def reference_index(self) -> int:
        return int(np.flatnonzero(self.plane_distances == self.reference_distance)[0])

    @property
    def focus_distances(self) -> np.ndarray:
        """Object distance ``z_i = 1 / (1/f - 1/F_i)`` each plane is focused on [m]."""
        return object_distance(self.focal_length, self.plane_distances)

    @property
    def magnifications(self) -> np.ndarray:
        """``F_ref / F_i``: size of the reference grid relative to each plane's image."""
        return self.reference_distance / self.plane_distances

    @property
    def shears(self) -> np.ndarray:
        """Shear ``b_i = F_ref/F_i - 1`` of the synthetic-focal-length model (dimensionless)."""
        return shear_of_distance(self.reference_distance, self.plane_distances)

    @property
    def absorptions(self) -> np.ndarray:
        return np.array([p.absorption for p in self.planes])

    @property
    def transmissions(self) -> np.ndarray:
        return np.array([p.transmission for p in self.planes])

    @property
    def weights(self) -> np.ndarray:
        r"""Detection weights :math:`w_i = a_i \prod_{j<i}\gamma_j (F_{ref}/F_i)^2`.

        A uniform scene of radiance 1 gives ``S_i = w_i`` away from the field edge.
        """
        passed = np.concatenate([[1.0], np.cumprod(self.transmissions[:-1])])
        return self.absorptions * passed * self.magnifications**2

    @property
    def x_coords(self) -> np.ndarray:
        """Pixel centres ``x_m = dx (m - (n_x - 1)/2)`` on the reference plane [m]."""
        return grid_centres(self.resolution[1], self.pixel_pitch)

    @property
    def y_coords(self) -> np.ndarray:
        return grid_centres(self.resolution[0], self.pixel_pitch)

    @property
    def u_coords(self) -> np.ndarray:
        """Aperture-cell centres ``u_p = du (p - (n_u - 1)/2)`` [m]."""
        return grid_centres(self.views[1], self.du)

    @property
    def v_coords(self) -> np.ndarray:
        return grid_centres(self.views[0], self.du)

    @property
    def open_cells(self) -> np.ndarray:
        """Boolean ``(n_v, n_u)`` mask: cell centre inside the aperture disc (read-only)."""
        return self._open

    @property
    def n_open(self) -> int:
        return int(self._open.sum())

    @property
    def field_of_view(self) -> tuple[float, float]:
        """Extent ``(height, width)`` of the reference grid [m]."""
        return self.resolution[0] * self.pixel_pitch, self.resolution[1] * self.pixel_pitch

    # ------------------------------------------------------------------ variants
    def with_planes(self, planes: Sequence[Plane], reference_distance: float | None = None) -> "Camera":
        """The same lens and grid with other planes (the reference stays put unless given)."""
        ref = self.reference_distance if reference_distance is None else reference_distance
        return replace(self, planes=tuple(planes), reference_distance=ref)

    def with_grid(self, *, resolution: Any = None, views: Any = None, pixel_pitch: float | None = None,
                  du: float | None = None) -> "Camera":
        """The same optics sampled on another grid; ``du`` is re-derived unless given."""
        return replace(
            self,
            resolution=self.resolution if resolution is None else resolution,
            pixel_pitch=self.pixel_pitch if pixel_pitch is None else pixel_pitch,
            views=self.views if views is None else views,
            du=du if du is not None else (self.du if views is None else None),
        )

    # ------------------------------------------------------------------ (de)serialisation
    def to_metadata(self) -> dict[str, Any]:
        """The ``camera``, ``planes`` and ``reference_distance`` entries of a file header."""
        camera = {
            "focal_length": self.focal_length,
            "aperture_diameter": self.aperture_diameter,
            "pixel_pitch": self.pixel_pitch,
            "resolution": list(self.resolution),
            "views": list(self.views),
            "du": self.du,
        }
        if self.working_range is not None:
            camera["working_range"] = list(self.working_range)
        planes = []
        for plane, z, w in zip(self.planes, self.focus_distances, self.weights):
            planes.append(plane.to_dict() | {"focus_distance": float(z), "weight": float(w)})
        return {"camera": camera, "planes": planes, "reference_distance": self.reference_distance}

    @classmethod
    def from_metadata(cls, meta: Mapping[str, Any]) -> "Camera":
        """Rebuild a camera from a file header and check the derived weights it records."""
        for key in ("camera", "planes", "reference_distance"):
            if key not in meta:
                raise FocalstackError(f"metadata: missing key {key!r}")
        cam = meta["camera"]
        check_keys("metadata camera", cam,
                   ("focal_length", "aperture_diameter", "pixel_pitch", "resolution", "views", "du", "working_range"),
                   ("focal_length", "aperture_diameter", "pixel_pitch", "resolution"))
        if not isinstance(meta["planes"], list):
            raise FocalstackError("metadata planes must be a list")
        planes = []
        for i, p in enumerate(meta["planes"]):
            check_keys(f"metadata planes[{i}]", p,
                       ("distance", "absorption", "transmission", "layers", "focus_distance", "weight"),
                       ("distance", "absorption", "transmission"))
            planes.append(Plane(p["distance"], p["absorption"], p["transmission"], p.get("layers")))
        camera = cls(cam["focal_length"], cam["aperture_diameter"], cam["pixel_pitch"], cam["resolution"],
                     tuple(planes), cam.get("views", (1, 1)), cam.get("du"), meta["reference_distance"],
                     cam.get("working_range"))
        for i, (p, w) in enumerate(zip(meta["planes"], camera.weights)):
            if "weight" in p and not math.isclose(float(p["weight"]), w, rel_tol=1e-6):
                raise FocalstackError(
                    f"metadata planes[{i}].weight is {p['weight']} but its absorption, transmissions "
                    f"and distance give {w:.9g}: inconsistent metadata")
        return camera

    @classmethod
    def from_scene(cls, table: Mapping[str, Any]) -> "Camera":
        """Build a camera from the ``[camera]`` table of a scene file.

        ``planes`` is either a list of tables (``distance`` plus ``layers`` or
        ``absorption``, optional ``transmission``; the last plane is opaque with
        ``quantum_efficiency``) or a placement table ``{rule, count, layers,
        transmission}`` designed for ``working_range``.
        """
        check_keys("camera", table,
                   ("focal_length", "aperture_diameter", "pixel_pitch", "resolution", "views", "du",
                    "working_range", "planes", "quantum_efficiency", "reference_distance"),
                   ("focal_length", "aperture_diameter", "pixel_pitch", "resolution", "planes"))
        qe = number("camera.quantum_efficiency", table.get("quantum_efficiency", 1.0), low=0, high=1)
        spec = table["planes"]
        if isinstance(spec, Mapping):
            check_keys("camera.planes", spec, ("rule", "count", "layers", "transmission"), ("count",))
            if "working_range" not in table:
                raise FocalstackError("camera: a placement rule for planes needs camera.working_range")
            near, far = table["working_range"]
            placement = place_planes(number("camera.focal_length", table["focal_length"], low=0),
                                     near, far, spec["count"], rule=spec.get("rule", "fourier"))
            distances = placement.distances
            layers = [spec.get("layers", 1)] * len(distances)
            transmissions = [spec.get("transmission")] * len(distances)
            absorptions = [None] * len(distances)
        elif isinstance(spec, list) and spec:
            distances, layers, absorptions, transmissions = [], [], [], []
            for i, p in enumerate(spec):
                check_keys(f"camera.planes[{i}]", p, ("distance", "layers", "absorption", "transmission"),
                           ("distance",))
                if "layers" in p and "absorption" in p:
                    raise FocalstackError(f"camera.planes[{i}]: give layers or absorption, not both")
                distances.append(p["distance"])
                layers.append(p.get("layers", 1 if "absorption" not in p else None))
                absorptions.append(p.get("absorption"))
                transmissions.append(p.get("transmission"))
        else:
            raise FocalstackError("camera.planes must be a non-empty list of planes or a placement table")
        planes = []
        for i, d in enumerate(distances):
            if i == len(distances) - 1:
                planes.append(Plane.opaque(d, qe))
            elif absorptions[i] is not None:
                a = number(f"camera.planes[{i}].absorption", absorptions[i], low=0, high=1)
                t = 1.0 - a if transmissions[i] is None else transmissions[i]
                planes.append(Plane(float(d), a, float(t)))
            else:
                planes.append(Plane.graphene(d, layers[i], transmissions[i]))
        return cls(table["focal_length"], table["aperture_diameter"], table["pixel_pitch"], table["resolution"],
                   tuple(planes), table.get("views", (1, 1)), table.get("du"), table.get("reference_distance"),
                   table.get("working_range"))

    def describe(self) -> str:
        """A human-readable summary in millimetres."""
        lines = [
            f"f = {self.focal_length * 1e3:.3f} mm, D = {self.aperture_diameter * 1e3:.3f} mm, "
            f"{self.resolution[0]} x {self.resolution[1]} pixels of {self.pixel_pitch * 1e6:.2f} um, "
            f"{self.views[0]} x {self.views[1]} views (du = {self.du * 1e3:.4f} mm, {self.n_open} open)",
            f"{'plane':>5} {'F [mm]':>10} {'focus [mm]':>11} {'absorb':>7} {'transmit':>8} {'weight':>8} {'shear':>9}",
        ]
        for i, (p, z, w, b) in enumerate(zip(self.planes, self.focus_distances, self.weights, self.shears)):
            ref = " (ref)" if p.distance == self.reference_distance else ""
            lines.append(f"{i + 1:>5} {p.distance * 1e3:>10.4f} {z * 1e3:>11.1f} {p.absorption:>7.4f} "
                         f"{p.transmission:>8.4f} {w:>8.5f} {b:>+9.5f}{ref}")
        return "\n".join(lines)


def refocus_distance(camera: Camera, *, object_distance_m: float | None = None,
                     image_distance_m: float | None = None) -> float:
    """Image distance of a virtual plane given either its object or its image distance [m]."""
    if (object_distance_m is None) == (image_distance_m is None):
        raise FocalstackError("give exactly one of an object distance or an image distance")
    if image_distance_m is not None:
        distance = number("image distance", image_distance_m, low=camera.focal_length)
    else:
        z = number("object distance", object_distance_m, low=0)
        if z <= camera.focal_length:
            raise FocalstackError(f"object distance {z} m is inside the focal length {camera.focal_length} m")
        distance = float(image_distance(camera.focal_length, z))
    # A virtual plane whose views shift further across the aperture than the image is wide sees only
    # blur and the light field's border: no object of the scene can be in focus there.
    shift = abs(camera.reference_distance / distance - 1.0) * aperture_reach(camera) / camera.pixel_pitch
    if shift > max(camera.resolution):
        raise FocalstackError(f"refocusing at image distance {distance:.6g} m shifts the views by {shift:.3g} px "
                              f"across the aperture, more than the {max(camera.resolution)} px image: nothing "
                              f"there can be in focus (object distances near the working range "
                              f"{_range_text(camera)} refocus)")
    return distance


def _range_text(camera: Camera) -> str:
    return "of the planes" if camera.working_range is None else "{:.4g} to {:.4g} m".format(*camera.working_range)


# ---------------------------------------------------------------------- the light field's margin
def kernel_reach(shears: np.ndarray, aperture_reach: float, pixel_pitch: float) -> int:
    """Largest pixel offset a sheared plane reads from the light field: ``ceil(max|b| u_max / dx) + 1``.

    ``aperture_reach`` is ``u_max``, the largest ``|u|`` the aperture admits [m] (the
    outer edge of the open cells, or ``D/2`` for the disc); the ``+ 1`` covers the pixel
    footprint (conservatively: the last non-zero kernel offset is ``ceil(max|b| u_max / dx)``).
    """
    return int(math.ceil(float(np.max(np.abs(shears))) * aperture_reach / pixel_pitch - 1e-9)) + 1


def aperture_reach(camera: "Camera") -> float:
    """Largest ``|u|`` or ``|v|`` over the open cells, cell edges included [m]."""
    q, p = np.nonzero(camera.open_cells)
    return float(max(np.abs(camera.v_coords[q]).max(), np.abs(camera.u_coords[p]).max()) + camera.du / 2)


def plane_distances_or_default(camera: "Camera", plane_distances: Sequence[float] | np.ndarray | None) -> np.ndarray:
    """``plane_distances`` [m] checked (finite, beyond the focal length), or the camera's planes for ``None``."""
    if plane_distances is None:
        return camera.plane_distances
    d = np.atleast_1d(np.asarray(plane_distances, dtype=float))
    if d.ndim != 1 or d.size == 0:
        raise FocalstackError("plane_distances must be a non-empty list of image distances [m]")
    if not (np.isfinite(d).all() and (d > camera.focal_length).all()):
        raise FocalstackError(f"plane_distances must be finite and beyond the focal length "
                              f"{camera.focal_length} m, got {d.tolist()}")
    return d


def required_margin(camera: "Camera", plane_distances: Sequence[float] | np.ndarray | None = None) -> int:
    """Margin [pixels] that lets the light field explain every pixel of every plane.

    ``ceil(max_i |b_i| u_max / dx) + 1`` (:func:`kernel_reach`) with ``u_max`` the outer
    edge of the open aperture cells; ``plane_distances`` defaults to the camera's planes.
    """
    shears = shear_of_distance(camera.reference_distance, plane_distances_or_default(camera, plane_distances))
    return kernel_reach(shears, aperture_reach(camera), camera.pixel_pitch)


# ---------------------------------------------------------------------- comparing cameras
#: What :func:`check_same_camera` compares: the optics and planes (what took a stack), and the
#: light-field sampling grid (what makes two light fields comparable pixel by pixel).
CAMERA_ASPECTS = ("optics", "planes", "grid")


def check_same_camera(a: Camera, b: Camera, *, aspects: Sequence[str] = CAMERA_ASPECTS,
                      what: str = "the cameras differ in") -> None:
    """Refuse, in one line naming the first difference, two cameras that differ in ``aspects``.

    ``"optics"``: resolution, focal length, aperture diameter, pixel pitch, reference distance;
    ``"planes"``: the number and distances of the planes; ``"grid"``: the resolution, view grid,
    pixel pitch, cell pitch ``du``, reference distance and focal length (the view grid is how a
    light field is sampled, not the camera, so a stack is compared without it). Lengths agree to
    a relative ``1e-9``. The message is ``f"{what} {name}: {a's} against {b's}"``.
    """
    unknown = sorted(set(aspects) - set(CAMERA_ASPECTS))
    if unknown:
        raise FocalstackError(f"unknown camera aspect {unknown[0]!r} (choose from {', '.join(CAMERA_ASPECTS)})")
    counts, lengths = {}, {}
    if "optics" in aspects or "grid" in aspects:
        counts["resolution"] = (a.resolution, b.resolution)
    if "planes" in aspects:
        counts["planes"] = (a.n_planes, b.n_planes)
    if "grid" in aspects:
        counts["views"] = (a.views, b.views)
    if "optics" in aspects or "grid" in aspects:
        lengths["focal length"] = (a.focal_length, b.focal_length)
        lengths["pixel pitch"] = (a.pixel_pitch, b.pixel_pitch)
        lengths["reference distance"] = (a.reference_distance, b.reference_distance)
    if "optics" in aspects:
        lengths["aperture diameter"] = (a.aperture_diameter, b.aperture_diameter)
    if "grid" in aspects:
        lengths["aperture-cell pitch du"] = (a.du, b.du)
    for name, (x, y) in counts.items():
        if x != y:
            raise FocalstackError(f"{what} {name}: {x} against {y}")
    for name, (x, y) in lengths.items():
        if not math.isclose(x, y, rel_tol=1e-9):
            raise FocalstackError(f"{what} {name}: {x} m against {y} m")
    if "planes" in aspects and not np.allclose(a.plane_distances, b.plane_distances, rtol=1e-9, atol=0):
        raise FocalstackError(f"{what} plane distances: {a.plane_distances} m against {b.plane_distances} m")
