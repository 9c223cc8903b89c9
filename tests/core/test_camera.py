"""Camera description: derived quantities and refusal of bad values."""

import math
import tomllib

import numpy as np
import pytest

from focalstack.camera import GRAPHENE_ABSORPTION, Camera, Plane
from focalstack.errors import FocalstackError


def make_camera(**kw):
    planes = kw.pop("planes", (Plane.graphene(0.052, 1), Plane.graphene(0.055, 2), Plane.opaque(0.058)))
    args = dict(focal_length=0.05, aperture_diameter=0.006, pixel_pitch=10e-6, resolution=(31, 41),
                planes=planes, views=(5, 5))
    args.update(kw)
    return Camera(**args)


def test_weights_follow_absorption_transmission_and_irradiance():
    cam = make_camera()
    a1 = GRAPHENE_ABSORPTION
    a2 = 1 - (1 - a1) ** 2
    F = np.array([0.052, 0.055, 0.058])
    expected = np.array([a1, a2 * (1 - a1), 1.0 * (1 - a1) * (1 - a2)]) * (0.058 / F) ** 2
    np.testing.assert_allclose(cam.weights, expected, rtol=1e-14)


def test_energy_conservation_of_detected_fractions():
    # without the irradiance factor, absorbed fractions plus what leaves the last plane sum to 1
    cam = make_camera(planes=(Plane.graphene(0.052, 3), Plane.graphene(0.055, 1), Plane.opaque(0.058, 0.8)))
    detected = cam.weights / cam.magnifications**2
    lost_at_end = np.prod(cam.transmissions[:-1]) * (1 - 0.8)
    assert detected.sum() + lost_at_end == pytest.approx(1.0, rel=1e-14)


def test_geometry():
    cam = make_camera()
    np.testing.assert_allclose(cam.focus_distances, 1 / (1 / 0.05 - 1 / cam.plane_distances))
    np.testing.assert_allclose(cam.shears, 0.058 / cam.plane_distances - 1)
    assert cam.shears[-1] == 0 and cam.reference_index == 2
    assert cam.du == pytest.approx(0.006 / 5)
    np.testing.assert_allclose(cam.u_coords, 0.0012 * np.arange(-2, 3), atol=1e-15)
    assert cam.x_coords.shape == (41,) and cam.y_coords.shape == (31,)
    assert cam.x_coords[0] == pytest.approx(-20 * 10e-6) and cam.x_coords.mean() == pytest.approx(0, abs=1e-18)


def test_open_cells_are_the_disc():
    cam = make_camera(views=(11, 11))
    u, v = np.meshgrid(cam.u_coords, cam.v_coords)
    np.testing.assert_array_equal(cam.open_cells, u**2 + v**2 <= 0.003**2 * (1 + 1e-12))
    assert cam.open_cells[5, 5] and not cam.open_cells[0, 0] and cam.open_cells[0, 5]
    assert cam.n_open == int(cam.open_cells.sum())
    np.testing.assert_array_equal(cam.open_cells, cam.open_cells[::-1, ::-1])  # symmetric aperture


def test_metadata_round_trip_and_consistency_check():
    cam = make_camera(working_range=(0.3, 3.0))
    meta = cam.to_metadata()
    again = Camera.from_metadata(meta)
    assert again == cam
    np.testing.assert_allclose(again.weights, cam.weights)
    meta["planes"][1]["weight"] *= 1.01
    with pytest.raises(FocalstackError, match=r"planes\[1\]\.weight .* inconsistent"):
        Camera.from_metadata(meta)


def test_from_scene_placement_table():
    table = tomllib.loads("""
        focal_length = 0.05
        aperture_diameter = 0.006
        pixel_pitch = 10e-6
        resolution = [301, 301]
        views = 11
        working_range = [0.3, 3.0]
        planes = { rule = "fourier", count = 5, layers = 2 }
    """)
    cam = Camera.from_scene(table)
    assert cam.n_planes == 5 and cam.views == (11, 11)
    assert cam.planes[0].layers == 2 and cam.planes[-1].transmission == 0
    assert cam.planes[0].absorption == pytest.approx(1 - (1 - GRAPHENE_ABSORPTION) ** 2)


def test_from_scene_explicit_planes():
    table = {"focal_length": 0.05, "aperture_diameter": 0.006, "pixel_pitch": 1e-5, "resolution": 64,
             "planes": [{"distance": 0.052, "absorption": 0.1, "transmission": 0.85},
                        {"distance": 0.056, "layers": 3}, {"distance": 0.058}], "quantum_efficiency": 0.9}
    cam = Camera.from_scene(table)
    assert cam.planes[0].transmission == 0.85 and cam.planes[-1].absorption == 0.9
    assert cam.resolution == (64, 64)


@pytest.mark.parametrize("change, message", [
    (dict(planes=(Plane.graphene(0.055), Plane.opaque(0.052))), "strictly increasing"),
    (dict(planes=(Plane.graphene(0.055), Plane.opaque(0.055))), "strictly increasing"),
    (dict(planes=(Plane.graphene(0.05), Plane.opaque(0.058))), "at or inside the focal length"),
    (dict(planes=(Plane.graphene(0.045), Plane.opaque(0.058))), "at or inside the focal length"),
    (dict(planes=(Plane(0.052, 0.02, 1.2), Plane.opaque(0.058))), r"planes\[0\]\.transmission must be <= 1, got 1\.2"),
    (dict(planes=(Plane(0.052, 0.02, 0.0), Plane.opaque(0.058))), r"planes\[0\]\.transmission must be > 0, got 0\.0"),
    (dict(planes=(Plane(0.052, 0.0, 0.9), Plane.opaque(0.058))), r"absorption must be > 0, got 0\.0"),
    (dict(planes=(Plane(0.052, 1.5, 0.9), Plane.opaque(0.058))), r"absorption must be <= 1, got 1\.5"),
    (dict(planes=(Plane(0.052, 0.5, 0.9), Plane.opaque(0.058))), "exceeds 1"),
    (dict(planes=(Plane(0.052, float("nan"), 0.9), Plane.opaque(0.058))), "absorption"),
    (dict(planes=()), "at least one plane"),
    (dict(focal_length=0.0), "focal_length must be > 0, got 0.0"),
    (dict(aperture_diameter=-1e-3), "aperture_diameter must be > 0, got -0.001"),
    (dict(pixel_pitch=float("inf")), "pixel_pitch must be a finite number, got inf"),
    (dict(resolution=(0, 10)), r"resolution must be a positive integer or a pair \[rows, columns\] of them, got \(0, 10\)"),
    (dict(views=(3, 2.5)), r"views must be a positive integer or a pair \[rows, columns\] of them, got \(3, 2\.5\)"),
    (dict(reference_distance=0.053), "not one of the planes"),
    (dict(du=0.01, views=(2, 2)), "aperture is empty"),
    (dict(working_range=(3.0, 0.3)), "working_range"),
])
def test_bad_values_refused_naming_the_field(change, message):
    with pytest.raises(FocalstackError, match=message):
        make_camera(**change)


def test_graphene_layers_must_be_positive():
    with pytest.raises(FocalstackError, match="layers"):
        Plane.graphene(0.052, 0)


@pytest.mark.parametrize("table, message", [
    ({"focal_length": 0.05}, "missing key"),
    ({"focal_length": 0.05, "aperture_diameter": 0.006, "pixel_pitch": 1e-5, "resolution": 8,
      "planes": [{"distance": 0.058}], "colour": "red"}, "unknown key 'colour'"),
    ({"focal_length": 0.05, "aperture_diameter": 0.006, "pixel_pitch": 1e-5, "resolution": 8,
      "planes": {"rule": "fourier", "count": 3}}, "needs camera.working_range"),
    ({"focal_length": 0.05, "aperture_diameter": 0.006, "pixel_pitch": 1e-5, "resolution": 8,
      "planes": [{"distance": 0.058, "thickness": 1}]}, r"planes\[0\]: unknown key"),
    ({"focal_length": 0.05, "aperture_diameter": 0.006, "pixel_pitch": 1e-5, "resolution": 8,
      "planes": []}, "non-empty"),
])
def test_bad_scene_tables_refused(table, message):
    with pytest.raises(FocalstackError, match=message):
        Camera.from_scene(table)


def test_with_grid_keeps_optics():
    cam = make_camera(resolution=(40, 40), views=(9, 9))
    small = cam.with_grid(resolution=(20, 20), pixel_pitch=2 * cam.pixel_pitch, views=(5, 5))
    assert small.field_of_view == pytest.approx(cam.field_of_view)
    assert small.du == pytest.approx(cam.aperture_diameter / 5)
    assert math.isclose(small.weights.sum(), cam.weights.sum())
