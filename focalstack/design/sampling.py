r"""Model no more than a scene needs, and say when a design cannot work.

Sampling (:func:`choose_sampling`)
    * Angular resolution: the light field of a scene whose depths span ``[z_near, z_far]``
      shifts by :math:`|b(z)|\,du/dx` pixels between neighbouring views, with
      :math:`b(z) = F_{ref}/F(z) - 1`. Keeping that at most ``max_shear_px`` (about one
      pixel, where the validation of the analytic model found its error to level off)
      over the scene's depths and the planes gives
      :math:`n_{views} = \lceil \max|b|\, D / (dx\, s_{max}) \rceil`, rounded up to an odd
      count so that a central view exists, and at least :data:`MIN_VIEWS`.
    * Samples per pixel: one Monte Carlo sample of plane ``i``'s pixel is the radiance of a
      random ray through the pixel and the aperture, so its variance is
      :math:`A_i(L^2) - (A_i L)^2` (the operator of :mod:`focalstack.recon.operators` applied to the
      squared light field, exact for the rect basis). The relative rms noise of a stack at
      ``spp`` samples is :math:`\sqrt{\sum \mathrm{Var} / (spp \sum J^2)}`, which fixes the
      spp for a noise target from a pilot light field. Without one, :func:`spp_for_noise`
      extrapolates the noise measured on two cheap pilot renders of the stack
      (:func:`focalstack.render.pipeline.pilot_noise`): :math:`spp = \lceil spp_p (\sigma_p/\sigma_t)^2 \rceil`.
    * Magnification: the synthetic-focal-length model without resampling misplaces the
      field edge of plane ``i`` by :math:`|M_i - 1|\, n/2` pixels (``M_i = F_ref/F_i``); below
      ``max_shift_px`` the magnification-free model suffices.

Checks (:func:`check_design`, :func:`check_noise_amplification`) return one-line messages
(and issue :class:`DesignWarning`) for designs and reconstructions that would otherwise
give a silent garbage result.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Any, Callable, Sequence

import numpy as np

from focalstack.camera import Camera, shear_of_distance
from focalstack.checks import integer, number
from focalstack.errors import FocalstackError
from focalstack.placement import image_distance
from focalstack.recon.operators import FocalStackOperator

#: Largest shift between neighbouring views [pixels] the chooser aims for.
MAX_SHEAR_PX = 1.0
#: Fewest views per side chosen: a central view and parallax on either side.
MIN_VIEWS = 3
#: Largest field-edge displacement [pixels] for which the magnification-free model is used as is.
MAX_SHIFT_PX = 0.5
#: Two planes closer than this in defocus blur [pixels] record the same image.
MIN_BLUR_SEPARATION_PX = 0.5
#: Relative noise in the reconstruction above which the regularisation is too weak.
MAX_NOISE_GAIN = 0.2
#: Most samples per pixel :func:`spp_for_noise` asks for.
MAX_AUTO_SPP = 1024


class DesignWarning(UserWarning):
    """A camera or reconstruction setting that makes the result unreliable."""


@dataclass(frozen=True)
class Sampling:
    """What :func:`choose_sampling` picked, and why.

    Attributes
    ----------
    views : int
        Views per side of the light field.
    max_shear_px : float
        Largest shift between neighbouring views at that count [pixels].
    spp : int or None
        Samples per pixel for the noise target (``None`` without a pilot light field).
    noise_per_sample : float or None
        Relative rms noise of the stack at one sample per pixel.
    magnification_free : bool
        Whether the planes may be used without resampling to the reference grid.
    edge_shift_px : float
        Largest field-edge displacement of a plane without resampling [pixels].
    depth_range : (float, float)
        Object distances [m] the choice covers.
    """

    views: int
    max_shear_px: float
    spp: int | None
    noise_per_sample: float | None
    magnification_free: bool
    edge_shift_px: float
    depth_range: tuple[float, float]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def scene_shears(camera: Camera, depth_range: Sequence[float] | None = None) -> np.ndarray:
    """Shears ``b`` of the planes and of the ends of the depth range (default: the working range)."""
    depths = depth_range if depth_range is not None else camera.working_range
    shears = [camera.shears]
    if depths is not None:
        near, far = (float(z) for z in depths)
        if not camera.focal_length < near <= far:
            raise FocalstackError(f"depth range must satisfy focal length < near <= far, got [{near}, {far}] m")
        ends = image_distance(camera.focal_length, np.array([near, far]))
        shears.append(shear_of_distance(camera.reference_distance, ends))
    return np.concatenate(shears)


def shear_per_view_px(camera: Camera, views: int | None = None, *,
                      depth_range: Sequence[float] | None = None) -> float:
    r"""Largest shift between neighbouring views [px], :math:`\max|b|\,du/dx`, with ``du = D/views``.

    ``views`` defaults to the camera's own cell pitch ``du``; ``depth_range`` as in :func:`scene_shears`.
    """
    du = camera.du if views is None else camera.aperture_diameter / int(views)
    return float(np.abs(scene_shears(camera, depth_range)).max()) * du / camera.pixel_pitch


def views_for_shear(camera: Camera, *, depth_range: Sequence[float] | None = None,
                    max_shear_px: float = MAX_SHEAR_PX, min_views: int = MIN_VIEWS) -> int:
    r"""Smallest odd ``n >= min_views`` with :math:`\max|b|\,(D/n)/dx \le` ``max_shear_px``."""
    number("max_shear_px", max_shear_px, low=0)
    blur = float(np.abs(scene_shears(camera, depth_range)).max()) * camera.aperture_diameter / camera.pixel_pitch
    n = max(int(min_views), math.ceil(blur / max_shear_px - 1e-9))
    return n if n % 2 else n + 1


def stack_noise_per_sample(camera: Camera, light_field: np.ndarray, *, margin: int) -> float:
    r"""Relative rms Monte Carlo noise of the focal stack at one sample per pixel.

    :math:`\sqrt{\sum_i \sum_m [A_i(L^2) - (A_i L)^2]_m / \sum_i \sum_m (A_i L)_m^2}` with the
    unweighted plane operators (the weights ``w_i`` scale signal and noise alike).
    """

    op = FocalStackOperator(camera, margin=margin, plane_distances=camera.plane_distances,
                            weights=np.ones(camera.n_planes))
    lf = np.asarray(light_field, dtype=np.float64)
    mean = op.forward(lf)
    variance = np.maximum(op.forward(lf**2) - mean**2, 0.0)
    power = float((mean**2).sum())
    if not power > 0:
        raise FocalstackError("the pilot light field is black: no noise target can be met")
    return math.sqrt(float(variance.sum()) / power)


#: Largest spp :func:`spp_for_noise` reports as needed (float64's exact integers end here).
MAX_NEEDED = 2**53


def spp_for_noise(pilot_noise: Sequence[float] | np.ndarray, pilot_spp: int, noise_target: float, *,
                  max_spp: int = MAX_AUTO_SPP) -> tuple[int, int]:
    r"""Samples per pixel that bring every plane's relative Monte Carlo noise to ``noise_target``.

    Monte Carlo noise falls as :math:`1/\sqrt{spp}`, so from the relative rms noise
    :math:`\sigma_i` of plane ``i`` measured at ``pilot_spp``,

    .. math:: spp = \lceil spp_p \, (\max_i \sigma_i / \sigma_t)^2 \rceil,

    clipped to ``[1, max_spp]``. Returns ``(spp, needed)``, ``needed`` before the cap
    (``needed > spp`` means the target is missed).
    """
    noise = np.asarray(pilot_noise, dtype=np.float64)
    number("noise_target", noise_target, low=0)
    pilot_spp, max_spp = integer("pilot_spp", pilot_spp, minimum=1), integer("max_spp", max_spp, minimum=1)
    if noise.size == 0 or not np.isfinite(noise).all() or (noise < 0).any():
        raise FocalstackError("the pilot noise must be finite and non-negative for every plane")
    ratio = float(noise.max()) / noise_target
    # A target so small that its spp is beyond any count is needed "without bound": past MAX_NEEDED
    # the float is not an integer anyone can render, and math.ceil of an overflow would raise.
    needed = pilot_spp * ratio**2 if ratio < 1e100 else math.inf
    needed = MAX_NEEDED if not needed < MAX_NEEDED else max(1, math.ceil(needed - 1e-9))
    return min(needed, max_spp), needed


def choose_sampling(camera: Camera, *, depth_range: Sequence[float] | None = None,
                    max_shear_px: float = MAX_SHEAR_PX, pilot: np.ndarray | None = None, pilot_margin: int = 0,
                    noise_target: float = 0.01, max_shift_px: float = MAX_SHIFT_PX) -> Sampling:
    """Angular resolution, samples per pixel and model form for a scene (module docstring).

    Parameters
    ----------
    camera : Camera
        Optics, planes and spatial grid (its ``views`` are ignored).
    depth_range : (float, float) or None, keyword-only
        Object distances [m] the scene occupies; default the camera's working range.
    max_shear_px : float, keyword-only
        Largest shift between neighbouring views [pixels].
    pilot : ndarray or None, keyword-only
        A light field ``L[v, u, y, x]`` of the scene on ``camera`` (e.g. a cheap low-spp
        render or an analytic one) for the spp estimate; ``None`` leaves ``spp`` unset.
    pilot_margin : int, keyword-only
        Margin of ``pilot`` [pixels].
    noise_target : float, keyword-only
        Relative rms Monte Carlo noise of the stack to reach (0.01 = 1 %).
    max_shift_px : float, keyword-only
        Field-edge displacement [pixels] below which the magnification-free model is used.
    """
    number("noise_target", noise_target, low=0)
    views = views_for_shear(camera, depth_range=depth_range, max_shear_px=max_shear_px)
    spp = per_sample = None
    if pilot is not None:
        per_sample = stack_noise_per_sample(camera, pilot, margin=pilot_margin)
        spp = max(1, math.ceil((per_sample / noise_target) ** 2))
    shift = float(np.abs(camera.magnifications - 1.0).max() * max(camera.resolution) / 2)
    depths = depth_range if depth_range is not None else (camera.working_range or
                                                          (float(camera.focus_distances.min()),
                                                           float(camera.focus_distances.max())))
    return Sampling(views, shear_per_view_px(camera, views, depth_range=depth_range), spp, per_sample,
                    shift <= max_shift_px, shift, tuple(float(z) for z in depths))


# ---------------------------------------------------------------------- checks
def check_design(camera: Camera, *, warn: bool = True) -> list[str]:
    """One-line messages for camera designs that cannot give a reliable light field.

    Checks: a single plane; two planes whose defocus blurs differ by less than
    :data:`MIN_BLUR_SEPARATION_PX`; planes focused outside the working range; an
    aperture so small that no plane's blur reaches one pixel, or a single open cell;
    more than ``MAX_SHEAR_PX`` (x2) shift between neighbouring views. With ``warn``
    each message is also issued as a :class:`DesignWarning`.
    """
    messages = []
    dx, D = camera.pixel_pitch, camera.aperture_diameter
    if camera.n_planes == 1:
        messages.append("a single plane records no depth: refocusing away from its focus only blurs its image")
    blur = camera.shears * D / dx  # signed defocus blur diameter of each plane on the reference grid [px]
    for i in range(camera.n_planes - 1):
        gap = abs(blur[i + 1] - blur[i])
        if gap < MIN_BLUR_SEPARATION_PX:
            messages.append(f"planes {i + 1} and {i + 2} ({camera.plane_distances[i] * 1e3:.4f} and "
                            f"{camera.plane_distances[i + 1] * 1e3:.4f} mm) differ by {gap:.3g} px of defocus blur "
                            f"(< {MIN_BLUR_SEPARATION_PX}): they record the same image")
    if camera.working_range is not None:
        near, far = camera.working_range
        for i, z in enumerate(camera.focus_distances):
            if not near * (1 - 1e-9) <= z <= far * (1 + 1e-9):
                messages.append(f"plane {i + 1} focuses at {z:.4g} m, outside the working range "
                                f"[{near:.4g}, {far:.4g}] m")
    largest = float(np.abs(blur).max())
    if camera.n_planes > 1 and largest < 1.0:
        messages.append(f"the largest defocus blur is {largest:.3g} px (< 1): with a {D * 1e3:.3g} mm aperture "
                        "the planes record nearly the same image and depth is unobservable")
    if camera.n_open == 1:
        messages.append("the aperture holds a single open cell: the light field has no angular information")
    shear = float(np.abs(camera.shears).max()) * camera.du / dx
    if shear > 2 * MAX_SHEAR_PX:
        messages.append(f"neighbouring views shift by up to {shear:.3g} px (> {2 * MAX_SHEAR_PX:g}): the angular "
                        f"sampling is too coarse for the model; use {views_for_shear(camera)} views per side")
    if warn:
        for m in messages:
            warnings.warn(m, DesignWarning, stacklevel=2)
    return messages


def check_noise_amplification(solve: Callable[[np.ndarray], np.ndarray], data: np.ndarray, variance: np.ndarray,
                              *, seed: int = 0, limit: float = MAX_NOISE_GAIN, warn: bool = True) -> tuple[float, str]:
    r"""Relative noise of a linear reconstruction, from one simulated noise draw.

    ``solve`` maps a stack to a light field linearly (a fixed Tikhonov weight or
    iteration count, no clipping). With :math:`n \sim \mathcal N(0, \mathrm{diag}(variance))`
    the ratio :math:`\|solve(n)\| / \|solve(data)\|` is the noise-to-signal ratio of the
    reconstruction; above ``limit`` the message says to regularise. Returns
    ``(ratio, message)`` (message empty when fine).
    """
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal(np.shape(data)) * np.sqrt(np.asarray(variance, dtype=np.float64))
    signal = float(np.linalg.norm(solve(np.asarray(data, dtype=np.float64))))
    if not signal > 0:
        raise FocalstackError("the reconstruction of the data is zero: nothing to compare the noise with")
    ratio = float(np.linalg.norm(solve(noise))) / signal
    message = ""
    if not ratio <= limit:
        message = (f"the reconstruction carries {ratio:.3g} times its norm in amplified detector noise "
                   f"(> {limit:g}): regularise (a Tikhonov weight chosen by the discrepancy principle, or fewer "
                   "iterations)")
        if warn:
            warnings.warn(message, DesignWarning, stacklevel=2)
    return ratio, message
