"""The plano-convex glass lens of the validation (render.lens): its design, checked by exact ray tracing.

NumPy only: a 2D meridional ray traced with Snell's law through the sphere and the flat back face.
"""

from __future__ import annotations

import numpy as np
import pytest

from focalstack.errors import FocalstackError
from focalstack.render.lens import PlanoConvexLens


def refract(d, n, eta):
    """Snell's law for unit direction ``d`` at a surface of unit normal ``n`` (facing ``d``), ``eta = n1/n2``."""
    cos_i = -np.dot(n, d)
    sin2_t = eta**2 * (1 - cos_i**2)
    return eta * d + (eta * cos_i - np.sqrt(1 - sin2_t)) * n


def axis_crossing(lens, height):
    """``z`` where a ray coming from the object side parallel to the axis at ``height`` crosses the axis."""
    r = lens.radius
    centre = lens.z_front - r
    p = np.array([height, centre + np.sqrt(r * r - height**2)])  # (x, z) on the front sphere
    d = refract(np.array([0.0, -1.0]), (p - [0.0, centre]) / r, 1 / lens.ior)
    p = p + (lens.z_back - p[1]) / d[1] * d  # to the flat back face
    d = refract(d, np.array([0.0, 1.0]), lens.ior)
    return p[1] - p[0] / d[0] * d[1]


def test_paraxial_focus_lies_f_behind_the_aperture_plane():
    """H' on z = 0: a paraxial ray parallel to the axis focuses at z = -f; marginal rays focus short of it."""
    lens = PlanoConvexLens(0.05, 0.05 / 8)
    assert axis_crossing(lens, 1e-6 * lens.radius) == pytest.approx(-lens.focal_length, rel=1e-8)
    marginal = axis_crossing(lens, lens.aperture_diameter / 2)
    assert -lens.focal_length < marginal < 0  # spherical aberration: the rim focuses closer to the lens


def test_refuses_a_stop_wider_than_the_glass():
    with pytest.raises(FocalstackError, match="does not fit"):
        PlanoConvexLens(0.05, 0.05)  # f/1 is faster than f/1.21
    with pytest.raises(FocalstackError, match="lens.ior must be > 1"):
        PlanoConvexLens(0.05, 0.005, ior=1.0)
