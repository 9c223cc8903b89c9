"""The focal-stack operator: exact kernels, adjoint, boundary, parallax sign."""

import numpy as np
import pytest
from scipy.integrate import quad

from focalstack.camera import Camera, Plane, required_margin
from focalstack.errors import FocalstackError
from focalstack.recon.linop import LinearOperator, apply_per_channel, dot_test
from focalstack.recon.operators import FocalStackOperator, box_kernel, refocus_operator


def camera(resolution=(9, 11), views=(5, 5), distances=(0.0505, 0.0515, 0.053), **kw):
    planes = tuple(Plane.graphene(d) for d in distances[:-1]) + (Plane.opaque(distances[-1]),)
    return Camera(0.05, 0.006, 10e-6, resolution, planes, views=views, **kw)


CAMERAS = {
    "odd": camera((9, 11), (5, 5)),
    "even-rect-views": camera((8, 6), (3, 4)),
    "one-plane": camera((7, 7), (3, 3), distances=(0.052,)),
    "many-planes": camera((6, 10), (5, 5), distances=tuple(np.linspace(0.0502, 0.0530, 12))),
    "ref-in-middle": camera((7, 9), (5, 5), reference_distance=0.0515),
}


@pytest.mark.parametrize("name", sorted(CAMERAS))
@pytest.mark.parametrize("margin", [None, 0, 3])
@pytest.mark.parametrize("boundary", ["zero", "periodic"])
def test_dot_test(name, margin, boundary):
    cam = CAMERAS[name]
    if boundary == "periodic" and margin is not None:
        margin = required_margin(cam) + margin   # the periodic grid must hold the kernel
    op = FocalStackOperator(cam, margin=margin, boundary=boundary)
    for seed in range(3):
        assert dot_test(op, rng=seed, rtol=1e-12) <= 1e-12


def test_dot_test_refocus_and_catches_a_wrong_adjoint():
    cam = CAMERAS["odd"]
    op = refocus_operator(cam, 0.0512, margin=4)
    assert op.shape_out == (1, 9, 11) and op.shape_in == (5, 5, 17, 19)
    dot_test(op, rng=0, rtol=1e-12)

    class Wrong(LinearOperator):
        shape_in = shape_out = (4,)

        def _forward(self, x):
            return np.cumsum(x)

        def _adjoint(self, y):
            return np.cumsum(y)   # the true adjoint is a reversed cumsum

    with pytest.raises(FocalstackError, match="dot-test failed"):
        dot_test(Wrong(), rng=0)


@pytest.mark.parametrize("shear, centre", [(0.03, 0.0012), (-0.05, -0.0024), (0.2, 0.0006), (1e-9, 0.001), (0.0, 0.0)])
def test_kernel_matches_quadrature_of_pixel_and_cell(shear, centre):
    dx, du, reach = 10e-6, 0.0012, 40
    g = box_kernel(shear, centre, cell_pitch=du, pixel_pitch=dx, reach=reach)
    assert g.sum() == pytest.approx(1.0, abs=1e-12)
    tri = lambda t: max(0.0, 1.0 - abs(t))  # noqa: E731 (pixel box against basis box)
    for n in range(-reach, reach + 1):
        if shear == 0:
            expected = tri(n)
        else:
            # s is the position in the cell in units of du; kinks where the sheared pixel crosses -1, 0, 1.
            landing = lambda s: n + shear * (centre + du * s) / dx  # noqa: E731
            kinks = [((k - n) * dx / shear - centre) / du for k in (-1, 0, 1)]
            expected = quad(lambda s: tri(landing(s)), -0.5, 0.5, points=[k for k in kinks if abs(k) < 0.5],
                            epsabs=1e-13, limit=200)[0]
        assert g[n + reach] == pytest.approx(expected, abs=1e-9)


def test_kernel_matches_the_pixel_and_cell_double_integral():
    # Brute-force midpoint sums over pixel position and aperture position of the rect basis.
    dx, du, shear, centre, samples = 10e-6, 0.0012, 0.04, -0.0018, 1500
    g = box_kernel(shear, centre, cell_pitch=du, pixel_pitch=dx, reach=12)
    t = (np.arange(samples) + 0.5) / samples - 0.5                 # position in the pixel [pixels]
    u = centre + du * ((np.arange(samples) + 0.5) / samples - 0.5)  # position in the cell [m]
    position = t[:, None] + shear * u[None, :] / dx               # where the sheared ray lands [pixels]
    basis = np.rint(position).astype(int)                         # light-field pixel it reads
    counts = np.bincount(-basis.ravel() + 12, minlength=25) / samples**2
    np.testing.assert_allclose(g, counts, atol=3e-3)


def _direct_summation(cam, L, margin, distances, weights, samples=300):
    """J by summing sheared, pixel-box-filtered views in the image domain (no FFT)."""
    ny, nx = cam.resolution
    grid = (ny + 2 * margin, nx + 2 * margin)
    frac = (np.arange(samples) + 0.5) / samples - 0.5
    out = np.zeros((len(distances), ny, nx))
    tri = lambda t: np.maximum(0.0, 1.0 - np.abs(t))  # noqa: E731

    def weights_1d(n, g, b, centre):
        # Mean over the cell of the pixel-box overlap of output pixel m and light-field pixel k.
        positions = (np.arange(n) + margin)[:, None, None] + b * (centre + cam.du * frac)[None, :, None] / cam.pixel_pitch
        return tri(positions - np.arange(g)[None, None, :]).mean(axis=1)

    for i, (d, w) in enumerate(zip(distances, weights)):
        b = cam.reference_distance / d - 1
        for q, p in np.argwhere(cam.open_cells):
            wy = weights_1d(ny, grid[0], b, cam.v_coords[q])
            wx = weights_1d(nx, grid[1], b, cam.u_coords[p])
            out[i] += w * wy @ L[q, p] @ wx.T
    return out / cam.n_open


@pytest.mark.parametrize("name, margin", [("odd", None), ("even-rect-views", 0), ("many-planes", 2)])
def test_operator_matches_direct_summation(name, margin):
    cam = CAMERAS[name]
    op = FocalStackOperator(cam, margin=margin)
    L = np.random.default_rng(1).random(op.shape_in)
    expected = _direct_summation(cam, L, op.margin, cam.plane_distances, cam.weights)
    np.testing.assert_allclose(op.forward(L), expected, rtol=0, atol=1e-5 * np.abs(expected).max())


def test_closed_cells_are_ignored_and_zero_on_adjoint():
    cam = camera((5, 5), (5, 5))
    op = FocalStackOperator(cam)
    L = np.random.default_rng(2).random(op.shape_in)
    L2 = L.copy()
    L2[~cam.open_cells] = 1e6
    np.testing.assert_array_equal(op.forward(L), op.forward(L2))
    back = op.adjoint(np.ones(op.shape_out))
    m = op.margin
    assert not back[~cam.open_cells].any() and back[cam.open_cells][:, m:-m, m:-m].min() > 0


def test_uniform_radiance_gives_the_weights():
    cam = CAMERAS["many-planes"]
    op = FocalStackOperator(cam)
    S = op.forward(np.ones(op.shape_in))
    np.testing.assert_allclose(S, np.broadcast_to(cam.weights[:, None, None], S.shape), rtol=1e-12)
    # Without a margin the defocused planes lose the light from outside the grid at the edges only.
    S0 = FocalStackOperator(cam, margin=0).forward(np.ones((5, 5, 6, 10)))
    assert np.all(S0 <= cam.weights[:, None, None] + 1e-12)
    assert np.all(S0[:-1, 0, 0] < 0.9 * cam.weights[:-1]) and S0[-1, 0, 0] == pytest.approx(cam.weights[-1])


def test_parallax_sign_and_refocusing():
    """An object at F_obj sits at x0 + (F_ref/F_obj - 1) u / dx in view u (DESIGN.md 2); refocusing there is sharpest."""
    cam = camera((1, 41), (1, 9), distances=(0.051, 0.053), du=0.0006)
    F_ref, dx, du = cam.reference_distance, cam.pixel_pitch, cam.du
    shift = -2.0                                      # pixels per view step: a near object moves left
    F_obj = F_ref / (1 + shift * dx / du)
    assert F_obj > F_ref
    L = np.zeros((1, 9, 1, 41))
    for p in range(9):
        L[0, p, 0, 20 + int(shift * (p - 4))] = 1.0
    x = np.arange(41) - 20.0

    def spread(F):   # rms distance from x0 of the refocused image [pixels]
        image = refocus_operator(cam, F, margin=0).forward(L)[0, 0]
        return np.sqrt((image * x**2).sum() / image.sum()), np.argmax(image)

    sharp, peak = spread(F_obj)
    assert peak == 20 and sharp < 0.75   # the cell's own extent leaves a 3-pixel triangle
    # Mirrored parallax (a far object), the reference plane or a nearby plane blur the point.
    for other in (F_ref / (1 - shift * dx / du), F_ref, 0.99 * F_obj, 1.01 * F_obj):
        assert spread(other)[0] > 1.5 * sharp


def test_reference_plane_is_the_mean_view():
    cam = CAMERAS["odd"]
    op = refocus_operator(cam, cam.reference_distance, margin=2)
    L = np.random.default_rng(3).random(op.shape_in)
    mean = L[cam.open_cells].mean(axis=0)[2:-2, 2:-2]
    np.testing.assert_allclose(op.forward(L)[0], mean, rtol=1e-12)


def test_required_margin_explains_every_pixel():
    cam = CAMERAS["many-planes"]
    m = required_margin(cam)
    op = FocalStackOperator(cam)
    assert op.margin == m == op.reach
    # Light outside the margin never reaches the interior: the largest shear's kernel ends inside it
    # (one pixel inside: the rule's + 1 is conservative), and light just inside it does.
    L = np.zeros((5, 5, 6 + 2 * m + 2, 10 + 2 * m + 2))
    L[..., 0, :] = L[..., -1, :] = L[..., :, 0] = L[..., :, -1] = 1.0
    wide = FocalStackOperator(cam, margin=m + 1)
    assert np.abs(wide.forward(L)).max() < 1e-15
    L[..., 1, :] = 1.0
    assert np.abs(wide.forward(L)).max() < 1e-15
    L[..., 2, :] = 1.0
    assert wide.forward(L).max() > 1e-4


def test_apply_per_channel():
    cam = CAMERAS["odd"]
    op = FocalStackOperator(cam, margin=1)
    rgb = np.random.default_rng(4).random((*op.shape_in, 3))
    out = apply_per_channel(op.forward, rgb)
    assert out.shape == (*op.shape_out, 3)
    np.testing.assert_allclose(out[..., 1], op.forward(rgb[..., 1]))


@pytest.mark.parametrize("kwargs, message", [
    (dict(margin=-1), "margin"),
    (dict(margin=1.5), "margin"),
    (dict(boundary="mirror"), "boundary"),
    (dict(plane_distances=[0.049], weights=[1.0]), "focal length"),
    (dict(plane_distances=[0.051]), "weights are needed"),
    (dict(plane_distances=[0.051, 0.052], weights=[1.0]), "weights must be 2"),
    (dict(margin=0, boundary="periodic"), "periodic grid"),
])
def test_bad_construction(kwargs, message):
    with pytest.raises(FocalstackError, match=message):
        FocalStackOperator(CAMERAS["odd"], **kwargs)


def test_bad_arrays():
    op = FocalStackOperator(CAMERAS["odd"], margin=1)
    with pytest.raises(FocalstackError, match="shape"):
        op.forward(np.zeros((5, 5, 9, 11)))
    x = np.zeros(op.shape_in)
    x[0, 0, 0, 0] = np.nan
    with pytest.raises(FocalstackError, match="NaN"):
        op.forward(x)
    with pytest.raises(FocalstackError, match="shape"):
        op.adjoint(np.zeros((2, 9, 11)))
