"""The validation harness: the analytic model against tiny ray-traced renders of ``disks``.

One module-scoped fixture renders ``disks`` at 48 x 48 px with 3, 5 and 9 views
(light field 32 spp per view, stacks 128 spp, two seeds each, disc and open-cell
apertures); every test reads those renders. A few seconds on 2 cores.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import VARIANT
from recon.cli import main
from recon.errors import FocalstackError
from render import validate

VIEWS = (3, 5, 9)
#: Largest accepted ratio of the error to its Monte Carlo noise floor at the finest angular setting.
NOISE_FACTOR = 2.0


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def cases(mi):
    return {v: validate.render_case("disks", [f"render.variant=\"{VARIANT}\""], resolution=48, views=v, spp=32,
                                    stack_spp=128, seeds=(0, 1), variants=("disc", "cells")) for v in VIEWS}


@pytest.fixture(scope="module")
def mi():
    """The variant is set once for the module (the package conftest's fixture is per test)."""
    import render

    render.set_variant(VARIANT)
    import mitsuba

    return mitsuba


def test_finest_views_are_within_a_factor_of_the_noise_floor(cases):
    """With 9 views the remaining error is at most NOISE_FACTOR times the noise; with 3 views it is not."""
    fine, coarse = cases[VIEWS[-1]].compare("disc"), cases[VIEWS[0]].compare("disc")
    assert rms(fine.error) <= NOISE_FACTOR * rms(fine.noise)
    assert rms(coarse.error) > 1.5 * NOISE_FACTOR * rms(coarse.noise)  # the check can tell a model error


def test_error_decreases_as_views_are_added(cases):
    errors = [rms(cases[v].compare("disc").error) for v in VIEWS]
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    # The reference plane (no shear) is explained exactly at every angular resolution: noise only.
    for v in VIEWS:
        ref = cases[v].compare("cells")
        assert ref.error[-1] <= 1.5 * ref.noise[-1]


def test_disc_and_open_cell_apertures_converge(cases):
    """The cells stack approaches the disc stack as views are added, down to the noise."""
    diffs = {v: cases[v].compare_stacks("cells", "disc") for v in VIEWS}
    coarse, fine = diffs[VIEWS[0]], diffs[VIEWS[-1]]
    assert rms(coarse.model) > 1.5 * rms(fine.model)
    assert rms(fine.error) <= 1.5 * rms(fine.noise)


def test_physical_planes_need_the_resampling(cases):
    """Compared without to_reference_grid, the magnified planes are far off; the reference plane is unchanged."""
    case = cases[VIEWS[-1]]
    resampled, raw = case.compare("disc"), case.compare("disc", resample=False)
    assert np.all(raw.error[:-1] > 4 * resampled.error[:-1])
    assert raw.error[-1] == pytest.approx(resampled.error[-1], rel=1e-9)


def test_plane_errors_recovers_a_known_bias_through_the_noise():
    """Two noisy copies of truth + bias: the debiased error is the bias, the noise floor the noise."""
    rng = np.random.default_rng(3)
    truth = rng.uniform(1, 2, (2, 64, 64))
    bias = 0.05 * truth
    measured = [truth + rng.normal(0, 0.1, truth.shape) for _ in range(2)]
    predicted = [truth + bias] * 2
    e = validate.plane_errors(predicted, measured)
    expected_noise = 0.1 / np.sqrt(2) * 64 / np.linalg.norm(truth, axis=(1, 2))
    assert e.model == pytest.approx(0.05, rel=0.1)
    assert e.noise == pytest.approx(expected_noise, rel=0.05)
    with pytest.raises(FocalstackError, match="at least 2"):
        validate.plane_errors(predicted[:1], measured[:1])


def test_explained_region_and_shear_per_cell(cases):
    cam = cases[5].camera
    assert validate.shear_per_cell(cam) == pytest.approx(np.abs(cam.shears).max() * cam.du / cam.pixel_pitch)
    full = validate.explained_region(cam, 100)
    assert full.all()
    inner = validate.explained_region(cam, 0)
    edge = validate.required_margin(cam)
    assert inner.sum() == (48 - 2 * edge) ** 2
    with pytest.raises(FocalstackError, match="explains no pixel"):
        validate.explained_region(cam.with_grid(resolution=(edge, edge)), 0)


def test_cli_refuses_bad_input_in_one_line(tmp_path, capsys):
    assert main(["validate", "no-such-scene", "--out", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scene" in err[0]
    assert main(["validate", "disks", "--views", "3,x", "--out", str(tmp_path / "v")]) == 2
    assert not (tmp_path / "v" / "report.md").exists()
