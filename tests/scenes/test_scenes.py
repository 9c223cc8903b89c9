"""Scene files, the loader, overrides, validation and the builders (issue 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from focalstack import render, scenes
from focalstack.camera import Camera
from focalstack.errors import FocalstackError
from focalstack.placement import place_planes
from focalstack.scenes import disks, frame, room, textures


@pytest.fixture
def variant():
    """Set a Mitsuba variant for one test and restore the previous one afterwards."""
    import mitsuba as mi

    previous = mi.variant()

    def use(name):
        render.set_variant(name)
        return mi

    yield use
    if previous is not None:
        render.set_variant(previous)


def one_line_error(match, *args, **kwargs):
    with pytest.raises(FocalstackError) as info:
        scenes.load_scene(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    for part in match:
        assert part in message, message
    return message


# ---------------------------------------------------------------------- shipped files
def test_available_lists_the_shipped_scenes():
    assert {"uniform", "disks", "room"} <= set(scenes.available())


def test_the_held_out_shelf_lies_inside_its_working_range_and_its_field():
    """Every vertex of the shelf's objects between the near and far ends of its working range, and every object but
    the backdrop (the back wall and the board, which run off the field's edges) inside the field of view at its own
    depth: the held-out renders see the whole still life (bench/laplace_factor.py chooses tv's factor on them)."""
    scene = scenes.load_scene("shelf")
    cam = scene.camera
    assert scene.builder == "room" and cam.working_range == (1.45, 2.05)
    near, far = cam.working_range
    # Half the sensor over the image distance of each depth: the tangent of the half field of view.
    half_sensor = cam.resolution[0] * cam.pixel_pitch / 2
    for name, mesh in room.room_meshes(scene.objects).items():
        z = mesh.vertices[:, 2]
        assert near <= z.min() and z.max() <= far, name
        if name in ("back_wall", "shelf_board"):
            continue
        image = 1 / (1 / cam.focal_length - 1 / z)
        assert np.all(np.abs(mesh.vertices[:, :2]) <= half_sensor / image[:, None] * z[:, None]), name


@pytest.mark.parametrize("name", ["uniform", "disks", "room"])
def test_shipped_scene_loads_with_the_issue_camera(name):
    scene = scenes.load_scene(name)
    cam = scene.camera
    assert scene.name == name and scene.builder == name and scene.path.parent == scenes.SCENE_DIR
    spec = {"uniform": (0.006, 10e-6, 301, 11, (0.3, 3.0)), "disks": (0.006, 10e-6, 301, 11, (0.3, 3.0)),
            "room": (0.16, 40e-6, 512, 9, (1.97, 2.56))}[name]
    assert (cam.aperture_diameter, cam.pixel_pitch, cam.resolution, cam.views, cam.working_range) == (
        spec[0], spec[1], (spec[2], spec[2]), (spec[3], spec[3]), spec[4])
    assert cam.focal_length == 0.05
    np.testing.assert_allclose(cam.plane_distances, place_planes(0.05, *spec[4], 5, rule="fourier").distances)
    assert all(p.layers == 1 for p in cam.planes[:-1])
    assert scene.render.variant == ("llvm_ad_rgb" if name == "room" else "llvm_ad_mono")
    # "auto" margin: largest defocus blur radius in pixels, plus one
    blur = np.abs(cam.shears).max() * cam.aperture_diameter / 2 / cam.pixel_pitch
    assert scene.render.margin == math.ceil(blur) + 1


def test_scaling_keeps_the_optics_and_the_source_reproduces_the_camera():
    full = scenes.load_scene("disks")
    small = scenes.load_scene("disks", resolution=101, views=5)
    a, b = full.camera, small.camera
    assert b.resolution == (101, 101) and b.views == (5, 5)
    np.testing.assert_allclose(b.field_of_view, a.field_of_view)
    np.testing.assert_allclose(b.plane_distances, a.plane_distances)
    np.testing.assert_allclose(b.weights, a.weights)
    assert b.aperture_diameter == a.aperture_diameter and b.du == pytest.approx(a.aperture_diameter / 5)
    blur = np.abs(b.shears).max() * b.aperture_diameter / 2 / b.pixel_pitch  # resolved after scaling
    assert small.render.margin == math.ceil(blur) + 1 < full.render.margin
    assert Camera.from_scene(small.source["camera"]) == b


# ---------------------------------------------------------------------- overrides
def test_overrides_reach_every_level():
    scene = scenes.load_scene("disks", [
        "render.spp=16", "camera.planes.count=3", "camera.aperture_diameter=0.004",
        "render.integrator={type = \"direct\"}", "render.variant=llvm_ad_rgb", "disks.1.distance=0.7",
        "camera.du=0.0005", "render.margin=7", "scene.description=a test run"])
    assert scene.render.spp == 16 and scene.render.margin == 7
    assert scene.render.integrator == {"type": "direct"} and scene.render.variant == "llvm_ad_rgb"
    assert scene.camera.n_planes == 3 and scene.camera.aperture_diameter == 0.004 and scene.camera.du == 0.0005
    assert scene.objects["disks"][1]["distance"] == 0.7 and scene.description == "a test run"
    assert scene.source["render"]["spp"] == 16
    room_scene = scenes.load_scene("room", ["objects.2.yaw=10", "materials.red.color=[0.1, 0.2, 0.3]",
                                            "environment.radiance=[0.1, 0.1, 0.2]"])
    assert room_scene.objects["objects"][2]["yaw"] == 10.0
    assert room_scene.objects["materials"]["red"]["color"] == (0.1, 0.2, 0.3)
    assert room_scene.objects["environment"]["radiance"] == (0.1, 0.1, 0.2)


@pytest.mark.parametrize("override, words", [
    ("render.spp=-1", ["render.spp"]),
    ("render.spp=8.5", ["render.spp"]),
    ("render.sp=3", ["render", "'sp'"]),
    ("camera.focal_lenght=0.05", ["camera", "'focal_lenght'"]),
    ("camera.planes.transmission=1.5", ["transmission"]),
    ("render.grid=curved", ["render.grid"]),
    ("render.aperture=square", ["render.aperture"]),
    ("render.spp.x=1", ["render.spp", "not a table"]),
    ("disks.5.distance=1", ["disks", "index"]),
    ("disks.0.distance=5.0", ["disks[0]", "working range"]),
    ("disks.0.center=[1.5, 1.5]", ["disks[0]", "outside the field of view"]),
    ("disks.0.colour=1", ["disks[0]", "'colour'"]),
    ("spp", ["key=value"]),
])
def test_bad_override_fails_in_one_line_naming_file_and_key(override, words):
    one_line_error(["disks.toml", *words], "disks", [override])


def test_room_object_behind_the_lens_or_outside_the_range_is_refused():
    one_line_error(["room.toml", "objects[2]", "behind the lens"], "room", ["objects.2.center=[0, 0, -1]"])
    one_line_error(["room.toml", "objects[4]", "working range"], "room", ["objects.4.center=[0, -0.1, 2.56]"])
    one_line_error(["room.toml", "materials.red", "'shine'"], "room", ["materials.red.shine=1"])
    one_line_error(["room.toml", "materials.wood.texture.pattern"], "room", ["materials.wood.texture.pattern=plaid"])


# ---------------------------------------------------------------------- bad files
DISKS = (scenes.SCENE_DIR / "disks.toml").read_text()


@pytest.mark.parametrize("edit, words", [
    (lambda t: t + "\n[render\n", ["malformed TOML"]),
    (lambda t: t.replace("[camera]", "[kamera]"), ["missing table [camera]"]),
    (lambda t: t.replace("[scene]", "[notes]"), ["missing table [scene]"]),
    (lambda t: t + "\n[extras]\nx = 1\n", ["top level", "'extras'"]),
    (lambda t: t.replace("spp = 64", "spp = -4"), ["render.spp"]),
    (lambda t: t.replace('grid = "physical"', 'grid = "hexagonal"'), ["render.grid"]),
    (lambda t: t.replace('aperture = "disc"', 'aperture = "slit"'), ["render.aperture"]),
    (lambda t: t.replace('builder = "disks"', 'builder = "teapot"'), ["scene.builder", "'teapot'"]),
    (lambda t: t.replace("planes = { rule = \"fourier\", count = 5, layers = 1 }",
                         "planes = [{ distance = 0.052, transmission = 0.0 }, { distance = 0.055 }]"),
     ["transmission"]),
    (lambda t: t.replace("focal_length = 0.05", "focal_length = -0.05"), ["focal_length"]),
    (lambda t: t.replace("working_range = [0.3, 3.0]", "working_range = 3.0"), ["camera"]),
    (lambda t: t.replace("radius = 8e-3", "radius = 8e-3\nring = 1", 1), ["disks[0]", "'ring'"]),
    (lambda t: t.replace("distance = 0.467", "distance = 0.2"), ["disks[0]", "working range"]),
])
def test_bad_file_fails_in_one_line_naming_file_and_key(tmp_path, edit, words):
    path = tmp_path / "bad.toml"
    path.write_text(edit(DISKS))
    one_line_error([str(path), *words], path)


def test_unknown_scene_name_lists_the_shipped_ones():
    one_line_error(["'nosuch'", "disks"], "nosuch")


# ---------------------------------------------------------------------- disks pattern
def analytic_disk(x_mm, y_mm):
    """The issue's formula: 1 + [cos(pi r) > 0] where x > -y, else 1 + [cos(2 pi r / 3) > 0]."""
    r = np.hypot(x_mm, y_mm)
    return np.where(x_mm > -y_mm, 1 + (np.cos(np.pi * r) > 0), 1 + (np.cos(2 * np.pi * r / 3) > 0))


def near_an_edge(x_mm, y_mm, tol=1e-4):
    """Points within ``tol`` mm of a ring edge, the half-plane line or the rim (ambiguous in float32)."""
    r = np.hypot(x_mm, y_mm)
    to_ring_a = np.abs(r - 0.5 - np.round(r - 0.5))                 # cos(pi r) = 0
    to_ring_b = 1.5 * np.abs((r - 0.75) / 1.5 - np.round((r - 0.75) / 1.5))  # cos(2 pi r / 3) = 0
    to_line = np.abs(x_mm + y_mm) / np.sqrt(2)
    return np.minimum.reduce([to_ring_a, to_ring_b, to_line, np.abs(r - 8.0)]) < tol


def test_disk_texture_is_the_exact_pattern():
    disk = scenes.load_scene("disks").objects["disks"][0]
    texture = disks.disk_texture(disk)
    assert texture.shape == (8, 32)  # ring edges every 0.25 mm: no texel straddles one
    rng = np.random.default_rng(1)
    r, phi = 8.0 * np.sqrt(rng.random(20000)), 2 * np.pi * rng.random(20000)
    x, y = r * np.cos(phi), r * np.sin(phi)
    lookup = texture[(phi / (2 * np.pi) * 8).astype(int), (r / 8.0 * 32).astype(int)]
    keep = ~near_an_edge(x, y)
    np.testing.assert_array_equal(lookup[keep], analytic_disk(x, y)[keep])
    # the two halves and their ring radii, by hand
    for (xm, ym), value in [((0.7, 0.7), 1), ((-0.7, -0.7), 1), ((1.41, 1.41), 2), ((-1.41, -1.41), 1),
                            ((0.25, 0.0), 2), ((-2.0, -2.0), 2), ((3.0, 0.0), 1), ((0.0, -3.0), 2)]:
        assert disks.disk_radiance(disk, xm * 1e-3, ym * 1e-3) == value == analytic_disk(xm, ym)


def test_irrational_ring_periods_fall_back_to_fine_texels():
    assert disks.radial_texels(8e-3, (2e-3, 3e-3)) == 32
    assert disks.radial_texels(8e-3, (math.pi * 1e-3, 3e-3)) == disks.DISK_MAX_RADIAL_TEXELS


def test_mitsuba_disks_emit_the_pattern_with_the_front_one_in_front(variant):
    """Rays from the lens centre: hit radiance equals the formula on the nearest disk."""
    mi = variant("llvm_ad_mono")
    scene = scenes.load_scene("disks")
    loaded = mi.load_dict(scenes.mitsuba_scene(scene, {"type": "perspective"}))
    front, back = scene.objects["disks"]
    rng = np.random.default_rng(2)
    # points on the back disk (scene frame, metres); the ray to each may cross the front disk first
    r, phi = back["radius"] * np.sqrt(rng.random(4000)), 2 * np.pi * rng.random(4000)
    px, py = back["center"][0] + r * np.cos(phi), back["center"][1] + r * np.sin(phi)
    scale = front["distance"] / back["distance"]
    fx, fy = px * scale - front["center"][0], py * scale - front["center"][1]
    hits_front = np.hypot(fx, fy) < front["radius"]
    assert 0.1 < hits_front.mean() < 0.9  # the front disk hides part of the back one
    bx, by = px - back["center"][0], py - back["center"][1]
    expected = np.where(hits_front, analytic_disk(fx * 1e3, fy * 1e3), analytic_disk(bx * 1e3, by * 1e3))
    ambiguous = np.where(hits_front, near_an_edge(fx * 1e3, fy * 1e3, 1e-3), near_an_edge(bx * 1e3, by * 1e3, 1e-3))
    ambiguous |= np.abs(np.hypot(fx, fy) - front["radius"]) < 1e-6
    direction = frame.to_world(np.stack([px, py, np.full_like(px, back["distance"])], -1))
    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(*(mi.Float(c.astype(np.float32)) for c in direction.T)))
    si = loaded.ray_intersect(ray)
    value = np.array(si.emitter(loaded).eval(si)).ravel()
    np.testing.assert_array_equal(value[~ambiguous], expected[~ambiguous])


def test_disks_render_front_left_bottom_back_right_top(variant):
    """A near-pinhole thinlens image: the front disk lower left, the back one upper right (viewer's frame)."""
    mi = variant("llvm_ad_mono")
    n = 48
    scene = scenes.load_scene("disks", ["disks.1.radiance=[0.0, 0.0]"])  # front disk only
    cam = scene.camera
    fov = 2 * math.degrees(math.atan(cam.field_of_view[1] / 2 / cam.reference_distance))
    sensor = {"type": "thinlens", "fov": fov, "fov_axis": "x", "aperture_radius": 1e-6, "focus_distance": 0.5,
              "film": {"type": "hdrfilm", "width": n, "height": n, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 4}}
    image = np.array(mi.render(mi.load_dict(scenes.mitsuba_scene(scene, sensor)))).squeeze()
    rows, cols = np.nonzero(image > 0.5)
    pitch = cam.field_of_view[1] / n  # on the reference plane
    (cx, cy), z = scene.objects["disks"][0]["center"], scene.objects["disks"][0]["distance"]
    expect_col = (n - 1) / 2 + cx / z * cam.reference_distance / pitch
    expect_row = (n - 1) / 2 - cy / z * cam.reference_distance / pitch
    assert abs(cols.mean() - expect_col) < 1 and abs(rows.mean() - expect_row) < 1
    assert cols.mean() < (n - 1) / 2 < rows.mean()  # left, bottom
    both = scenes.load_scene("disks")
    image = np.array(mi.render(mi.load_dict(scenes.mitsuba_scene(both, sensor)))).squeeze()
    front = np.zeros(image.shape, bool)
    front[rows, cols] = True
    back_rows, back_cols = np.nonzero((image > 0.5) & ~front)
    assert back_rows.size > 0
    assert back_cols.mean() > (n - 1) / 2 > back_rows.mean()  # right, top


# ---------------------------------------------------------------------- room
def test_room_objects_lie_in_the_depth_range_and_the_field_of_view():
    scene = scenes.load_scene("room")
    cam = scene.camera
    near, far = cam.working_range
    half = np.array(cam.field_of_view[::-1]) / 2  # (x, y) half-widths on the reference plane
    meshes = room.room_meshes(scene.objects)
    assert len(meshes) >= 6
    for name, mesh in meshes.items():
        v = mesh.vertices
        assert near <= v[:, 2].min() and v[:, 2].max() <= far, name
        assert np.all(np.abs(v[:, :2]) <= half * v[:, 2:] / cam.reference_distance), name


def test_room_meshes_are_closed_outward_and_of_the_right_volume():
    objects = scenes.load_scene("room").objects["objects"]
    for obj, mesh in zip(objects, room.room_meshes({"objects": objects}).values()):
        volume = {"box": lambda o: np.prod(o["size"]), "sphere": lambda o: 4 / 3 * np.pi * o["radius"] ** 3,
                  "cylinder": lambda o: np.pi * o["radius"] ** 2 * o["height"]}[obj["shape"]](obj)
        corners = mesh.vertices[mesh.faces]
        signed = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6
        assert signed == pytest.approx(volume, rel=0.01), obj["name"]  # positive: faces wind outwards
        shading = mesh.vertex_normals[mesh.faces]
        assert np.all(np.einsum("fkj,fj->fk", shading, mesh.face_normals) > 0.9), obj["name"]
        assert np.asarray(mesh.visual.uv).shape == (len(mesh.vertices), 2)


def test_room_textures_are_tileable_and_bounded():
    for material in scenes.load_scene("room").objects["materials"].values():
        if "texture" not in material:
            continue
        spec = material["texture"]
        tile = textures.texture_image(spec)
        lo, hi = np.minimum(*spec["colors"]), np.maximum(*spec["colors"])
        assert tile.shape == (spec["resolution"], spec["resolution"], 3)
        assert np.all(tile >= lo - 1e-6) and np.all(tile <= hi + 1e-6)
        # across the wrap the step is no larger than inside the tile: no seam
        inner = np.abs(np.diff(tile, axis=1)).max(axis=(0, 2))
        assert np.abs(tile[:, 0] - tile[:, -1]).max() <= inner.max() + 1e-6
        assert tile.std() > 0.02


# ---------------------------------------------------------------------- Mitsuba dictionaries
@pytest.mark.parametrize("variant_name", ["llvm_ad_mono", "llvm_ad_rgb"])
@pytest.mark.parametrize("name, shapes, emitters", [("uniform", 0, 1), ("disks", 2, 2), ("room", 10, 3)])
def test_mitsuba_scene_loads(variant, variant_name, name, shapes, emitters):
    mi = variant(variant_name)
    scene = scenes.load_scene(name)
    loaded = mi.load_dict(scenes.mitsuba_scene(scene, {"type": "perspective", "film": {"type": "hdrfilm",
                                                                                       "width": 8, "height": 8}}))
    assert len(loaded.shapes()) == shapes and len(loaded.emitters()) == emitters
    assert list(loaded.sensors()[0].film().size()) == [8, 8]  # our sensor under "sensor"


def test_uniform_scene_is_radiance_one_in_every_channel(variant):
    mi = variant("llvm_ad_rgb")
    sensor = {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
              "sampler": {"type": "independent", "sample_count": 2}}
    image = np.array(mi.render(mi.load_dict(scenes.mitsuba_scene(scenes.load_scene("uniform"), sensor))))
    np.testing.assert_allclose(image, 1.0, rtol=1e-6)


def test_room_surfaces_seen_by_the_camera_face_it(variant):
    """Every camera ray hits the outer side of a mesh (winding kept through the x mirror),
    and the crate on the viewer's left is hit at negative scene x (world +X)."""
    mi = variant("llvm_ad_rgb")
    import drjit as dr

    scene = scenes.load_scene("room")
    loaded = mi.load_dict(scenes.mitsuba_scene(scene, {"type": "perspective"}))
    cam = scene.camera
    half = cam.field_of_view[1] / 2 / cam.reference_distance
    t = np.linspace(-half, half, 96)
    tx, ty = (a.ravel().astype(np.float32) for a in np.meshgrid(t, t))
    ray = mi.Ray3f(mi.Point3f(0, 0, 0), dr.normalize(mi.Vector3f(mi.Float(tx), mi.Float(ty), 1.0)))
    si = loaded.ray_intersect(ray)
    valid = np.array(si.is_valid())
    assert valid.mean() > 0.5  # the back panel fills most of the view
    facing = np.array(dr.dot(si.n, ray.d))[valid]
    assert np.all(facing < 0)
    assert np.all(np.array(dr.dot(si.sh_frame.n, si.n))[valid] > 0.5)
    crate = next(o for o in scene.objects["objects"] if o["name"] == "crate")
    lo, hi = room.object_mesh(crate).bounds
    direction = frame.to_world(crate["center"])
    hit = loaded.ray_intersect(mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(*direction.tolist())))
    p = frame.to_world(np.array(hit.p).ravel())  # back to the scene frame
    assert np.all(p >= lo - 1e-4) and np.all(p <= hi + 1e-4)


def test_ranging_file_points_to_its_own_command():
    with pytest.raises(FocalstackError, match="use 'focalstack range ranging'"):
        scenes.load_scene("ranging")
