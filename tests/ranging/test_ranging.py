"""Ranging with two stacked transparent detectors: the analytic model, peaks, inversion, 3D, CLI."""

import json
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.ranging import inversion as RI
from focalstack.ranging import model as R
from focalstack.scenes import scene_path


@pytest.fixture(scope="module")
def scene():
    return tomllib.loads(scene_path("ranging").read_text())


@pytest.fixture(scope="module")
def setup(scene):
    return R.RangingSetup.from_scene(scene)


@pytest.fixture(scope="module")
def calibration(setup, scene):
    inv = scene["inversion"]
    return RI.calibrate(setup, scene["sweep"]["near"], scene["sweep"]["far"], samples=inv["samples"],
                       max_standard_error=inv["max_standard_error"], consistency=inv["consistency"])


def test_geometric_spot_matches_monte_carlo(setup):
    """Two discs (+ Gaussian) on a 4 x 4 array, off the axis, against sampled rays."""
    arrays = setup.with_pixels((4, 4))
    rng = np.random.default_rng(7)
    n, z, lateral = 400_000, 0.1995, (12e-6, -7e-6)

    def disc(radius):
        r, t = radius * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
        return r * np.cos(t), r * np.sin(t)

    for i in range(2):
        a, b = R.spot_radii(setup, i, z)
        (cx, cy), (dx, dy) = disc(a), disc(b)
        scale = setup.distances[i] / z
        x, y = lateral[0] * scale + cx + dx, -lateral[1] * scale + cy + dy
        edges = np.arange(5) * setup.pixel_pitches[i] - 2 * setup.pixel_pitches[i]
        sigma = setup.diffraction_sigmas[i]
        for diffraction, (xs, ys) in ((False, (x, y)),
                                      (True, (x + sigma * rng.standard_normal(n), y + sigma * rng.standard_normal(n)))):
            sampled = np.histogram2d(ys, xs, bins=[edges, edges])[0] / n
            model = R.collected_fraction(arrays, z, lateral=lateral, diffraction=diffraction)[i, 0]
            tolerance = 5 * np.sqrt(np.maximum(model * (1 - model), 1e-6) / n)
            assert np.all(np.abs(model - sampled) < tolerance)


def test_point_spread_symmetric_in_image_space_defocus(setup):
    point = replace(setup, source_diameter=0.0)
    for i, z_i in enumerate(setup.conjugates):
        eps = np.array([2e-3, 6e-3, 2e-2])  # defocus in 1/z [1/m]: blur radii ~5, 15, 50 um
        near, far = 1 / (1 / z_i + eps), 1 / (1 / z_i - eps)
        for diffraction in (False, True):
            f_near = R.collected_fraction(point, near, diffraction=diffraction)[i, :, 0, 0]
            f_far = R.collected_fraction(point, far, diffraction=diffraction)[i, :, 0, 0]
            np.testing.assert_allclose(f_near, f_far, rtol=1e-10)
            assert np.all(np.diff(f_near) < 0)  # and it falls with defocus


def test_peaks_at_thin_lens_conjugates(setup, scene):
    sweep = scene["sweep"]
    z = np.linspace(sweep["near"], sweep["far"], sweep["positions"])
    step = z[1] - z[0]
    for diffraction in (False, True):
        peaks = RI.find_peaks(z, R.detector_signals(setup, z, diffraction=diffraction)[..., 0, 0])
        # A parabola through the three highest samples of a peak whose curvature changes little
        # over one step finds it to a small fraction of the step; 1/z^2 power tilt moves it < 2 um.
        assert np.all(np.abs(peaks - setup.conjugates) < step / 20)


def test_fwhm_of_a_gaussian():
    z = np.linspace(-5, 5, 2001)
    assert RI.full_width_half_maximum(z, np.exp(-z**2 / 2)) == pytest.approx(2 * math.sqrt(2 * math.log(2)), rel=1e-5)


def test_peak_outside_sweep_is_refused(setup):
    z = np.linspace(0.1992, 0.1999, 20)
    with pytest.raises(FocalstackError, match="peaks at the end of the sweep"):
        RI.find_peaks(z, R.detector_signals(setup, z)[..., 0, 0])


def test_inversion_exact_without_noise(setup, calibration):
    lo, hi = calibration.usable_range
    z = np.linspace(lo, hi, 37)[1:-1] + 1.234e-6  # off the table's grid
    s = R.detector_signals(setup, z)[..., 0, 0]
    found = calibration.estimate(s[0], s[1])
    assert found.valid.all() and not any(found.reason)
    np.testing.assert_allclose(found.distance, z, atol=2e-9)
    # the normalised difference does not depend on the source power
    brighter = calibration.estimate(3 * s[0], 3 * s[1])
    np.testing.assert_allclose(calibration.invert(RI.normalised_difference(3 * s[0], 3 * s[1])), z, atol=2e-9)
    assert not brighter.valid.any()  # but the total no longer matches the calibrated source


def test_outside_usable_range_reported_not_misranged(setup, calibration, scene):
    lo, hi = calibration.usable_range
    z = np.concatenate([np.linspace(0.1961, lo - 2e-6, 60), np.linspace(hi + 2e-6, 0.2039, 60)])
    s = R.detector_signals(setup, z)[..., 0, 0]
    found = calibration.estimate(s[0], s[1])
    assert not found.valid.any()
    assert all("outside the usable range" in r for r in found.reason)
    noisy = setup.noise(11).apply(s)
    found = calibration.estimate(noisy[0], noisy[1])
    limit = scene["inversion"]["consistency"] * scene["inversion"]["max_standard_error"]
    assert np.all(np.abs(found.distance[found.valid] - z[found.valid]) < limit)
    assert found.valid.mean() < 0.05


def test_noisy_inversion_error_matches_prediction(setup, calibration):
    z = np.full(3000, 0.2003)
    noisy = setup.noise(5).apply(R.detector_signals(setup, z)[..., 0, 0])
    found = calibration.estimate(noisy[0], noisy[1])
    assert found.valid.mean() > 0.999
    predicted = np.interp(0.2003, calibration.distances, calibration.standard_error)
    assert np.std(found.distance[found.valid] - 0.2003) == pytest.approx(predicted, rel=0.1)


def test_extra_variance_widens_the_consistency_test(setup, calibration):
    """Readings with noise beyond the detector's (e.g. Monte Carlo) pass the total test once it is declared."""
    z = np.full(4000, 0.2003)
    s = R.detector_signals(setup, z)[..., 0, 0]
    extra = (0.08 * s) ** 2  # 8 % per reading: Monte Carlo noise of a defocused pixel at a few thousand spp
    noisy = setup.noise(3).apply(s) + np.sqrt(extra) * np.random.default_rng(4).standard_normal(s.shape)
    assert calibration.estimate(noisy[0], noisy[1]).valid.mean() < 0.7
    found = calibration.estimate(noisy[0], noisy[1], extra_variance=extra)
    assert found.valid.mean() > 0.999  # 5 sigma of the declared noise
    # ... and the estimate's error is the detector's and the extra noise's, propagated through d(z).
    slope = np.interp(0.2003, calibration.distances, np.gradient(calibration.difference, calibration.distances))
    variance = setup.noise().variance(s[:, :1]) + extra[:, :1]
    predicted = np.sqrt(RI.difference_variance(s[:, :1], variance))[0] / abs(slope)
    assert np.std(found.distance[found.valid] - 0.2003) == pytest.approx(predicted, rel=0.1)


def test_localise_3d(setup, scene):
    arrays = setup.with_pixels((4, 4))
    cal = RI.calibrate(arrays, scene["sweep"]["near"], scene["sweep"]["far"], samples=801,
                      max_standard_error=scene["inversion"]["max_standard_error"])
    truth = np.array([6e-6, -4e-6, 0.2002])
    images = R.detector_signals(arrays, truth[2], lateral=tuple(truth[:2]))[:, 0]
    found, reason = RI.localise(arrays, cal, images)
    assert reason == ""
    assert np.all(np.abs(found - truth) < [2e-6, 2e-6, 3e-6])
    outside, reason = RI.localise(arrays, cal, R.detector_signals(arrays, 0.2035)[:, 0])
    assert np.isnan(outside).all() and "outside the usable range" in reason


def test_bad_setups_are_refused(scene):
    broken = {**scene, "detectors": scene["detectors"][:1]}
    with pytest.raises(FocalstackError, match="exactly two"):
        R.RangingSetup.from_scene(broken)
    wrong = {**scene, "source": {**scene["source"], "colour": "red"}}
    with pytest.raises(FocalstackError, match="unknown key 'colour'"):
        R.RangingSetup.from_scene(wrong)


def test_cli_json_without_raytracing(capsys, tmp_path):
    plot, out = tmp_path / "r.png", tmp_path / "r.json"
    assert main(["range", "ranging", "--no-raytrace", "--positions", "41", "--json", "--plot", str(plot),
                 "--out", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("distances", "signals", "peaks", "predicted_peaks", "estimate_error", "rayleigh_range",
                "usable_range", "fwhm", "localisation_3d"):
        assert key in result
    assert len(result["signals"]) == 2 and len(result["signals"][0]) == 41
    lo, hi = result["usable_range"]
    for z, e in zip(result["distances"], result["estimate_error"]):
        assert (e is None) or (lo - 0.2e-3 <= z <= hi + 0.2e-3)
    assert result["misranged"] == 0
    assert result["raytraced_estimate_error"] is None and result["raytraced_bias"] is None
    assert plot.stat().st_size > 10_000
    assert "provenance" in json.loads(out.read_text())


def test_cli_bad_scene_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[lens]\nfocal_length = 0.1\n")
    assert main(["range", str(bad), "--no-raytrace"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.toml" in err
