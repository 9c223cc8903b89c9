"""The focal-stack and light-field sensor plugins against geometry, analytic answers and Mitsuba's thinlens."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import VARIANT, checker, facing_lens, make_camera, scene_dict

from focalstack.errors import FocalstackError
from focalstack.render import pipeline
from focalstack.render.optics import open_cell_centres


def render_stack(mi, camera, *shapes, spp=16, seed=0, background=None, **options):
    scene = pipeline.load(scene_dict(pipeline.stack_sensor(camera, VARIANT, **options), *shapes,
                                     background=background))
    image = pipeline.render_passes(scene, scene.sensors()[0], spp, seed, pipeline.STACK_STREAM).image
    return pipeline.film_to_stack(image, camera)


def render_lightfield(mi, camera, *shapes, spp=16, seed=0, margin=0, background=None):
    scene = pipeline.load(scene_dict(pipeline.lightfield_sensor(camera, VARIANT, margin=margin), *shapes,
                                     background=background))
    image = pipeline.render_passes(scene, scene.sensors()[0], spp, seed, pipeline.LIGHTFIELD_STREAM).image
    return pipeline.film_to_lightfield(image, camera, margin)


def centroid(image):
    """Intensity-weighted ``(column, row)`` of an image."""
    rows, columns = np.indices(image.shape)
    total = image.sum()
    return (image * columns).sum() / total, (image * rows).sum() / total


def test_open_cells_follow_the_camera_rule():
    camera = make_camera(views=7)
    centres = open_cell_centres(camera.views, camera.du, camera.aperture_diameter)
    q, p = np.nonzero(camera.open_cells)
    assert np.allclose(centres, np.c_[camera.u_coords[p], camera.v_coords[q]])


def test_conjugate_distance_is_the_placement_conjugate(mi):
    """The Dr.Jit thin-lens conjugate of the sensors equals placement.object_distance and obeys 1/z + 1/F = 1/f."""
    import drjit as dr

    from focalstack.placement import object_distance
    from focalstack.render.optics import conjugate_distance

    f, image = 0.05, np.array([0.0501, 0.0505, 0.0515, 0.06, 0.2])
    expected = object_distance(f, image)
    for value in (conjugate_distance(f, image), conjugate_distance(mi.Float64(f), mi.Float64(image)).numpy()):
        assert np.allclose(value, expected, rtol=1e-13, atol=0)
        assert np.allclose(1 / value + 1 / image, 1 / f, rtol=1e-12, atol=0)
    distance = mi.Float64(image)
    dr.enable_grad(distance)
    z = conjugate_distance(mi.Float64(f), distance)
    dr.backward(dr.sum(z))
    assert np.allclose(dr.grad(distance).numpy(), -(f / (image - f)) ** 2, rtol=1e-12)  # dz/dF = -f^2/(F-f)^2


def test_orientation_left_is_left_and_up_is_top(mi):
    """An emitter left of and above the axis lands in the left and top half of every stored image."""
    camera = make_camera((0.0505, 0.051, 0.0515))
    emitter = facing_lens(mi, (-0.006, 0.004, camera.focus_distances[-1]), 0.001, 1.0)
    stack = render_stack(mi, camera, emitter)
    light_field = render_lightfield(mi, camera, emitter)
    images = list(stack) + list(light_field[camera.open_cells])
    for image in images:
        column, row = centroid(image)
        assert column < 15.5 - 5 and row < 15.5 - 3


@pytest.mark.parametrize("axis", ["column", "row"])
def test_parallax_matches_the_refocusing_shear(mi, axis):
    """Across view columns (rows) a near emitter moves left (up), a far one right (down).

    By (F_ref/F_obj - 1) du/dx pixels per view step.
    """
    camera = make_camera()
    near, far = 0.9, 4.0
    # The near emitter up (left), the far one down (right): each in its own half of the image.
    place = (lambda a: (0.0, a)) if axis == "column" else (lambda a: (-a, 0.0))
    shapes = [facing_lens(mi, (*place(0.008), near), 0.0005, 1.0), facing_lens(mi, (*place(-0.02), far), 0.002, 1.0)]
    light_field = render_lightfield(mi, camera, *shapes, spp=32, margin=8)
    centre = light_field.shape[2] // 2
    for z, half in ((near, slice(0, centre)), (far, slice(centre, None))):
        f_obj = 1 / (1 / camera.focal_length - 1 / z)
        expected = (camera.reference_distance / f_obj - 1) * camera.du / camera.pixel_pitch
        if axis == "column":
            positions = [centroid(light_field[2, p, half])[0] for p in range(5)]
        else:
            positions = [centroid(light_field[q, 2, :, half])[1] for q in range(5)]
        slope = np.polyfit(np.arange(5), positions, 1)[0]
        assert np.sign(slope) == (-1 if z < camera.focus_distances[-1] else 1)
        assert slope == pytest.approx(expected, abs=0.05 * abs(expected) + 0.05)


def test_blur_disc_radius_measures_the_aperture(mi):
    r"""A small emitter out of focus images as the aperture: a uniform disc of radius |b| (D/2) / dx pixels.

    ``b = F/F_s - 1`` for the emitter's image distance ``F_s``. The second moment of
    the image about its centroid is :math:`\rho^2/2` of the disc, plus :math:`2 s^2/3`
    of the emitter's square image (half-side ``s = h F / z``) and Sheppard's pixel
    correction :math:`2/12`. The stack is the mean over the aperture, so its total
    does not depend on ``D``: only the blur size does (which the thinlens
    comparison barely sees).
    """
    camera = make_camera((0.0515,))
    z, half_size, spp = 0.8, 0.0005, 1024
    stack = render_stack(mi, camera, facing_lens(mi, (0.0, 0.0, z), half_size, 1.0), spp=spp, seed=4)[0]
    distance = camera.plane_distances[0]
    blur = abs(distance / (1 / (1 / camera.focal_length - 1 / z)) - 1) * camera.aperture_diameter / 2
    rho, s = blur / camera.pixel_pitch, half_size * distance / z / camera.pixel_pitch  # 8.6 and 1.6 px
    column, row = centroid(stack)
    rows, columns = np.indices(stack.shape)
    r2 = (columns - column) ** 2 + (rows - row) ** 2
    moment = (stack * r2).sum() / stack.sum()
    # Monte Carlo error of the moment: a sample that sees the emitter adds 1/spp to its pixel.
    hits = stack.sum() * spp / camera.weights[0]
    sigma = np.sqrt((stack * (r2 - moment) ** 2).sum() / stack.sum() / hits)
    measured = 2 * (moment - 2 * s**2 / 3 - 1 / 6)  # rho^2
    assert 2 * 5 * sigma < 0.1 * rho**2 / 2  # the tolerance is under half the shift of a 5 % aperture error
    assert measured == pytest.approx(rho**2, abs=2 * 5 * sigma)


def test_single_plane_matches_mitsuba_thinlens(mi):
    """One plane at F equals the thinlens camera focused at 1/(1/f - 1/F), within Monte Carlo noise."""
    camera = make_camera((0.0515,), diameter=0.008)
    # A checkerboard out of focus (blurred by the aperture) in front of a brighter one in focus.
    shapes = [facing_lens(mi, (0.002, 0.0, 1.2), 0.004, checker(mi, 6)),
              facing_lens(mi, (0.0, 0.0, camera.focus_distances[0]), 0.02, checker(mi, 10))]
    ours = [render_stack(mi, camera, *shapes, spp=256, seed=s)[0] for s in (1, 2)]
    n = camera.resolution[1]
    fov = np.degrees(2 * np.arctan(n * camera.pixel_pitch / (2 * camera.reference_distance)))
    thinlens = {"type": "thinlens", "aperture_radius": camera.aperture_diameter / 2,
                "focus_distance": float(camera.focus_distances[0]), "fov": fov, "fov_axis": "x",
                "film": pipeline.film(n, n, VARIANT), "sampler": {"type": "independent"}}
    scene = pipeline.load(scene_dict(thinlens, *shapes))
    reference = np.array(mi.render(scene, spp=256, seed=3))[..., 0]
    assert reference.std() > 0.2  # the scene has structure to compare
    # Independent renders differ by noise of variance 2 sigma^2; a systematic error would add to it.
    noise = np.mean((ours[0] - ours[1]) ** 2) / 2
    error = np.mean((ours[0] - reference) ** 2)
    assert error < 1.25 * 2 * noise  # a 12 % larger aperture gives 1.4
    assert ours[0].mean() == pytest.approx(reference.mean(), rel=0.01)


def test_uniform_scene_gives_the_weights_and_unit_light_field(mi):
    camera = make_camera((0.0505, 0.051, 0.0515))
    stack = render_stack(mi, camera, spp=4, background=1.0)
    assert np.allclose(stack, camera.weights[:, None, None], rtol=1e-6)
    light_field = render_lightfield(mi, camera, spp=4, margin=3, background=1.0)
    assert np.allclose(light_field[camera.open_cells], 1.0, rtol=1e-6)
    assert np.all(light_field[~camera.open_cells] == 0)


def flux_through_disc(x, y, distance, diameter, pitch, n=48):
    """Irradiance [W m^-2 per unit radiance] on a pixel of a plane ``distance`` behind a disc aperture.

    Straight in-camera rays from a uniform Lambertian source of radiance 1 filling the aperture:
    ``E = int cos(t) cos(t') / r^2 dA = int F^2 / r^4 dA`` over the disc (both surfaces are normal to
    the axis), averaged over the pixel centred at ``(x, y)`` (Gauss-Legendre in radius, pixel and
    the midpoint rule in angle). Also returns the per-sample variance of a uniform sample of the
    pixel and the disc with weight ``cos^4`` (Monte Carlo tolerance of a render).
    """
    nodes, weights = np.polynomial.legendre.leggauss(n)
    radius = (nodes + 1) / 2 * diameter / 2  # rho in [0, D/2], weight rho d rho
    d_rho = weights * diameter / 4 * radius
    angle = (np.arange(2 * n) + 0.5) * np.pi / n
    pixel_nodes, pixel_weights = np.polynomial.legendre.leggauss(6)
    px, py = x + pixel_nodes * pitch / 2, y + pixel_nodes * pitch / 2
    rho, phi, xx, yy = np.meshgrid(radius, angle, px, py, indexing="ij")
    quad = (d_rho[:, None, None, None] * (np.pi / n) * pixel_weights[None, None, :, None]
            * pixel_weights[None, None, None, :] / 4)
    r2 = (xx - rho * np.cos(phi)) ** 2 + (yy - rho * np.sin(phi)) ** 2 + distance**2
    cos4 = distance**4 / r2**2
    area = np.pi * diameter**2 / 4
    irradiance = np.sum(quad * cos4) / distance**2
    mean4, mean8 = np.sum(quad * cos4) / area, np.sum(quad * cos4**2) / area
    return irradiance, mean8 - mean4**2


def test_uniform_scene_irradiance_follows_from_the_ray_geometry(mi):
    """The rendered S_i of a uniform radiance-1 scene, with cos^4, is the flux the ray geometry delivers.

    Independent of the camera's weight formula: the flux onto a pixel of plane i through the disc
    (:func:`flux_through_disc`), times what the plane absorbs (``1 - 0.977^k`` for ``k`` graphene
    layers, 1 for the opaque plane) and what the planes before it let through (``0.977^k`` each),
    in units of the reference plane's paraxial irradiance ``A / F_ref^2``. In the paraxial limit
    (a pinhole aperture, on axis) the same integral gives the camera's ``w_i``.
    """
    from focalstack.camera import Camera, Plane

    layers, distances, diameter, pitch = (1, 2), (0.0505, 0.0512, 0.052), 0.03, 3e-3
    camera = Camera(0.05, diameter, pitch, (9, 9), (Plane.graphene(distances[0], layers[0]),
                                                    Plane.graphene(distances[1], layers[1]),
                                                    Plane.opaque(distances[2])), (5, 5))
    absorbed = [1 - 0.977**k for k in layers] + [1.0]
    passed = np.cumprod([1.0] + [0.977**k for k in layers])  # what reaches plane i
    spp = 2048
    stack = render_stack(mi, camera, spp=spp, background=1.0, cos4=True)
    f_ref, area = distances[-1], np.pi * diameter**2 / 4
    for i, distance in enumerate(distances):
        for row, column in ((4, 4), (0, 8)):  # the centre and a corner 17 mm off axis (cos^4 field loss)
            x, y = pitch * (column - 4), pitch * (4 - row)
            irradiance, variance = flux_through_disc(x, y, distance, diameter, pitch)
            expected = absorbed[i] * passed[i] * irradiance * f_ref**2 / area
            sigma = absorbed[i] * passed[i] * (f_ref / distance) ** 2 * np.sqrt(variance / spp)
            assert stack[i, row, column] == pytest.approx(expected, abs=5 * sigma + 1e-6 * expected), (i, row)
        assert stack[i, 0, 8] < 0.9 * stack[i, 4, 4]  # the corner is visibly darker: the test sees cos^4
        # The paraxial limit of the same integral: a 1 um aperture, on axis, gives the detection weight.
        pinhole, _ = flux_through_disc(0.0, 0.0, distance, 1e-6, 1e-9)
        paraxial = absorbed[i] * passed[i] * pinhole * f_ref**2 / (np.pi * 1e-12 / 4)
        assert paraxial == pytest.approx(camera.weights[i], rel=1e-9)
        assert camera.weights[i] == pytest.approx(absorbed[i] * passed[i] * (f_ref / distance) ** 2, rel=1e-12)


def test_cos4_falloff_on_axis_matches_the_disc_average(mi):
    """On axis, the mean of cos^4 over a disc of radius R at distance F is F^2 / (F^2 + R^2)."""
    camera = make_camera((0.052,), diameter=0.04, resolution=9)
    stack = render_stack(mi, camera, spp=1024, background=1.0, cos4=True)
    distance = camera.plane_distances[0]
    expected = camera.weights[0] * distance**2 / (distance**2 + 0.02**2)
    # The central 3 x 3 pixels lie within 30 um of the axis: cos^4 changes by < 1e-5 there.
    assert stack[0, 3:6, 3:6].mean() == pytest.approx(expected, rel=2e-3)
    assert stack[0, 0, 0] < expected  # off-axis pixels fall off further


def test_matched_grid_keeps_the_reference_field_of_view(mi):
    """The chief-ray image of an off-axis emitter scales with F_i on physical pixels, stays put on matched ones."""
    camera = make_camera((0.0505, 0.0525), resolution=48)
    emitter = facing_lens(mi, (0.008, 0.0, 2.0), 0.003, 1.0)
    offsets = {}
    for grid in ("physical", "matched"):
        stack = render_stack(mi, camera, emitter, spp=256, grid=grid)
        offsets[grid] = np.array([centroid(image)[0] - 23.5 for image in stack])
    ratio = camera.plane_distances / camera.reference_distance
    # Centroid noise is about 0.02 pixels here; the two grids differ by 0.4 pixels on plane 1.
    assert offsets["physical"] == pytest.approx(offsets["physical"][-1] * ratio, abs=0.1)
    assert offsets["matched"] == pytest.approx(offsets["matched"][-1], abs=0.1)
    assert offsets["matched"][-1] == offsets["physical"][-1]  # the reference plane is the same


def test_cells_aperture_is_the_mean_of_the_open_views(mi):
    """On the reference plane, the stack with aperture='cells' is w times the mean of the open views."""
    camera = make_camera((0.0515,), views=3)  # all 9 cells are open: a square aperture of side D
    # A small emitter out of focus: its image is the aperture, a square 18.5 pixels wide here.
    shapes = [facing_lens(mi, (0.0, 0.0, 0.8), 0.0002, 1.0)]
    cells = [render_stack(mi, camera, *shapes, spp=1024, seed=s, aperture="cells")[0] for s in (1, 2)]
    light_field = render_lightfield(mi, camera, *shapes, spp=256)
    expected = camera.weights[0] * light_field[camera.open_cells].mean(axis=0)
    noise = np.mean((cells[0] - cells[1]) ** 2) / 2
    lightfield_noise = noise * 1024 / (9 * 256)  # the mean of 9 views of 256 samples
    assert np.mean((cells[0] - expected) ** 2) < 1.5 * (noise + lightfield_noise)
    # Pixels 8 to 9 pixels from the centre along both axes lie in the square's corners, outside the disc.
    corners = np.ix_([7, 24], [7, 24])
    disc = render_stack(mi, camera, *shapes, spp=1024, seed=1)[0]
    assert np.all(cells[0][corners] > 0) and np.all(disc[corners] == 0)
    assert disc[12:20, 12:20].min() > 0


def test_same_seed_repeats_and_other_seeds_differ_by_noise(mi):
    camera = make_camera((0.051, 0.0515))
    shapes = [facing_lens(mi, (0.0, 0.0, 1.0), 0.02, checker(mi, 12))]
    first, again, other = (render_stack(mi, camera, *shapes, spp=8, seed=s) for s in (5, 5, 6))
    assert np.array_equal(first, again)
    difference = other - first
    assert np.abs(difference).max() > 0
    assert abs(difference.mean()) < 4 * difference.std() / np.sqrt(difference.size)  # zero-mean noise


@pytest.mark.parametrize("change, message", [
    ({"focal_length": -0.05}, "focalstack sensor: focal_length must be > 0, got -0.05"),
    ({"pixel_pitch": float("nan")}, "focalstack sensor: pixel_pitch must be a finite number"),
    ({"distances": "0.0515, 0.051"}, "strictly increasing"),
    ({"distances": "0.049"}, "must exceed focal_length"),
    ({"weights": "1, 2"}, "weights must hold 1"),
    ({"grid": "curved"}, "grid must be one of"),
    ({"aperture": "square"}, "aperture must be one of"),
    ({"pixel_size": 1e-5}, "unknown parameter 'pixel_size'"),
    ({"cos4": "false"}, "cos4 must be a boolean"),
    ({"cos4": 1}, "cos4 must be a boolean"),
    ({"film": {"type": "hdrfilm", "width": 33, "height": 32, "rfilter": {"type": "box"}}}, None),
    ({"film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "gaussian"}}}, "rfilter type 'box'"),
])
def test_bad_focalstack_parameters_fail_in_one_line(mi, change, message):
    camera = make_camera((0.0515,))
    sensor = pipeline.stack_sensor(camera, VARIANT) | change
    if message is None:  # two planes on a film 33 pixels wide
        sensor["distances"], sensor["weights"], message = "0.051, 0.0515", "1, 1", "film width 33"
    with pytest.raises(FocalstackError, match=message) as error:
        pipeline.load(scene_dict(sensor))
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("change, message", [
    ({"distance": 0.04}, "must exceed focal_length"),
    ({"views": "0, 3"}, "views must be"),
    ({"margin": -1}, "lightfield sensor: margin must be a non-negative integer, got -1"),
    ({"film": {"type": "hdrfilm", "width": 161, "height": 160, "rfilter": {"type": "box"}}}, "the film is"),
])
def test_bad_lightfield_parameters_fail_in_one_line(mi, change, message):
    sensor = pipeline.lightfield_sensor(make_camera(), VARIANT) | change
    with pytest.raises(FocalstackError, match=message) as error:
        pipeline.load(scene_dict(sensor))
    assert "\n" not in str(error.value)


def test_traversed_weights_update_the_render(mi):
    """``mi.traverse`` exposes the plane weights; new values reach the next render without a rebuild."""
    camera = make_camera((0.051, 0.0515))
    scene = pipeline.load(scene_dict(pipeline.stack_sensor(camera, VARIANT), background=1.0))
    params = mi.traverse(scene.sensors()[0])
    params["weights"] = mi.Float([0.25, 0.5])
    params.update()
    image = pipeline.render_passes(scene, scene.sensors()[0], 2, 0, pipeline.STACK_STREAM).image
    assert np.allclose(pipeline.film_to_stack(image, camera), np.array([0.25, 0.5])[:, None, None])


def test_crop_window_renders_the_planes_it_covers(mi):
    """A film crop window over the second plane renders that plane (the position sample spans the crop)."""
    camera = make_camera((0.051, 0.0515))
    sensor = pipeline.stack_sensor(camera, VARIANT)
    sensor["film"] |= {"crop_offset_x": 32, "crop_offset_y": 0, "crop_width": 32, "crop_height": 32}
    scene = pipeline.load(scene_dict(sensor, background=1.0))
    image = np.array(mi.render(scene, spp=2))[..., 0]
    assert image.shape == (32, 32) and np.allclose(image, camera.weights[1], rtol=1e-6)


def real_lens_stack(mi, camera, *shapes, spp, seed):
    """The stack of ``lens="none"`` through the plano-convex glass lens of ``camera``'s ``f`` and ``D``."""
    from focalstack.render.lens import PlanoConvexLens

    d = scene_dict(pipeline.stack_sensor(camera, VARIANT) | {"lens": "none"}, *shapes)
    lens = PlanoConvexLens(camera.focal_length, camera.aperture_diameter)
    d |= lens.entries()
    d["integrator"] = {"type": "path", "max_depth": 8}  # two refractions and internal reflections
    scene = pipeline.load(d)
    image = pipeline.render_passes(scene, scene.sensors()[0], spp, seed, pipeline.STACK_STREAM).image
    return pipeline.film_to_stack(image, camera) / lens.fresnel_transmission


def test_lens_none_traces_straight_rays_through_the_aperture(mi):
    """Without glass, a small emitter images as the straight-line shadow of the aperture.

    Rays from the emitter at scene ``(X, Y, Z)`` through the aperture disc reach plane ``F`` in a
    uniform disc of radius ``(D/2)(1 + F/Z)`` centred on the straight line through the lens
    centre, stored ``(X F/Z, -Y F/Z)``: mean squared radius ``rho^2/2`` (plus the pixel box).
    The thin lens would focus it to a point (the emitter sits at the plane's focus distance).
    """
    camera = make_camera((0.0515,), diameter=2e-4, pitch=20e-6, resolution=32)
    F, z = camera.reference_distance, camera.focus_distances[-1]
    X, Y = 5 * 20e-6 * z / F, -3 * 20e-6 * z / F  # 5 px right, 3 px down
    emitter = facing_lens(mi, (X, Y, z), 2e-4, 1.0)
    scene = pipeline.load(scene_dict(pipeline.stack_sensor(camera, VARIANT) | {"lens": "none"}, emitter))
    image = pipeline.film_to_stack(pipeline.render_passes(scene, scene.sensors()[0], 256, 0, 0).image, camera)[0]
    column, row = centroid(image)
    assert column - 15.5 == pytest.approx(5.0, abs=0.1) and row - 15.5 == pytest.approx(3.0, abs=0.1)
    rows, columns = np.indices(image.shape)
    mean_r2 = (image * ((columns - column) ** 2 + (rows - row) ** 2)).sum() / image.sum()
    rho = camera.aperture_diameter / 2 * (1 + F / z) / camera.pixel_pitch
    emitter_px = 2e-4 * F / z / camera.pixel_pitch  # half-size of the emitter's image
    expected = rho**2 / 2 + 2 * (1 / 12 + emitter_px**2 / 3)
    assert mean_r2 == pytest.approx(expected, rel=0.05)
    thin = render_stack(mi, camera, emitter, spp=64)[0]
    c, r = centroid(thin)
    assert (thin * ((columns - c) ** 2 + (rows - r) ** 2)).sum() / thin.sum() < 0.1 * expected


def test_real_lens_agrees_with_the_thin_lens_only_in_the_paraxial_limit(mi):
    """A plano-convex BK7 lens of the same f: within noise at f/16, clearly not at f/2 (spherical aberration).

    The uncoated lens's paraxial Fresnel transmission is divided out; a checker in focus of the last plane.
    """
    from focalstack.validation.plane_errors import plane_errors

    errors = {}
    for f_number in (16, 2):
        camera = make_camera((0.0505, 0.0515), diameter=0.05 / f_number, pitch=20e-6, resolution=32)
        z = camera.focus_distances[-1]
        target = facing_lens(mi, (0.0, 0.0, z), 16 * camera.pixel_pitch * z / camera.reference_distance,
                             checker(mi, 4))
        thin = [render_stack(mi, camera, target, spp=64, seed=s) for s in (0, 1)]
        real = [real_lens_stack(mi, camera, target, spp=64, seed=s) for s in (2, 3)]
        errors[f_number] = plane_errors(thin, real)
    paraxial, fast = errors[16], errors[2]
    assert not paraxial.resolved.any(), (paraxial.error, paraxial.noise)
    assert fast.resolved.all() and fast.error.min() > 0.2 and fast.model.min() > 3 * paraxial.error.max()
