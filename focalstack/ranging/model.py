r"""Depth ranging with two stacked transparent detectors: the analytic model of their signals.

A thin lens (focal length ``f``, aperture radius ``R = D/2``) images a small
Lambertian disc source (radius ``r_s``, wavelength ``lambda``) on the axis at
object distance ``z`` onto detectors at image distances ``F_1 < F_2``
(``DESIGN.md`` section 1, "depth-ranging variant"). Detector ``i`` is focused on
the thin-lens conjugate ``z_i = 1/(1/f - 1/F_i)``.

Geometric spot
    A source point at lateral position ``h`` sends a cone through the aperture that
    converges to its image at ``F_s = 1/(1/f - 1/z)`` and crosses plane ``F_i`` as a
    uniform disc centred on the chief ray, at ``-h F_i / z``, of radius

    .. math:: b_i(z) = R \left|1 - \frac{F_i}{F_s}\right| = R F_i \left|\frac1z - \frac1{z_i}\right| ,

    so the point-spread blur is symmetric in the image-space defocus ``1/z - 1/z_i``.
    The source disc adds its chief-ray image, a uniform disc of radius
    ``a_i(z) = r_s F_i / z``. The geometric spot is the convolution of the two discs;
    its radial density (probability per unit radius) is

    .. math:: p(r) = \frac{2 r\, A_\cap(r; a, b)}{\pi a^2 b^2},

    with ``A_cap`` the area of intersection of two discs of radii ``a`` and ``b``
    whose centres are ``r`` apart. This is exact for the ideal thin lens; only the
    ``O(NA^2)`` non-uniformity of the irradiance across the aperture is neglected.
Diffraction
    The in-focus Airy pattern of the converging cone (image-side numerical aperture
    ``NA' = R / sqrt(F_i^2 + R^2)``) is replaced by its best-fitting Gaussian,
    ``sigma_i = 0.21 lambda / NA'`` (Zhang, Zerubia and Olivo-Marin, Appl. Opt. 46,
    1819 (2007)), convolved with the geometric spot. Diffraction only matters near
    the detector's own focus, where ``F_s ~ F_i``, so ``sigma_i`` is evaluated there.
Pixel
    Detector ``i`` collects the spot over each of its square pixels (pitch ``p_i``):
    the collected fraction is :math:`\int_0^\infty p(r)\, q(r)\, dr`, with ``q(r)``
    the exact fraction of the circle of radius ``r`` about the spot centre that lies
    inside the pixel, and ``p`` the radial density of the spot (geometric, or
    blurred by the Gaussian with the Rice kernel).
Signal
    The lens collects :math:`\Phi(z) = P_s R^2/(z^2 + R^2)` of the source's power
    ``P_s`` (exact for a small Lambertian disc). Detector ``i`` absorbs ``a_i`` of
    what reaches it after the planes in front, ``w_i = a_i \prod_{j<i} \gamma_j``,
    and turns absorbed photons into electrons with quantum efficiency ``eta``:

    .. math:: S_i(z) = \eta \frac{e \lambda}{h c}\, w_i\, \Phi(z)\, \text{fraction}_i(z)
              \quad [\mathrm{A}].

Object distances are also given normalised to the object-side Rayleigh range
``z_R = lambda / (pi NA^2)``, ``NA = R / sqrt(z^2 + R^2)``, at the midpoint of the
two conjugates.

The inversion of the model (calibration, range estimates, localisation) is
:mod:`focalstack.ranging.inversion`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.special import i0e

from focalstack.camera import Plane
from focalstack.checks import check_keys, integer_pair, number
from focalstack.errors import FocalstackError
from focalstack.noise import NoiseModel
from focalstack.placement import object_distance

#: Physical constants (SI, exact since 2019).
ELEMENTARY_CHARGE = 1.602176634e-19
PLANCK = 6.62607015e-34
SPEED_OF_LIGHT = 299792458.0
#: Gaussian fit to the Airy pattern: sigma = AIRY_GAUSS * lambda / NA (paraxial).
AIRY_GAUSS = 0.21

_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)


# ---------------------------------------------------------------------- set-up
@dataclass(frozen=True)
class RangingSetup:
    """Lens, stacked transparent detectors, point source and detector noise.

    Parameters
    ----------
    focal_length : float
        Lens focal length ``f`` [m].
    aperture_diameter : float
        Lens aperture diameter ``D`` [m].
    detectors : tuple of Plane
        The detector planes, front to back (image distances strictly increasing);
        each absorbs ``absorption`` and passes ``transmission`` on.
    pixel_pitches : tuple of float
        Side of each detector's square pixels [m].
    pixels : (int, int), default (1, 1)
        Pixels ``(n_y, n_x)`` of every detector, centred on the axis.
    source_diameter : float
        Diameter ``2 r_s`` of the Lambertian disc source (the pinhole) [m].
    wavelength : float
        Source wavelength ``lambda`` [m].
    source_power : float
        Power the source radiates into its forward hemisphere [W].
    quantum_efficiency : float, default 1
        Electrons per absorbed photon ``eta``.
    integration_time : float
        Exposure of one reading [s].
    read_noise : float, default 0
        Read noise [electrons rms].
    """

    focal_length: float
    aperture_diameter: float
    detectors: tuple[Plane, ...]
    pixel_pitches: tuple[float, ...]
    source_diameter: float
    wavelength: float
    source_power: float
    integration_time: float
    quantum_efficiency: float = 1.0
    read_noise: float = 0.0
    pixels: tuple[int, int] = (1, 1)

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        for name in ("focal_length", "aperture_diameter", "wavelength", "source_power", "integration_time",
                     "quantum_efficiency"):
            set_(name, number(name, getattr(self, name), low=0))
        set_("source_diameter", number("source_diameter [m]", self.source_diameter, low=0, low_inclusive=True))
        set_("read_noise", number("read_noise [electrons]", self.read_noise, low=0, low_inclusive=True))
        detectors, pitches = tuple(self.detectors), tuple(self.pixel_pitches)
        if len(detectors) != 2 or len(pitches) != 2:
            raise FocalstackError(f"ranging needs exactly two detectors with a pixel pitch each, "
                                  f"got {len(detectors)} detectors and {len(pitches)} pitches")
        checked = []
        for i, plane in enumerate(detectors):
            d = number(f"detectors[{i}].distance", plane.distance, low=0)
            if not d > self.focal_length:
                raise FocalstackError(f"detectors[{i}].distance {d} m must exceed the focal length "
                                      f"{self.focal_length} m (no real image forms inside it)")
            a = number(f"detectors[{i}].absorption", plane.absorption, low=0, high=1)
            t = number(f"detectors[{i}].transmission", plane.transmission, low=0, high=1, low_inclusive=True)
            if t > 1 - a + 1e-12:
                raise FocalstackError(f"detectors[{i}]: absorption {a} plus transmission {t} exceeds 1 "
                                      "(the detector would create light)")
            checked.append(replace(plane, distance=d, absorption=a, transmission=t))
        detectors = tuple(checked)
        pitches = tuple(number(f"detectors[{i}].pixel_pitch", p, low=0) for i, p in enumerate(pitches))
        if not detectors[1].distance > detectors[0].distance:
            raise FocalstackError("detectors: the second detector must lie behind the first")
        if detectors[0].transmission <= 0:
            raise FocalstackError("detectors[0]: the front detector must transmit light to the second one")
        set_("detectors", detectors)
        set_("pixel_pitches", pitches)
        set_("pixels", integer_pair("pixels", self.pixels))

    # ------------------------------------------------------------------ derived optics
    @property
    def aperture_radius(self) -> float:
        return self.aperture_diameter / 2

    @property
    def distances(self) -> np.ndarray:
        """Image distances ``F_i`` of the detectors [m]."""
        return np.array([d.distance for d in self.detectors])

    @property
    def conjugates(self) -> np.ndarray:
        """Object distances ``z_i = 1/(1/f - 1/F_i)`` the detectors are focused on [m] (far first)."""
        return object_distance(self.focal_length, self.distances)

    @property
    def detection_weights(self) -> np.ndarray:
        r"""Absorbed fraction of the light leaving the lens, :math:`w_i = a_i \prod_{j<i}\gamma_j`."""
        a = np.array([d.absorption for d in self.detectors])
        t = np.array([d.transmission for d in self.detectors])
        return a * np.concatenate([[1.0], np.cumprod(t[:-1])])

    @property
    def responsivities(self) -> np.ndarray:
        r"""Photocurrent per watt leaving the lens, :math:`\eta\, e\lambda/(hc)\, w_i` [A/W]."""
        return (self.quantum_efficiency * ELEMENTARY_CHARGE * self.wavelength / (PLANCK * SPEED_OF_LIGHT)
                * self.detection_weights)

    @property
    def diffraction_sigmas(self) -> np.ndarray:
        """Standard deviation of the Gaussian fitted to each detector's in-focus Airy pattern [m]."""
        na = self.aperture_radius / np.hypot(self.distances, self.aperture_radius)
        return AIRY_GAUSS * self.wavelength / na

    def numerical_aperture(self, z: float | np.ndarray) -> np.ndarray:
        """Object-side numerical aperture ``R / sqrt(z^2 + R^2)`` at distance ``z`` [m]."""
        return self.aperture_radius / np.hypot(z, self.aperture_radius)

    def rayleigh_range(self, z: float | np.ndarray | None = None) -> np.ndarray:
        """Object-side Rayleigh range ``lambda / (pi NA^2)`` [m] (default: at the mid-conjugate)."""
        z = self.mid_conjugate if z is None else z
        return self.wavelength / (math.pi * self.numerical_aperture(z) ** 2)

    @property
    def mid_conjugate(self) -> float:
        return float(self.conjugates.mean())

    def normalise(self, z: float | np.ndarray) -> np.ndarray:
        """Object distance as ``(z - z_mid) / z_R``, ``z_mid`` the midpoint of the conjugates."""
        return (np.asarray(z, dtype=float) - self.mid_conjugate) / self.rayleigh_range()

    def collected_power(self, z: float | np.ndarray) -> np.ndarray:
        """Power ``P_s R^2 / (z^2 + R^2)`` of the Lambertian source that enters the lens [W]."""
        z = np.asarray(z, dtype=float)
        return self.source_power * self.aperture_radius**2 / (z**2 + self.aperture_radius**2)

    def noise(self, seed: int = 0) -> NoiseModel:
        """The detector noise model in signal units (amperes): ``t/e`` electrons per ampere."""
        return NoiseModel(self.integration_time / ELEMENTARY_CHARGE, self.read_noise, seed)

    def pixel_edges(self, detector: int) -> tuple[np.ndarray, np.ndarray]:
        """Stored pixel edges ``(y_edges, x_edges)`` of a detector [m], centred on the axis."""
        pitch = self.pixel_pitches[detector]
        rows, cols = self.pixels
        return pitch * (np.arange(rows + 1) - rows / 2), pitch * (np.arange(cols + 1) - cols / 2)

    def with_pixels(self, pixels: tuple[int, int]) -> "RangingSetup":
        return replace(self, pixels=pixels)

    # ------------------------------------------------------------------ (de)serialisation
    @classmethod
    def from_scene(cls, source: Mapping[str, Any]) -> "RangingSetup":
        """Build the set-up from the ``lens``, ``detectors``, ``source`` and ``noise`` tables of a scene."""
        lens = source.get("lens", {})
        check_keys("lens", lens, ("focal_length", "aperture_diameter"), ("focal_length", "aperture_diameter"))
        tables = source.get("detectors")
        if not isinstance(tables, list) or len(tables) != 2:
            raise FocalstackError("detectors must be a list of exactly two [[detectors]] tables")
        planes, pitches = [], []
        for i, table in enumerate(tables):
            check_keys(f"detectors[{i}]", table, ("distance", "pixel_pitch", "layers", "transmission"),
                       ("distance", "pixel_pitch"))
            planes.append(Plane.graphene(number(f"detectors[{i}].distance", table["distance"], low=0),
                                         table.get("layers", 1), table.get("transmission")))
            pitches.append(table["pixel_pitch"])
        src = source.get("source", {})
        check_keys("source", src, ("diameter", "wavelength", "power"), ("diameter", "wavelength", "power"))
        noise = source.get("noise", {})
        check_keys("noise", noise, ("quantum_efficiency", "integration_time", "read_noise"), ("integration_time",))
        return cls(lens["focal_length"], lens["aperture_diameter"], tuple(planes), tuple(pitches),
                   src["diameter"], src["wavelength"], src["power"], noise["integration_time"],
                   noise.get("quantum_efficiency", 1.0), noise.get("read_noise", 0.0))

    def to_dict(self) -> dict[str, Any]:
        return {
            "focal_length": self.focal_length, "aperture_diameter": self.aperture_diameter,
            "detectors": [d.to_dict() | {"pixel_pitch": p, "focus_distance": float(z), "weight": float(w)}
                          for d, p, z, w in zip(self.detectors, self.pixel_pitches, self.conjugates,
                                                self.detection_weights)],
            "pixels": list(self.pixels), "source_diameter": self.source_diameter, "wavelength": self.wavelength,
            "source_power": self.source_power, "quantum_efficiency": self.quantum_efficiency,
            "integration_time": self.integration_time, "read_noise": self.read_noise,
            "responsivities": self.responsivities.tolist(), "diffraction_sigmas": self.diffraction_sigmas.tolist(),
        }


# ---------------------------------------------------------------------- geometric spot
def spot_radii(setup: RangingSetup, detector: int, z: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Radii ``(a, b)`` [m] of the source image ``r_s F_i / z`` and the blur disc ``R F_i |1/z - 1/z_i|``."""
    z = np.asarray(z, dtype=float)
    f_i = setup.distances[detector]
    a = setup.source_diameter / 2 * f_i / z
    b = setup.aperture_radius * f_i * np.abs(1.0 / z - 1.0 / setup.conjugates[detector])
    return a, b


def _overlap_fraction(r: np.ndarray, small: np.ndarray, large: np.ndarray) -> np.ndarray:
    """Area of intersection of discs of radii ``small <= large`` at centre distance ``r``, over ``pi small^2``."""
    inner = r <= large - small
    outer = r >= large + small
    lens = ~(inner | outer)
    out = np.where(inner, 1.0, 0.0)
    if lens.any():
        d, s, l = (np.broadcast_to(v, r.shape)[lens] for v in (r, small, large))
        c_s = np.clip((d**2 + s**2 - l**2) / (2 * d * s), -1, 1)
        c_l = np.clip((d**2 + l**2 - s**2) / (2 * d * l), -1, 1)
        kite = np.sqrt(np.maximum((-d + s + l) * (d + s - l) * (d - s + l) * (d + s + l), 0.0))
        # Clipped: for small << large the formula cancels badly, on a range of width 2 small.
        out[lens] = np.clip((s**2 * np.arccos(c_s) + l**2 * np.arccos(c_l) - 0.5 * kite) / (math.pi * s**2), 0, 1)
    return out


def _radial_nodes(a: np.ndarray, b: np.ndarray, panels: int = 24) -> tuple[np.ndarray, np.ndarray]:
    r"""Gauss-Legendre nodes and weights of :math:`\int_0^{a+b} p(r)\,dr` for the two-disc spot.

    Returns ``r`` and ``w * p(r)`` of shape ``(len(a), 2 * panels * 8)``: two ranges
    split at the kink ``|a - b|`` of ``p``, each cut into ``panels`` panels so the
    kinks of the pixel response are resolved too.
    """
    small, large = np.minimum(a, b)[:, None], np.maximum(a, b)[:, None]
    edges = np.concatenate([np.linspace(0.0, 1.0, panels + 1)[None, :] * (large - small),
                            (large - small) + np.linspace(0.0, 1.0, panels + 1)[None, 1:] * 2 * small], axis=1)
    lo, hi = edges[:, :-1, None], edges[:, 1:, None]
    r = (0.5 * (hi - lo) * _GAUSS_NODES + 0.5 * (hi + lo)).reshape(len(a), -1)
    w = (0.5 * (hi - lo) * _GAUSS_WEIGHTS).reshape(len(a), -1)
    density = 2.0 * r * _overlap_fraction(r, small, large) / large**2
    return r, w * density


def _arc_fraction(r: np.ndarray, centre: np.ndarray, rect: Sequence[float]) -> np.ndarray:
    """Exact fraction of circles of radius ``r`` about ``centre`` that lies inside the pixel ``rect``.

    ``r`` has shape ``(n, k)``, ``centre`` ``(n, 2)`` (x, y) [m]; ``rect`` is
    ``(x1, x2, y1, y2)``. A circle crosses the pixel's edge lines at up to 8 angles;
    between consecutive crossings it is wholly inside or outside, decided at the
    arc midpoint.
    """
    x1, x2, y1, y2 = rect
    cx, cy = centre[:, 0, None, None], centre[:, 1, None, None]
    r = np.maximum(r[..., None], 1e-300)
    angles = []
    for offset, trig in ((x1 - cx, np.arccos), (x2 - cx, np.arccos), (y1 - cy, np.arcsin), (y2 - cy, np.arcsin)):
        c = offset / r
        base = trig(np.clip(c, -1, 1))
        valid = np.abs(c) <= 1
        for angle in ((base, -base) if trig is np.arccos else (base, math.pi - base)):
            angles.append(np.where(valid, np.mod(angle, 2 * math.pi), 0.0))
    ends = np.broadcast_arrays(*angles, np.zeros_like(r), np.full_like(r, 2 * math.pi))
    cuts = np.sort(np.concatenate(ends, axis=-1), axis=-1)
    mid = 0.5 * (cuts[..., 1:] + cuts[..., :-1])
    x, y = cx + r * np.cos(mid), cy + r * np.sin(mid)
    inside = (x >= x1) & (x <= x2) & (y >= y1) & (y <= y2)
    return (np.diff(cuts, axis=-1) * inside).sum(axis=-1) / (2 * math.pi)


def _diffraction_blur(r: np.ndarray, mass: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Blur a radial distribution by an isotropic 2D Gaussian of standard deviation ``sigma``.

    The point masses ``mass`` at radii ``r`` (shape ``(n, k)``) are shared between
    the two nearest points of a uniform grid of step ``sigma/4`` (mass conserving),
    then spread by the Rice kernel, the radial density of ``|s e + g|`` for a
    Gaussian ``g``:

    .. math:: K(
ho \mid s) = rac{
ho}{\sigma^2}
              e^{-(
ho - s)^2 / 2\sigma^2}\, I_0^{e}(
ho s / \sigma^2),

    with ``I0e`` the exponentially scaled Bessel function, each column normalised
    to unit mass. Returns the grid ``rho`` and the blurred masses ``(n, len(rho))``.
    """
    step = sigma / 4
    grid = step * np.arange(int(np.ceil((r.max() + 8 * sigma) / step)) + 1)
    pos = r / step
    low = np.floor(pos).astype(int)
    upper = pos - low
    flat = (np.arange(len(r))[:, None] * len(grid) + low).ravel()
    size = len(r) * len(grid)
    binned = (np.bincount(flat, (mass * (1 - upper)).ravel(), size)
              + np.bincount(flat + 1, (mass * upper).ravel(), size)).reshape(len(r), len(grid))
    rho, s = grid[:, None], grid[None, :]
    kernel = rho / sigma**2 * np.exp(-(rho - s) ** 2 / (2 * sigma**2)) * i0e(rho * s / sigma**2)
    kernel /= kernel.sum(axis=0, keepdims=True)
    return grid, binned @ kernel.T


def collected_fraction(setup: RangingSetup, distances: float | Sequence[float], *,
                       lateral: tuple[float, float] = (0.0, 0.0), diffraction: bool = True) -> np.ndarray:
    """Fraction of the power entering the lens that falls on each pixel of each detector.

    Parameters
    ----------
    setup : RangingSetup
    distances : float or array_like
        Object distances ``z`` of the source [m].
    lateral : (float, float), keyword-only
        Source position ``(x, y)`` across the axis [m], ``x`` right and ``y`` up as seen
        from behind the camera; its image is centred at stored ``(x F/z, -y F/z)`` (stored
        ``y`` grows downwards, ``DESIGN.md`` section 2).
    diffraction : bool, keyword-only
        Blur the geometric spot by the Gaussian diffraction spot; ``False`` gives the
        geometric spot alone (exact arcs on Gauss-Legendre radii).

    Returns
    -------
    ndarray
        ``[detector, distance, row, column]``; before the plane transmissions and absorptions.
    """
    z = np.atleast_1d(np.asarray(distances, dtype=float))
    if not np.all(np.isfinite(z)) or np.any(z <= setup.focal_length):
        raise FocalstackError(f"object distances must be finite and beyond the focal length {setup.focal_length} m")
    rows, cols = setup.pixels
    out = np.empty((2, len(z), rows, cols))
    for i in range(2):
        a, b = spot_radii(setup, i, z)
        r, mass = _radial_nodes(np.maximum(a, 1e-15), b)
        centre = np.stack([lateral[0] * setup.distances[i] / z, -lateral[1] * setup.distances[i] / z], axis=1)
        if diffraction:
            grid, mass = _diffraction_blur(r, mass, float(setup.diffraction_sigmas[i]))
            r = grid[None, :]
            if not np.any(lateral):  # on the axis every distance shares one centre and one grid
                centre = centre[:1]
        y_edges, x_edges = setup.pixel_edges(i)
        for m in range(rows):
            for n in range(cols):
                rect = (x_edges[n], x_edges[n + 1], y_edges[m], y_edges[m + 1])
                out[i, :, m, n] = (mass * _arc_fraction(r, centre, rect)).sum(axis=1)
    return out


def detector_signals(setup: RangingSetup, distances: float | Sequence[float], *,
                     lateral: tuple[float, float] = (0.0, 0.0), diffraction: bool = True) -> np.ndarray:
    """Noise-free photocurrent of every pixel, ``[detector, distance, row, column]`` [A].

    See :func:`collected_fraction` for the parameters; the signal is
    ``responsivity_i * collected_power(z) * fraction``.
    """
    z = np.atleast_1d(np.asarray(distances, dtype=float))
    fraction = collected_fraction(setup, z, lateral=lateral, diffraction=diffraction)
    return fraction * (setup.responsivities[:, None, None, None] * setup.collected_power(z)[None, :, None, None])
