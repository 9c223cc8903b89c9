r"""Mitsuba sensor ``focalstack``: a thin lens followed by ``N`` partially transparent planes.

One ``mi.render`` call renders every plane: the film holds the planes side by
side (width ``N * n_x``, height ``n_y``) and each sample, through its film
position, lands on one pixel of one plane. With a box reconstruction filter and
uniform aperture sampling the pixel value is

.. math:: S_i[m] = w_i \, \frac{1}{|\text{pixel}|\,|\mathcal A|}
          \int_\text{pixel} \int_{\mathcal A} l_i(x, u)\, du\, dx,

the detection weight ``w_i`` (``DESIGN.md`` section 1) times the mean radiance
over the pixel and the open aperture ``A``. Registered by
:func:`focalstack.render.set_variant`; import it only after a variant is set.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from focalstack import checks
from focalstack.camera import APERTURES, GRIDS
from focalstack.errors import FocalstackError
from focalstack.render.optics import (
    check_box_filter,
    check_property_names,
    conjugate_distance,
    cos_theta,
    film_position,
    finish_ray,
    lens_ray,
    lookup,
    opaque_floats,
    opaque_scalars,
    open_cell_centres,
    parameter,
    per_plane,
    read_choice,
    read_list,
    read_number,
    read_pair,
    sample_ray_differential,
    unsupported,
)

PLUGIN = "focalstack"
LENSES = ("thin", "none")


class FocalStackSensor(mi.Sensor):
    r"""Focal-stack sensor.

    Parameters (Mitsuba properties; lengths in metres)
    --------------------------------------------------
    focal_length : float, required
        Focal length ``f`` of the thin lens.
    aperture_diameter : float, required
        Diameter ``D`` of the circular aperture.
    distances : str, required
        Comma-separated image distances ``F_1 < ... < F_N`` of the planes, each ``> f``.
    weights : str, default ``"1, ..., 1"``
        Comma-separated detection weights ``w_i`` (non-negative); the pipeline passes
        ``recon.camera.Camera.weights``.
    pixel_pitch : float, required
        Pixel pitch ``dx`` of the detector (of the reference plane for ``grid="matched"``).
    reference_distance : float, default: the last distance
        ``F_ref``, used by ``grid="matched"``.
    grid : str, default ``"physical"``
        ``"physical"``: pitch ``dx`` on every plane; ``"matched"``: pitch ``dx F_i / F_ref``,
        so that every plane covers the reference field of view.
    aperture : str, default ``"disc"``
        ``"disc"``: the continuous disc of diameter ``D``; ``"cells"``: the union of the
        open ``du x du`` cells of the light-field grid (``views``, ``du``).
    views : int or str, default 1
        Light-field grid ``n`` or ``"n_v, n_u"``; only for ``aperture="cells"``.
    du : float, default ``D / max(n_v, n_u)``
        Aperture-cell pitch; only for ``aperture="cells"``.
    cos4 : bool, default False
        Multiply by ``cos^4`` of the angle of the in-camera ray (off-axis fall-off,
        not part of the analytic model).
    lens : str, default ``"thin"``
        ``"thin"``: the ideal thin lens bends every ray to the conjugate point ``Q``
        (:func:`focalstack.render.optics.lens_ray`); ``"none"``: no bending, the sensor emits the
        straight in-camera ray from the pixel point ``P = (x, y, -F)`` through the
        aperture point ``A = (-u, -v, 0)`` and on, so the scene must hold a physical
        lens (e.g. :class:`focalstack.render.lens.PlanoConvexLens`) and the aperture disc
        is the stop on ``z = 0``.
    to_world : transform, default identity
        Camera frame to world (lens at the origin looking along +z, +y up).
    film : film, required width ``N * n_x``
        Use ``hdrfilm`` with a ``box`` filter so a pixel is the mean of its samples.
    sampler : sampler
        Any Mitsuba sampler; its seed comes from ``mi.render(..., seed=...)``.

    ``mi.traverse`` exposes ``distances``, ``focal_length`` and ``aperture_diameter``
    (differentiable, so a detector layout can be optimised) and ``weights``. With
    ``aperture="cells"`` the cell pitch ``du`` stays that of construction, and ``D``
    only decides which cells are open (its derivative is zero).

    Rays start on the lens (``lens="thin"``) or on the pixel (``"none"``), with no near
    clip. The wavelength sample only picks wavelengths (spectral variants); geometry
    uses the film and aperture samples.
    """

    def __init__(self, props: mi.Properties) -> None:
        super().__init__(props)
        check_property_names(PLUGIN, props, ("focal_length", "aperture_diameter", "distances", "weights",
                                             "pixel_pitch", "reference_distance", "grid", "aperture", "views",
                                             "du", "cos4", "lens"))
        self.focal_length = read_number(PLUGIN, props, "focal_length")
        self.aperture_diameter = read_number(PLUGIN, props, "aperture_diameter")
        self.pixel_pitch = read_number(PLUGIN, props, "pixel_pitch")
        distances = read_list(PLUGIN, props, "distances")
        self.check_distances(distances)
        weights = read_list(PLUGIN, props, "weights", required=False) or [1.0] * len(distances)
        if len(weights) != len(distances) or min(weights) < 0:
            raise FocalstackError(f"{PLUGIN} sensor: weights must hold {len(distances)} non-negative numbers "
                                  f"(one per distance), got {weights}")
        self.reference_distance = read_number(PLUGIN, props, "reference_distance", distances[-1])
        self.grid = read_choice(PLUGIN, props, "grid", GRIDS)
        self.aperture = read_choice(PLUGIN, props, "aperture", APERTURES)
        self.lens = read_choice(PLUGIN, props, "lens", LENSES)
        views = read_pair(PLUGIN, props, "views")
        du = read_number(PLUGIN, props, "du", self.aperture_diameter / max(views))
        if self.aperture == "disc" and ("views" in props or "du" in props):
            raise FocalstackError(f"{PLUGIN} sensor: views and du only apply to aperture='cells'")
        self.cos4 = props.get("cos4", False)
        if not isinstance(self.cos4, bool):  # a string "false" would otherwise read as True
            raise FocalstackError(f"{PLUGIN} sensor: cos4 must be a boolean property (true or false), "
                                  f"got {self.cos4!r}")
        self.n_planes = len(distances)

        width, height = self.film().size()
        if width % self.n_planes:
            raise FocalstackError(f"{PLUGIN} sensor: the film width {width} must be {self.n_planes} planes "
                                  f"times the plane width")
        self.plane_size = (width // self.n_planes, height)  # (n_x, n_y)
        check_box_filter(PLUGIN, self.film())
        self.views, self.du = views, du
        self.m_needs_sample_3 = True

        # Differentiable parameters (double precision, see optics.parameter) and the weights;
        # parameters_changed derives the per-plane kernel values from them.
        self._focal_length = parameter([self.focal_length])
        self._aperture_diameter = parameter([self.aperture_diameter])
        self._distances = parameter(distances)
        self._weight = opaque_floats(weights)  # an array, so that mi.traverse can update it
        self._reference = parameter([self.reference_distance])
        self.parameters_changed()

    def check_distances(self, distances: list[float]) -> None:
        """Refuse image distances ``F_i`` [m] that are not strictly increasing beyond ``focal_length``."""
        if any(d <= self.focal_length for d in distances):
            raise FocalstackError(f"{PLUGIN} sensor: every distance must exceed focal_length "
                                  f"{self.focal_length} m (no real image forms inside it), got {distances}")
        if any(b <= a for a, b in zip(distances, distances[1:])):
            raise FocalstackError(f"{PLUGIN} sensor: distances must be strictly increasing, got {distances}")

    def traverse(self, callback: mi.TraversalCallback) -> None:
        """Expose the geometry (differentiable) and the detection weights to ``mi.traverse``.

        ``distances`` ``F_i``, ``focal_length`` ``f`` and ``aperture_diameter`` ``D`` [m] are
        double-precision arrays (:func:`focalstack.render.optics.parameter`); ``weights``
        ``w_i`` (one per plane) is not differentiable.
        """
        super().traverse(callback)
        callback.put("distances", self._distances, mi.ParamFlags.Differentiable)
        callback.put("focal_length", self._focal_length, mi.ParamFlags.Differentiable)
        callback.put("aperture_diameter", self._aperture_diameter, mi.ParamFlags.Differentiable)
        callback.put("weights", self._weight, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys: list[str] | None = None) -> None:
        """Check the parameters and derive the per-plane values the kernel reads from them.

        With ``z_i = f F_i / (F_i - f)`` and the pitch ``dx_i`` (``dx F_i / F_ref`` on the
        matched grid), the kernel reads ``z_i``, ``dx_i z_i / F_i`` (object-space pitch),
        ``dx_i``, ``F_i``, ``w_i`` and ``D / 2``, all computed here from the Dr.Jit
        parameters, so that gradients flow from them into ``sample_ray``.
        """
        for name, array in (("distances", self._distances), ("weights", self._weight),
                            ("focal_length", self._focal_length), ("aperture_diameter", self._aperture_diameter)):
            expected = 1 if name in ("focal_length", "aperture_diameter") else self.n_planes
            if dr.width(array) != expected:
                raise FocalstackError(f"{PLUGIN} sensor: {name} must hold {expected} value(s), got {dr.width(array)}")
        self.focal_length = checks.number(f"{PLUGIN} sensor: focal_length", float(self._focal_length[0]), low=0.0)
        self.aperture_diameter = checks.number(f"{PLUGIN} sensor: aperture_diameter",
                                               float(self._aperture_diameter[0]), low=0.0)
        distances = [float(d) for d in self._distances]
        self.check_distances(distances)
        self.distances, self.weights = distances, [float(w) for w in self._weight]
        self.cells = (open_cell_centres(self.views, self.du, self.aperture_diameter)
                      if self.aperture == "cells" else [])
        if self.aperture == "cells" and not self.cells:
            raise FocalstackError(f"{PLUGIN} sensor: no cell of the {self.views[0]} x {self.views[1]} grid with "
                                  f"du = {self.du} m lies inside the aperture")
        for array in (self._distances, self._focal_length, self._aperture_diameter, self._weight):
            dr.make_opaque(array)

        # Per-plane values as evaluated scalars (kernel parameters picked by plane index), so a
        # kernel is reused across cameras with the same number of planes.
        f, d = self._focal_length, self._distances
        scale = d / self._reference if self.grid == "matched" else dr.ones(mi.Float64, self.n_planes)
        pitch = self.pixel_pitch * scale
        object_distance = conjugate_distance(f, d)
        self._object_pitch = per_plane(pitch * object_distance / d)
        self._object_distance = per_plane(object_distance)
        self._pitch, self._distance = per_plane(pitch), per_plane(d)
        self._weights = opaque_scalars(self.weights)
        self._aperture_radius = per_plane(self._aperture_diameter / 2)[0]
        if self.cells:
            self._cell_u = opaque_floats([u for u, _ in self.cells])
            self._cell_v = opaque_floats([v for _, v in self.cells])
        super().parameters_changed(keys or [])

    def aperture_point(self, sample: mi.Point2f) -> tuple[mi.Float, mi.Float]:
        """Stored aperture point ``(u, v)`` [m], uniform on the disc or on the union of open cells."""
        if self.aperture == "disc":
            disc = mi.warp.square_to_uniform_disk_concentric(sample) * self._aperture_radius
            return disc.x, disc.y
        n = len(self.cells)
        scaled = sample.x * n
        cell = dr.minimum(mi.UInt32(scaled), n - 1)
        along = dr.clip(scaled - mi.Float(cell), 0.0, 1.0)  # sample.x reused within the chosen cell
        u = dr.gather(mi.Float, self._cell_u, cell) + (along - 0.5) * self.du
        v = dr.gather(mi.Float, self._cell_v, cell) + (sample.y - 0.5) * self.du
        return u, v

    def sample_ray(self, time: mi.Float, sample1: mi.Float, sample2: mi.Point2f, sample3: mi.Point2f,
                   active: mi.Bool = True) -> tuple[mi.Ray3f, mi.Spectrum]:
        n_x, n_y = self.plane_size
        column, row = film_position(self.film(), sample2)
        plane = dr.minimum(mi.UInt32(column * (1.0 / n_x)), self.n_planes - 1)
        # Stored pixel coordinates relative to the plane centre, in pixels.
        px = dr.clip(column - mi.Float(plane * n_x), 0.0, n_x) - 0.5 * n_x
        py = row - 0.5 * n_y
        u, v = self.aperture_point(sample3)
        if self.lens == "thin":
            # Q = (-x z/F, -y z/F, z) with x = px * pitch: the pitch is scaled to object space per plane.
            object_pitch = lookup(self._object_pitch, plane)
            origin, direction = lens_ray(-px * object_pitch, -py * object_pitch,
                                         lookup(self._object_distance, plane), u, v)
        else:  # straight from P = (x, y, -F) along A - P; the scene's glass does the bending
            pitch, distance = lookup(self._pitch, plane), lookup(self._distance, plane)
            x, y = px * pitch, py * pitch
            origin, direction = mi.Point3f(x, y, -distance), mi.Vector3f(-u - x, -v - y, distance)
        weight = lookup(self._weights, plane)
        if self.cos4:
            pitch = lookup(self._pitch, plane)
            weight *= dr.square(dr.square(cos_theta(px * pitch, py * pitch, lookup(self._distance, plane), u, v)))
        return finish_ray(self, time, sample1, origin, direction, weight, active)

    sample_ray_differential = sample_ray_differential  # optics: the ray of sample_ray, no differentials
    sample_direction = unsupported(PLUGIN, "sample_direction")
    pdf_direction = unsupported(PLUGIN, "pdf_direction")

    def to_string(self) -> str:
        n_x, n_y = self.plane_size
        return (f"FocalStackSensor[\n  focal_length = {self.focal_length},\n"
                f"  aperture_diameter = {self.aperture_diameter},\n  aperture = {self.aperture!r},\n"
                f"  distances = {self.distances},\n  weights = {self.weights},\n"
                f"  pixel_pitch = {self.pixel_pitch},\n  grid = {self.grid!r},\n"
                f"  reference_distance = {self.reference_distance},\n  plane_size = [{n_x}, {n_y}],\n"
                f"  cos4 = {self.cos4},\n  lens = {self.lens!r},\n  film = {self.film()}\n]")
