"""The placement rules' defining properties (DESIGN.md section 4)."""

import math

import numpy as np
import pytest

from focalstack.errors import FocalstackError
from focalstack.placement import (
    fourier_slice_distances,
    image_distance,
    object_distance,
    place_planes,
    uniform_distances,
)

CASES = [(0.05, 0.3, 3.0, 5), (0.05, 0.3, 3.0, 1), (0.05, 1.97, 2.56, 5), (0.1, 0.5, np.inf, 7),
         (0.025, 0.1, 10.0, 10)]


@pytest.mark.parametrize("f, near, far, n", CASES)
def test_fourier_rule_equal_angles_centred_in_bins(f, near, far, n):
    p = place_planes(f, near, far, n, rule="fourier")
    # Angles measured from the placed distances alone, by the slice geometry (DESIGN.md 4): the line of
    # plane F in the (w_x, w_u) plane has direction (F / F_ref, 1 - F / F_ref).
    f_ref = p.distances[-1]

    def angle(distance):
        return math.atan2(distance / f_ref, 1 - distance / f_ref)

    # The working range's ends, imaged by the thin lens 1/z + 1/F = 1/f.
    t_far = angle(f if math.isinf(far) else 1 / (1 / f - 1 / far))
    t_near = angle(1 / (1 / f - 1 / near))
    assert p.sector == pytest.approx((t_far, t_near), abs=1e-12)
    measured = np.array([angle(d) for d in p.distances])
    np.testing.assert_allclose(p.angles, measured, atol=1e-12)
    step = (t_near - t_far) / n  # n equal bins across the sector, one line at the centre of each
    np.testing.assert_allclose(np.diff(measured), step, atol=1e-10)
    assert measured[0] - t_far == pytest.approx(step / 2, abs=1e-10)
    assert t_near - measured[-1] == pytest.approx(step / 2, abs=1e-10)
    assert measured[-1] == pytest.approx(math.pi / 2, abs=1e-12)


@pytest.mark.parametrize("rule", ["fourier", "uniform"])
@pytest.mark.parametrize("f, near, far, n", CASES)
def test_planes_inside_working_range_and_monotonic(f, near, far, n, rule):
    p = place_planes(f, near, far, n, rule=rule)
    f_near, f_far = image_distance(f, near), image_distance(f, far)
    assert np.all(p.distances > f_far) and np.all(p.distances < f_near)
    assert np.all(np.diff(p.distances) > 0)
    assert np.all(np.diff(p.focus_distances) < 0)  # farther planes focus nearer
    assert np.all((p.focus_distances > near) & (p.focus_distances < far))
    np.testing.assert_allclose(image_distance(f, p.focus_distances), p.distances, rtol=1e-12)


def test_uniform_rule_equal_steps():
    d = uniform_distances(0.05, 0.3, 3.0, 4)
    steps = np.diff(d)
    np.testing.assert_allclose(steps, steps[0], rtol=1e-12)
    f_near, f_far = image_distance(0.05, 0.3), image_distance(0.05, 3.0)
    assert d[0] - f_far == pytest.approx(steps[0] / 2)
    assert f_near - d[-1] == pytest.approx(steps[0] / 2)


def test_fourier_rule_differs_from_uniform():
    # equal angles are not equal distances: the rule must do something of its own
    assert not np.allclose(fourier_slice_distances(0.05, 0.3, 3.0, 5), uniform_distances(0.05, 0.3, 3.0, 5),
                           rtol=1e-4)


def test_thin_lens_conjugates_round_trip():
    z = np.array([0.3, 1.0, 5.0])
    np.testing.assert_allclose(object_distance(0.05, image_distance(0.05, z)), z, rtol=1e-12)
    assert float(image_distance(0.05, np.inf)) == pytest.approx(0.05)


@pytest.mark.parametrize("args, message", [
    ((0.05, 3.0, 0.3, 5), "smaller than far"),
    ((0.05, 0.3, 0.3, 5), "smaller than far"),
    ((0.05, 0.04, 3.0, 5), "focal length"),
    ((0.05, 0.05, 3.0, 5), "focal length"),
    ((0.05, 0.3, 3.0, 0), "positive integer"),
    ((0.05, 0.3, 3.0, 2.5), "positive integer"),
    ((-0.05, 0.3, 3.0, 3), "focal length"),
])
def test_impossible_inputs_refused(args, message):
    with pytest.raises(FocalstackError, match=message):
        place_planes(*args)


def test_unknown_rule_refused():
    with pytest.raises(FocalstackError, match="unknown placement rule"):
        place_planes(0.05, 0.3, 3.0, 5, rule="random")
