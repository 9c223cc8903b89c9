r"""Detector placement: where to put ``N`` planes for a working range of depths.

Plane ``i`` at image distance ``F_i`` samples the ``(w_x, w_u)`` Fourier plane of
the light field on the reference plane ``F_N`` along a line through the origin at

.. math:: \theta_i = \operatorname{atan2}(\alpha_i, 1 - \alpha_i), \qquad \alpha_i = F_i / F_N

(``DESIGN.md`` section 4). Objects between ``z_near`` and ``z_far`` fill the sector
``[theta_far, theta_near]``. The Fourier-slice rule spreads the ``N`` lines evenly
over that sector, each centred in its bin, with the last one on ``theta = pi/2``;
the uniform rule spreads the planes evenly in image distance instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from focalstack.checks import choice, integer, number
from focalstack.errors import FocalstackError

RULES = ("fourier", "uniform")


def image_distance(focal_length: float, object_distance: float | np.ndarray) -> np.ndarray:
    """Thin-lens conjugate ``F = 1 / (1/f - 1/z)`` [m]; ``z = inf`` gives ``F = f``."""
    return 1.0 / (1.0 / focal_length - 1.0 / np.asarray(object_distance, dtype=float))


def object_distance(focal_length: float, image_distance: float | np.ndarray) -> np.ndarray:
    """Thin-lens conjugate ``z = 1 / (1/f - 1/F)`` [m]."""
    with np.errstate(divide="ignore"):
        return 1.0 / (1.0 / focal_length - 1.0 / np.asarray(image_distance, dtype=float))


def slice_angle(alpha: float | np.ndarray) -> np.ndarray:
    """Fourier-slice angle ``atan2(alpha, 1 - alpha)`` of a plane at ``alpha = F/F_ref`` [rad]."""
    alpha = np.asarray(alpha, dtype=float)
    return np.arctan2(alpha, 1.0 - alpha)


@dataclass(frozen=True)
class Placement:
    """Result of a placement rule.

    Attributes
    ----------
    rule : str
        ``"fourier"`` or ``"uniform"``.
    focal_length, near, far : float
        The design inputs [m].
    distances : ndarray
        Image distances ``F_i`` [m], ascending; the last is the reference plane.
    focus_distances : ndarray
        Object distances the planes focus on [m], descending.
    angles : ndarray
        Fourier-slice angles ``theta_i`` relative to the last plane [rad].
    sector : (float, float)
        ``(theta_far, theta_near)`` of the working range [rad].
    """

    rule: str
    focal_length: float
    near: float
    far: float
    distances: np.ndarray
    focus_distances: np.ndarray
    angles: np.ndarray
    sector: tuple[float, float]

    def to_dict(self) -> dict:
        return {
            "rule": self.rule,
            "focal_length": self.focal_length,
            "near": self.near,
            "far": self.far,
            "distances": self.distances.tolist(),
            "focus_distances": self.focus_distances.tolist(),
            "angles": self.angles.tolist(),
            "sector": list(self.sector),
        }


def _check(focal_length: float, near: float, far: float, n_planes: int) -> tuple[float, float, float, int]:
    n_planes = integer("the number of planes", n_planes, minimum=1)
    f, near, far = number("focal length [m]", focal_length, low=0), float(near), float(far)
    if not near > f:
        raise FocalstackError(
            f"near distance {near} m must lie beyond the focal length {f} m: closer objects form no real image")
    if not far > near:
        raise FocalstackError(f"near distance {near} m must be smaller than far distance {far} m")
    return f, near, far, n_planes


def fourier_slice_distances(focal_length: float, near: float, far: float, n_planes: int) -> np.ndarray:
    r"""Image distances of the Fourier-slice rule [m], ascending.

    Solves :math:`\theta_{far}(F_N) + (N - \tfrac12)\,\Delta\theta(F_N) = \pi/2` for
    the reference distance ``F_N`` (the left side falls monotonically from above
    ``pi/2`` at ``F_N = F_far`` to below it at ``F_N = F_near``), then
    :math:`F_i = F_N \tan\theta_i / (1 + \tan\theta_i)` with
    :math:`\theta_i = \theta_{far} + (i - \tfrac12)\Delta\theta`.
    """
    f, near, far, n = _check(focal_length, near, far, n_planes)
    f_near, f_far = image_distance(f, near), image_distance(f, far)

    def sector(f_ref: float) -> tuple[float, float]:
        return float(slice_angle(f_far / f_ref)), float(slice_angle(f_near / f_ref))

    def mismatch(f_ref: float) -> float:
        t_far, t_near = sector(f_ref)
        return t_far + (n - 0.5) / n * (t_near - t_far) - math.pi / 2

    f_ref = brentq(mismatch, f_far, f_near, xtol=1e-15, rtol=1e-14, maxiter=200)
    t_far, t_near = sector(f_ref)
    theta = t_far + (np.arange(1, n + 1) - 0.5) * (t_near - t_far) / n
    distances = np.empty(n)
    distances[:-1] = f_ref * np.tan(theta[:-1]) / (1.0 + np.tan(theta[:-1]))
    distances[-1] = f_ref  # theta_N = pi/2 exactly, where tan() is singular
    return distances


def uniform_distances(focal_length: float, near: float, far: float, n_planes: int) -> np.ndarray:
    """Image distances evenly spaced between ``F_far`` and ``F_near``, centred in their bins [m]."""
    f, near, far, n = _check(focal_length, near, far, n_planes)
    f_near, f_far = image_distance(f, near), image_distance(f, far)
    return f_far + (np.arange(1, n + 1) - 0.5) * (f_near - f_far) / n


#: Smallest gap between neighbouring planes [m]: a nanometre, far below any real stack's spacers,
#: where planes still differ in float64 at any focal length a lens has.
MIN_PLANE_GAP = 1e-9


def place_planes(focal_length: float, near: float, far: float, n_planes: int, *,
                 rule: str = "fourier") -> Placement:
    """Place ``n_planes`` detectors for objects between ``near`` and ``far`` [m].

    Parameters
    ----------
    focal_length : float
        Lens focal length [m].
    near, far : float
        Working range of object distances [m], ``focal_length < near < far``
        (``far`` may be ``inf``).
    n_planes : int
        Number of planes, at least 1.
    rule : {"fourier", "uniform"}, keyword-only
        Equal Fourier-slice angles (``DESIGN.md`` section 4) or equal image-distance steps.
    """
    designer = fourier_slice_distances if choice("placement rule", rule, RULES) == "fourier" else uniform_distances
    distances = designer(focal_length, near, far, n_planes)
    if n_planes > 1 and not float(np.diff(distances).min()) >= MIN_PLANE_GAP:
        raise FocalstackError(f"the {n_planes} planes for objects from {near:g} m to {far:g} m would lie within "
                              f"{float(np.ptp(distances)):.3g} m of each other behind the f = {focal_length:g} m lens, "
                              f"closer than {MIN_PLANE_GAP:g} m: bring the working range nearer or use fewer planes")
    f = float(focal_length)
    f_ref = distances[-1]
    sector = (float(slice_angle(image_distance(f, far) / f_ref)), float(slice_angle(image_distance(f, near) / f_ref)))
    return Placement(rule, f, float(near), float(far), distances, object_distance(f, distances),
                     slice_angle(distances / f_ref), sector)


def near_for_reference(focal_length: float, far: float, n_planes: int, reference_distance: float, *,
                       rule: str = "fourier") -> float:
    """Near end [m] of the working range ``[near, far]`` whose ``rule`` puts its last plane at ``reference_distance``.

    A light field whose reference plane is focused inside its working range (an
    imported HCI scene is focused mid-range) cannot take the rule's planes for the
    whole range: the last plane must be the reference plane. This is the range its
    planes can serve; the rule's last plane lies inside its own sector, so ``near``
    is somewhat nearer than the reference plane's focus distance.

    Raises
    ------
    FocalstackError
        When the reference plane is not focused nearer than ``far``.
    """
    designer = fourier_slice_distances if choice("placement rule", rule, RULES) == "fourier" else uniform_distances
    f = float(focal_length)
    f_far = float(image_distance(f, far))
    if not reference_distance > f_far:
        raise FocalstackError(f"the reference plane at {reference_distance * 1e3:.4f} mm is focused at or beyond "
                              f"the far end {far} m of the working range: no planes can lie in front of it")

    def mismatch(f_near: float) -> float:
        return float(designer(f, float(object_distance(f, f_near)), far, n_planes)[-1]) - reference_distance

    # The last plane lies inside the sector (F_N < F_near): search F_near beyond the reference plane.
    low, step = reference_distance, reference_distance - f_far
    high = reference_distance + step
    while mismatch(high) < 0:
        low, high, step = high, high + 2 * step, 2 * step
    return float(object_distance(f, brentq(mismatch, low, high, xtol=1e-15, rtol=1e-14, maxiter=200)))
