r"""Thin-lens ray geometry and property parsing shared by the sensor plugins.

The focal-stack and light-field sensors trace a ray from an aperture point to the
conjugate of a detector point (``DESIGN.md`` sections 1 and 2). A stored pixel
``(x, y)`` on a plane at image distance ``F`` is the physical point ``P = (x, y, -F)`` (the physical image
is inverted; this mapping makes stored images upright), and a stored aperture
point ``(u, v)`` is the physical lens point ``A = (-u, -v, 0)``. The thin lens
images ``P`` onto the object-space point

.. math:: Q = \left(-x\,\frac{z}{F},\; -y\,\frac{z}{F},\; z\right), \qquad
          z = \frac{1}{1/f - 1/F} = \frac{f F}{F - f},

so the ray leaving the lens at ``A`` travels along ``Q - A`` (radiance is
conserved through the lens, so the radiance found along that ray is the
in-camera radiance ``l(x, u)`` arriving at ``P`` from ``A``).

Import this module only after a Mitsuba variant is set (``render.set_variant``).
"""

from __future__ import annotations

import math
from typing import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from focalstack import checks
from focalstack.camera import grid_centres, open_aperture_cells
from focalstack.errors import FocalstackError

#: Keys the Mitsuba ``Sensor`` base class reads itself.
BASE_PROPERTIES = ("to_world", "shutter_open", "shutter_close", "srf", "id")


def check_property_names(plugin: str, props: mi.Properties, allowed: Sequence[str]) -> None:
    """Refuse scalar properties the plugin does not know (nested objects are the base class's)."""
    known = set(allowed) | set(BASE_PROPERTIES)
    for key in props.keys():
        if key not in known and not isinstance(props[key], mi.Object):
            raise FocalstackError(f"{plugin} sensor: unknown parameter {key!r} "
                                  f"(known: {', '.join(sorted(allowed))})")


def read_number(plugin: str, props: mi.Properties, name: str, default: float | None = None, *,
                positive: bool = True) -> float:
    """A finite float property (``default=None`` makes it required)."""
    if name not in props:
        if default is None:
            raise FocalstackError(f"{plugin} sensor: parameter {name!r} is required")
        return float(default)
    return checks.number(f"{plugin} sensor: {name}", props[name], low=0.0 if positive else None)


def read_count(plugin: str, props: mi.Properties, name: str, default: int, *, minimum: int = 1) -> int:
    """An integer property of at least ``minimum``."""
    return checks.integer(f"{plugin} sensor: {name}", props.get(name, default), minimum=minimum)


def read_choice(plugin: str, props: mi.Properties, name: str, choices: Sequence[str]) -> str:
    """A string property from ``choices`` (the first is the default)."""
    value = props.get(name, choices[0])
    if value not in choices:
        raise FocalstackError(f"{plugin} sensor: {name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def read_list(plugin: str, props: mi.Properties, name: str, *, required: bool = True) -> list[float] | None:
    """A comma-separated list of finite numbers (Mitsuba's convention for spectra)."""
    if name not in props:
        if required:
            raise FocalstackError(f"{plugin} sensor: parameter {name!r} is required")
        return None
    text = props[name]
    try:
        values = [float(item) for item in str(text).split(",")]
    except ValueError:
        raise FocalstackError(f"{plugin} sensor: {name} must be a comma-separated list of numbers, "
                              f"got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise FocalstackError(f"{plugin} sensor: {name} holds a non-finite value: {text!r}")
    return values


def read_pair(plugin: str, props: mi.Properties, name: str) -> tuple[int, int]:
    """``(rows, columns)`` from an integer (square) or a string ``"rows, columns"``."""
    value = props.get(name, 1)
    if isinstance(value, str):
        try:
            pair = [int(item) for item in value.split(",")]
        except ValueError:
            pair = []
    else:
        pair = [value, value] if checks.is_integer(value) else []
    if len(pair) != 2 or min(pair) < 1:
        raise FocalstackError(f"{plugin} sensor: {name} must be a positive integer or 'rows, columns', "
                              f"got {value!r}")
    return pair[0], pair[1]


def open_cell_centres(views: tuple[int, int], du: float, aperture_diameter: float) -> list[tuple[float, float]]:
    """Stored centres ``(u_p, v_q)`` [m] of the open aperture cells, row-major in ``(q, p)``.

    The cells and their centres are those of :class:`focalstack.camera.Camera`
    (:func:`focalstack.camera.open_aperture_cells`).
    """
    u, v = grid_centres(views[1], du), grid_centres(views[0], du)
    return [(float(u[p]), float(v[q])) for q, p in np.argwhere(open_aperture_cells(views, du, aperture_diameter))]


def film_position(film: mi.Film, sample: mi.Point2f) -> tuple[mi.Float, mi.Float]:
    """Continuous ``(column, row)`` on the whole film of a position sample, which spans the crop window."""
    size, offset = film.crop_size(), film.crop_offset()
    return sample.x * size[0] + offset[0], sample.y * size[1] + offset[1]


def opaque_floats(values: Sequence[float]) -> mi.Float:
    """An evaluated Dr.Jit array: kernels gather from it instead of baking literals in."""
    array = mi.Float(list(values))
    dr.make_opaque(array)
    return array


def opaque_scalars(values: Sequence[float]) -> list[mi.Float]:
    """One opaque scalar per value: kernel parameters, so a new camera reuses the compiled kernel."""
    return [dr.opaque(mi.Float, float(v)) for v in values]


def lookup(values: Sequence[mi.Float], index: mi.UInt32) -> mi.Float:
    """``values[index]`` for a few scalars, as a chain of selects (cheaper than a gather for ~16 or fewer)."""
    out = values[0]
    for i in range(1, len(values)):
        out = dr.select(index == i, values[i], out)
    return out


def check_box_filter(plugin: str, film: mi.Film) -> None:
    """Refuse a film whose reconstruction filter is not ``box``: only then is a pixel the mean of its samples."""
    name = film.rfilter().class_name()
    if name != "BoxFilter":
        raise FocalstackError(f"{plugin} sensor: the film needs rfilter type 'box' so that a pixel is the "
                              f"mean over the pixel, got {name}")


def conjugate_distance(focal_length, image_distance):
    r"""Thin-lens conjugate :math:`z = 1 / (1/f - 1/F) = f F / (F - f)` [m] of image distance ``F > f``.

    :func:`focalstack.placement.object_distance` for Dr.Jit arrays (and floats):
    plain arithmetic, so automatic differentiation flows through ``f`` and ``F``. The
    form ``f F / (F - f)`` rounds once less than ``1 / (1/f - 1/F)``.
    """
    return focal_length * image_distance / (image_distance - focal_length)


def parameter(values: Sequence[float]) -> mi.Float64:
    """A differentiable sensor parameter: an evaluated double-precision array [SI units].

    Double precision because the thin-lens conjugate ``f F / (F - f)`` cancels in
    ``F - f``: rounded to single precision, a plane 1.5 mm behind ``f = 50 mm`` would
    shift its focus by up to about 1e-6 of the object distance (half a float32 step
    of ``F`` over ``F - f``). The kernel reads single-precision values derived from it.
    """
    array = mi.Float64(list(values))
    dr.make_opaque(array)
    return array


def per_plane(values: mi.Float64) -> list[mi.Float]:
    """``values[i]`` (one per plane or detector) as evaluated single-precision scalars for :func:`lookup`.

    Gathers and casts keep the AD graph, so gradients flow from the parameters.
    """
    single = mi.Float(values)
    scalars = [dr.gather(mi.Float, single, mi.UInt32(i)) for i in range(dr.width(single))]
    dr.make_opaque(*scalars)
    return scalars


def unsupported(plugin: str, method: str):
    """A ``Sensor`` method that refuses: the sensors only trace rays from the camera.

    ``sample_direction`` and ``pdf_direction`` connect a scene point to the sensor,
    which particle tracers (``ptracer``) and bidirectional methods need; the stack's
    planes have no such connection (a point images onto every plane at once).
    """
    def refuse(self, *args, **kwargs):
        raise FocalstackError(f"{plugin} sensor: {method} is not supported (the sensor only traces rays from "
                              f"the camera: use a camera-side integrator such as path or direct, not ptracer)")

    refuse.__name__ = method
    return refuse


def lens_ray(target_x: mi.Float, target_y: mi.Float, object_distance: mi.Float, u: mi.Float,
             v: mi.Float) -> tuple[mi.Point3f, mi.Vector3f]:
    r"""The object-space ray from stored aperture point ``(u, v)`` towards the conjugate point ``Q``.

    Parameters
    ----------
    target_x, target_y : mi.Float
        Lateral position of ``Q``, ``-x z / F`` and ``-y z / F`` for stored detector
        coordinates ``(x, y)`` [m] (the caller folds ``z / F`` into its pixel pitch).
    object_distance : mi.Float
        ``z = f F / (F - f)``, the object distance the plane is focused on [m].
    u, v : mi.Float
        Stored aperture coordinates [m].

    Returns
    -------
    origin : mi.Point3f
        Physical lens point ``A = (-u, -v, 0)`` in the camera frame.
    direction : mi.Vector3f
        ``Q - A``, not normalised (:func:`finish_ray` normalises once, in the world frame).
    """
    return mi.Point3f(-u, -v, 0.0), mi.Vector3f(target_x + u, target_y + v, object_distance)


def cos_theta(x: mi.Float, y: mi.Float, distance: mi.Float, u: mi.Float, v: mi.Float) -> mi.Float:
    """Cosine ``F / |A - P|`` of the in-camera ray from ``P = (x, y, -F)`` to ``A = (-u, -v, 0)`` and the axis."""
    return distance * dr.rsqrt(dr.square(u + x) + dr.square(v + y) + dr.square(distance))


def finish_ray(sensor: mi.Sensor, time: mi.Float, wavelength_sample: mi.Float, origin: mi.Point3f,
               direction: mi.Vector3f, weight: mi.Float, active: mi.Bool) -> tuple[mi.Ray3f, mi.Spectrum]:
    """Move a camera-frame ray to the world, sample wavelengths (spectral variants) and weight it."""
    wavelengths, wav_weight = sensor.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), wavelength_sample,
                                                        active)
    to_world = sensor.world_transform()
    ray = mi.Ray3f(to_world @ origin, dr.normalize(to_world @ direction), time, wavelengths)
    return ray, dr.select(active, wav_weight * weight, 0.0)


def sample_ray_differential(sensor: mi.Sensor, time: mi.Float, sample1: mi.Float, sample2: mi.Point2f,
                            sample3: mi.Point2f, active: mi.Bool = True) -> tuple[mi.RayDifferential3f, mi.Spectrum]:
    """``sensor.sample_ray`` as a ray differential without differentials (the sensors' shared method).

    The pixels are box-averaged by sampling, so the integrators need no footprint.
    """
    ray, weight = sensor.sample_ray(time, sample1, sample2, sample3, active)
    return mi.RayDifferential3f(ray), weight
