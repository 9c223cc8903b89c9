r"""Mitsuba sensor ``lightfield``: the ground-truth light field ``L[v, u, y, x]`` on the reference plane.

One ``mi.render`` call renders every open view: the film tiles the open aperture
cells row-major (cell order of ``np.argwhere(open_cells)``) on a grid of
:func:`tile_grid` tiles, each ``(n_y + 2 m) x (n_x + 2 m)`` pixels for a margin of
``m`` pixels. A sample's film position picks the tile (view cell) and the pixel;
its aperture point is uniform within the cell and its value is the radiance
(weight 1), so with a box filter

.. math:: L[q, p, y, x] = \frac{1}{|\text{pixel}|\,du^2}
          \int_\text{pixel} \int_{\text{cell}(q, p)} l(x, u)\, du\, dx .

The few tiles past the last open cell are returned as zeros. Registered by
:func:`focalstack.render.set_variant`; import it only after a variant is set.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from focalstack import checks
from focalstack.errors import FocalstackError
from focalstack.render.film import tile_grid
from focalstack.render.optics import (
    check_box_filter,
    check_property_names,
    conjugate_distance,
    film_position,
    finish_ray,
    lens_ray,
    opaque_floats,
    open_cell_centres,
    parameter,
    per_plane,
    read_count,
    read_number,
    read_pair,
    sample_ray_differential,
    unsupported,
)

PLUGIN = "lightfield"


class LightFieldSensor(mi.Sensor):
    r"""Light-field sensor.

    Parameters (Mitsuba properties; lengths in metres)
    --------------------------------------------------
    focal_length : float, required
        Focal length ``f`` of the thin lens.
    aperture_diameter : float, required
        Diameter ``D`` of the circular aperture (decides which cells are open).
    distance : float, required
        Image distance ``F_ref > f`` of the reference plane.
    pixel_pitch : float, required
        Pixel pitch ``dx`` on the reference plane.
    views : int or str, required
        Aperture grid ``n`` or ``"n_v, n_u"``.
    du : float, default ``D / max(n_v, n_u)``
        Aperture-cell pitch.
    margin : int, default 0
        Extra pixels rendered on every side of each view.
    to_world : transform, default identity
        Camera frame to world (lens at the origin looking along +z, +y up).
    film : film, required size ``columns * (n_x + 2 margin)`` by ``rows * (n_y + 2 margin)``
        With ``(rows, columns) = tile_grid(n_open)`` and a ``box`` filter; the plugin
        derives ``n_x, n_y`` from it.
    sampler : sampler
        Any Mitsuba sampler; its seed comes from ``mi.render(..., seed=...)``.

    ``mi.traverse`` exposes ``distance`` and ``focal_length`` (differentiable).
    """

    def __init__(self, props: mi.Properties) -> None:
        super().__init__(props)
        check_property_names(PLUGIN, props, ("focal_length", "aperture_diameter", "distance", "pixel_pitch",
                                             "views", "du", "margin"))
        self.focal_length = read_number(PLUGIN, props, "focal_length")
        self.aperture_diameter = read_number(PLUGIN, props, "aperture_diameter")
        self.distance = read_number(PLUGIN, props, "distance")
        self.pixel_pitch = read_number(PLUGIN, props, "pixel_pitch")
        if "views" not in props:
            raise FocalstackError(f"{PLUGIN} sensor: parameter 'views' is required")
        self.views = read_pair(PLUGIN, props, "views")
        self.du = read_number(PLUGIN, props, "du", self.aperture_diameter / max(self.views))
        self.margin = read_count(PLUGIN, props, "margin", 0, minimum=0)
        self.cells = open_cell_centres(self.views, self.du, self.aperture_diameter)
        if not self.cells:
            raise FocalstackError(f"{PLUGIN} sensor: no cell of the {self.views[0]} x {self.views[1]} grid "
                                  f"with du = {self.du} m lies inside the aperture")
        self.tiles = tile_grid(len(self.cells))
        width, height = self.film().size()
        rows, columns = self.tiles
        if width % columns or height % rows or width // columns <= 2 * self.margin \
                or height // rows <= 2 * self.margin:
            raise FocalstackError(
                f"{PLUGIN} sensor: the film is {width} x {height} pixels, but {len(self.cells)} open views "
                f"tile as {columns} x {rows} views of (n_x + {2 * self.margin}) x (n_y + {2 * self.margin}) pixels")
        check_box_filter(PLUGIN, self.film())
        self.tile_size = (width // columns, height // rows)  # (n_x + 2m, n_y + 2m)
        self.m_needs_sample_3 = True
        self._cell_u = opaque_floats([u for u, _ in self.cells])
        self._cell_v = opaque_floats([v for _, v in self.cells])
        # Differentiable parameters (double precision, see optics.parameter).
        self._focal_length = parameter([self.focal_length])
        self._distance = parameter([self.distance])
        self.parameters_changed()

    def traverse(self, callback: mi.TraversalCallback) -> None:
        """Expose ``distance`` ``F_ref`` and ``focal_length`` ``f`` [m] to ``mi.traverse`` (differentiable).

        The aperture diameter only decides which cells are open, and so the film's
        tiling: it is fixed at construction.
        """
        super().traverse(callback)
        callback.put("distance", self._distance, mi.ParamFlags.Differentiable)
        callback.put("focal_length", self._focal_length, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys: list[str] | None = None) -> None:
        """Check ``f < F_ref``; derive the kernel's ``z = f F_ref / (F_ref - f)`` and pitch ``dx z / F_ref`` at ``z``."""
        for name, array in (("distance", self._distance), ("focal_length", self._focal_length)):
            if dr.width(array) != 1:
                raise FocalstackError(f"{PLUGIN} sensor: {name} must hold one value, got {dr.width(array)}")
            dr.make_opaque(array)
        self.focal_length = checks.number(f"{PLUGIN} sensor: focal_length", float(self._focal_length[0]), low=0.0)
        self.distance = checks.number(f"{PLUGIN} sensor: distance", float(self._distance[0]), low=0.0)
        if self.distance <= self.focal_length:
            raise FocalstackError(f"{PLUGIN} sensor: distance {self.distance} m must exceed focal_length "
                                  f"{self.focal_length} m (no real image forms inside it)")
        object_distance = conjugate_distance(self._focal_length, self._distance)
        self._object_pitch = per_plane(self.pixel_pitch * object_distance / self._distance)[0]
        self._object_distance = per_plane(object_distance)[0]
        super().parameters_changed(keys or [])

    def sample_ray(self, time: mi.Float, sample1: mi.Float, sample2: mi.Point2f, sample3: mi.Point2f,
                   active: mi.Bool = True) -> tuple[mi.Ray3f, mi.Spectrum]:
        rows, columns = self.tiles
        tile_x, tile_y = self.tile_size
        px, py = film_position(self.film(), sample2)
        column = dr.minimum(mi.UInt32(px * (1.0 / tile_x)), columns - 1)
        row = dr.minimum(mi.UInt32(py * (1.0 / tile_y)), rows - 1)
        tile = row * columns + column
        active = active & (tile < len(self.cells))  # spare tiles past the last open view
        cell = dr.minimum(tile, len(self.cells) - 1)
        # Stored pixel coordinates relative to the view centre, in pixels; Q = (-x z/F, -y z/F, z).
        x = dr.clip(px - mi.Float(column * tile_x), 0.0, tile_x) - 0.5 * tile_x
        y = dr.clip(py - mi.Float(row * tile_y), 0.0, tile_y) - 0.5 * tile_y
        u = dr.gather(mi.Float, self._cell_u, cell) + (sample3.x - 0.5) * self.du
        v = dr.gather(mi.Float, self._cell_v, cell) + (sample3.y - 0.5) * self.du
        origin, direction = lens_ray(-x * self._object_pitch, -y * self._object_pitch, self._object_distance, u, v)
        return finish_ray(self, time, sample1, origin, direction, mi.Float(1.0), active)

    def pinhole_rays(self, u: float = 0.0, v: float = 0.0) -> mi.Ray3f:
        """One ray per pixel of the field of view (the margin left out), row-major, from the stored
        aperture point ``(u, v)`` [m] (default the aperture centre) through each pixel's centre.

        The same geometry as :meth:`sample_ray` with the position sample at the pixel centre
        and the aperture sample at ``(u, v)``: the central view's pinhole ray of every
        pixel (``focalstack.render.pipeline.central_depth`` casts them for the depth truth).
        """
        tile_x, tile_y = self.tile_size
        n_x, n_y = tile_x - 2 * self.margin, tile_y - 2 * self.margin
        # Stored pixel centres relative to the view centre, in pixels: m - (n - 1)/2.
        y, x = np.meshgrid(np.arange(n_y) - (n_y - 1) / 2, np.arange(n_x) - (n_x - 1) / 2, indexing="ij")
        x, y = mi.Float(x.ravel().astype(np.float32)), mi.Float(y.ravel().astype(np.float32))
        origin, direction = lens_ray(-x * self._object_pitch, -y * self._object_pitch, self._object_distance,
                                     mi.Float(float(u)), mi.Float(float(v)))
        to_world = self.world_transform()
        return mi.Ray3f(to_world @ origin, dr.normalize(to_world @ direction))

    sample_ray_differential = sample_ray_differential  # optics: the ray of sample_ray, no differentials
    sample_direction = unsupported(PLUGIN, "sample_direction")
    pdf_direction = unsupported(PLUGIN, "pdf_direction")

    def to_string(self) -> str:
        rows, columns = self.tiles
        return (f"LightFieldSensor[\n  focal_length = {self.focal_length},\n"
                f"  aperture_diameter = {self.aperture_diameter},\n  distance = {self.distance},\n"
                f"  pixel_pitch = {self.pixel_pitch},\n  views = {list(self.views)}, du = {self.du},\n"
                f"  open_views = {len(self.cells)}, tiles = [{columns}, {rows}],\n"
                f"  view_size = {list(self.tile_size)}, margin = {self.margin},\n  film = {self.film()}\n]")
