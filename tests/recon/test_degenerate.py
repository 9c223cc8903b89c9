"""Degenerate content: a constant scene reconstructs to a constant light field, a black one is refused in one line.

Oracles: a uniform scene of radiance c gives ``S_i = c w_i`` away from the field's edges (DESIGN.md section 1),
so every view of its light field is c there; a black stack has no noise, no weight and no light field to find.

``gd`` is left out of the constant test on purpose: it is the original study's method, reproduced with its
start (the back-projection ``A^T y``, scaled) and its 25 steps, which leave the back-projection's depth blur
(0.44 to 1.5 times the constant inside the field); every other solver starts from the reference views.
"""

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, write_stack
from focalstack.noise import declare_noise
from focalstack.recon.reconstruct import reconstruct
from focalstack.recon.registry import SOLVERS

CAMERA = Camera(0.05, 0.006, 20e-6, (32, 32),
                (Plane.graphene(0.0516), Plane.graphene(0.0533), Plane.graphene(0.0551), Plane.opaque(0.0589)),
                views=(5, 5), working_range=(0.3, 3.0))
RADIANCE = 0.7


def constant_stack(record: str) -> FocalStack:
    stack = FocalStack(np.ones((4, 32, 32)) * (RADIANCE * CAMERA.weights)[:, None, None], CAMERA, "matched")
    return declare_noise(stack, 0.0) if record == "noise-free" else stack


# tv (5-6 s each: its weight search) in the slow tier; the fast one has tv's constant scene in test_layer_tv.py.
@pytest.mark.parametrize("solver, record", [
    pytest.param(solver, record, marks=[pytest.mark.slow] if solver == "tv" else [])
    for solver in SOLVERS if solver != "gd" for record in ("noise-free", "no record")])
def test_a_constant_stack_gives_a_constant_light_field(solver, record):
    """Every open view, inside the field, within 2 % of the radiance (median within 0.5 %)."""
    lf = reconstruct(constant_stack(record), solver=solver)
    m = lf.margin
    inner = lf.data[lf.camera.open_cells][:, m + 4:-m - 4, m + 4:-m - 4]
    assert np.isfinite(lf.data).all()
    assert abs(np.median(inner) / RADIANCE - 1) < 0.005, (solver, np.median(inner))
    assert np.abs(inner / RADIANCE - 1).max() < 0.02, (solver, inner.min(), inner.max())


def test_a_black_stack_is_refused_in_one_line(tmp_path, capsys):
    stack = FocalStack(np.zeros((4, 32, 32)), CAMERA, "matched")
    with pytest.raises(FocalstackError, match="is the stack black"):
        reconstruct(stack)
    write_stack(tmp_path / "black.exr", stack)
    assert main(["recon", str(tmp_path / "black.exr"), "-o", str(tmp_path / "lf.exr")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "black" in err and not (tmp_path / "lf.exr").exists()


def test_an_exact_fit_leaves_the_noise_scale_where_it_was():
    """More layers than planes on noise-free data: the layers explain the stack exactly, no degree of freedom
    is left to measure the noise on, so MacKay's update has nothing to say (it once divided by ~0 and threw
    the noise to infinity on the 301 px disks with two planes). Oracle: data made exactly from the layers."""
    import warnings

    from focalstack.recon.priors import expectation_maximisation

    rng = np.random.default_rng(0)
    frequencies, planes, layers = 200, 2, 12
    b = rng.normal(size=(frequencies, planes, layers)) + 1j * rng.normal(size=(frequencies, planes, layers))
    yf = np.einsum("fik,fk->fi", b, rng.normal(size=(frequencies, layers)) + 1j * rng.normal(size=(frequencies, layers)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow, no division by zero
        weights, scale, evidence = expectation_maximisation(b, yf, np.ones(frequencies), np.full(planes, 1e-20),
                                                            np.ones(frequencies), 12, min_noise_scale=1e-6)
    assert scale == 1.0 and np.isfinite(weights).all() and np.isfinite(evidence).all()
    # Fewer layers than planes, with noise: the fit leaves N - K degrees of freedom per frequency, and the
    # scale goes to the noise the data hold, complex of variance 2 x 10^2 against the stated 1.
    planes, layers = 8, 3
    b = rng.normal(size=(frequencies, planes, layers)) + 1j * rng.normal(size=(frequencies, planes, layers))
    yf = np.einsum("fik,fk->fi", b, rng.normal(size=(frequencies, layers)) + 1j * rng.normal(size=(frequencies, layers)))
    noisy = yf + 10.0 * (rng.normal(size=yf.shape) + 1j * rng.normal(size=yf.shape))
    _, scale, _ = expectation_maximisation(b, noisy, np.ones(frequencies), np.full(planes, 1.0),
                                           np.ones(frequencies), 12, min_noise_scale=1e-6)
    assert scale == pytest.approx(200.0, rel=0.1)
