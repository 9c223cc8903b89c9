r"""Mitsuba sensor ``ranging_pair``: a thin lens and two stacked transparent detector arrays.

Both detectors are measured in one ``mi.render`` call: the film holds them side
by side (width ``2 n_x``, height ``n_y``; detector 1, the front one, on the left),
and each sample, through its film position, lands on one pixel of one detector.
A sample picks a point ``P`` uniformly on that pixel (area ``A_p``) and a point
``A`` uniformly on the aperture disc (radius ``R``), and traces the ray that the
thin lens sends from ``A`` towards the conjugate ``Q`` of ``P`` (for a single pixel
on the axis the aperture orientation does not matter, so ``A`` is used as sampled).
The power the pixel absorbs is

.. math:: \Phi_i = w_i \int_{\text{pixel}} \int_{\text{lens}} L\,
          \frac{\cos^2\theta}{|A - P|^2}\, dA\, dP
        = w_i \,\mathbb E\!\left[L\; A_p\, \pi R^2 \frac{\cos^4\theta}{F_i^2}\right],

with ``cos(theta) = F_i / |A - P|`` (detector and lens planes are parallel) and the
detection weight ``w_i = a_i prod_{j<i} gamma_j`` (absorbed fraction behind the
planes in front). With a ``box`` reconstruction filter the film then holds the
absorbed power [W] of every pixel, radiance in W m^-2 sr^-1 and lengths in metres.

Import this module after a Mitsuba variant is set; :func:`focalstack.render.set_variant`
sets one and registers the plugin.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from focalstack import checks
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
    parameter,
    per_plane,
    read_number,
    sample_ray_differential,
    unsupported,
)

PLUGIN = "ranging_pair"


class RangingPairSensor(mi.Sensor):
    r"""Two stacked transparent detector arrays behind a thin lens.

    Parameters (Mitsuba properties; lengths in metres)
    --------------------------------------------------
    focal_length : float, required
        Focal length ``f`` of the thin lens.
    aperture_diameter : float, required
        Diameter ``D = 2R`` of the circular aperture.
    front_distance, back_distance : float, required
        Image distances ``F_1 < F_2`` of the two detectors, each beyond ``f``.
    front_pitch, back_pitch : float, required
        Side of the square pixels of each detector.
    front_weight, back_weight : float, default 1
        Detection weights ``w_i`` (absorbed fraction of the light leaving the lens;
        ``recon.ranging.RangingSetup.detection_weights``), non-negative.
    to_world : transform, default identity
        Camera frame to world (lens at the origin looking along +z, +y up).
    film : film, required width ``2 n_x``
        ``hdrfilm`` with a ``box`` filter, so a pixel is the mean of its samples.
    sampler : sampler
        Any Mitsuba sampler; its seed comes from ``mi.render(..., seed=...)``.

    ``mi.traverse`` exposes ``front_distance``, ``back_distance``, ``focal_length`` and
    ``aperture_diameter`` (differentiable).
    """

    def __init__(self, props: mi.Properties) -> None:
        super().__init__(props)
        names = ("focal_length", "aperture_diameter", "front_distance", "back_distance", "front_pitch",
                 "back_pitch", "front_weight", "back_weight")
        check_property_names(PLUGIN, props, names)
        self.focal_length = read_number(PLUGIN, props, "focal_length")
        self.aperture_diameter = read_number(PLUGIN, props, "aperture_diameter")
        self.distances = [read_number(PLUGIN, props, f"{side}_distance") for side in ("front", "back")]
        self.pitches = [read_number(PLUGIN, props, f"{side}_pitch") for side in ("front", "back")]
        self.weights = [read_number(PLUGIN, props, f"{side}_weight", 1.0, positive=False)
                        for side in ("front", "back")]
        if min(self.weights) < 0:
            raise FocalstackError(f"{PLUGIN} sensor: weights must be non-negative, got {self.weights}")
        width, height = self.film().size()
        if width % 2:
            raise FocalstackError(f"{PLUGIN} sensor: the film width {width} must be twice the detector width")
        check_box_filter(PLUGIN, self.film())
        self.detector_size = (width // 2, height)  # (n_x, n_y)
        self.m_needs_sample_3 = True
        # Differentiable parameters (double precision, see optics.parameter).
        self._focal_length = parameter([self.focal_length])
        self._aperture_diameter = parameter([self.aperture_diameter])
        self._distances = [parameter([d]) for d in self.distances]
        self.parameters_changed()

    def traverse(self, callback: mi.TraversalCallback) -> None:
        """Expose ``front_distance``, ``back_distance``, ``focal_length``, ``aperture_diameter`` [m], differentiable."""
        super().traverse(callback)
        for side, array in zip(("front", "back"), self._distances):
            callback.put(f"{side}_distance", array, mi.ParamFlags.Differentiable)
        callback.put("focal_length", self._focal_length, mi.ParamFlags.Differentiable)
        callback.put("aperture_diameter", self._aperture_diameter, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys: list[str] | None = None) -> None:
        r"""Check ``f < F_1 < F_2`` and derive the kernel's per-detector values.

        ``F_i``, the conjugate scale ``z_i / F_i = f / (F_i - f)``, the pitch and the
        weight scale ``w_i A_p \pi R^2 / F_i^2``, from the Dr.Jit parameters so that
        gradients flow into ``sample_ray``.
        """
        arrays = {"front_distance": self._distances[0], "back_distance": self._distances[1],
                  "focal_length": self._focal_length, "aperture_diameter": self._aperture_diameter}
        for name, array in arrays.items():
            if dr.width(array) != 1:
                raise FocalstackError(f"{PLUGIN} sensor: {name} must hold one value, got {dr.width(array)}")
            dr.make_opaque(array)
        front, back, self.focal_length, self.aperture_diameter = (
            checks.number(f"{PLUGIN} sensor: {name}", float(array[0]), low=0.0) for name, array in arrays.items())
        self.distances = [front, back]
        if min(self.distances) <= self.focal_length:
            raise FocalstackError(f"{PLUGIN} sensor: both distances must exceed focal_length {self.focal_length} m "
                                  f"(no real image forms inside it), got {self.distances}")
        if self.distances[1] <= self.distances[0]:
            raise FocalstackError(f"{PLUGIN} sensor: back_distance must exceed front_distance, got {self.distances}")
        # Per-detector values as evaluated scalars picked by detector index: one kernel serves
        # every geometry. The scale folds A_p pi R^2 / F^2 into the weight.
        radius = self._aperture_diameter / 2
        f = self._focal_length
        self._distance = [per_plane(d)[0] for d in self._distances]
        self._conjugate_scale = [per_plane(conjugate_distance(f, d) / d)[0] for d in self._distances]  # z_i / F_i
        self._pitch = per_plane(mi.Float64(self.pitches))
        self._radius = per_plane(radius)[0]
        self._scale = [per_plane(w * p * p * math.pi * dr.square(radius) / dr.square(d))[0]
                       for w, p, d in zip(self.weights, self.pitches, self._distances)]
        super().parameters_changed(keys or [])

    def sample_ray(self, time: mi.Float, sample1: mi.Float, sample2: mi.Point2f, sample3: mi.Point2f,
                   active: mi.Bool = True) -> tuple[mi.Ray3f, mi.Spectrum]:
        n_x, n_y = self.detector_size
        column, row = film_position(self.film(), sample2)  # on the whole film, across the crop window
        detector = dr.minimum(mi.UInt32(column * (1.0 / n_x)), 1)
        local = dr.clip(column - mi.Float(detector * n_x), 0.0, n_x)
        pitch = lookup(self._pitch, detector)
        x = (local - 0.5 * n_x) * pitch
        y = (row - 0.5 * n_y) * pitch
        distance = lookup(self._distance, detector)
        conjugate = lookup(self._conjugate_scale, detector)
        lens = mi.warp.square_to_uniform_disk_concentric(sample3) * self._radius
        # Stored P = (x, y) is the physical point (x, y, -F); its conjugate is Q = -(x, y) z/F at z.
        origin, direction = lens_ray(-x * conjugate, -y * conjugate, conjugate * distance, lens.x, lens.y)
        cosine = cos_theta(x, y, distance, lens.x, lens.y)
        weight = lookup(self._scale, detector) * dr.square(dr.square(cosine))
        return finish_ray(self, time, sample1, origin, direction, weight, active)

    sample_ray_differential = sample_ray_differential  # optics: the ray of sample_ray, no differentials
    sample_direction = unsupported(PLUGIN, "sample_direction")
    pdf_direction = unsupported(PLUGIN, "pdf_direction")

    def to_string(self) -> str:
        n_x, n_y = self.detector_size
        return (f"RangingPairSensor[\n  focal_length = {self.focal_length},\n"
                f"  aperture_diameter = {self.aperture_diameter},\n  distances = {self.distances},\n"
                f"  pitches = {self.pitches},\n  weights = {self.weights},\n"
                f"  detector_size = [{n_x}, {n_y}],\n  film = {self.film()}\n]")
