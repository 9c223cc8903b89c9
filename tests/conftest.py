"""Shared set-up: one Mitsuba variant per session, tiny hand-made scenes, and importable test modules.

Mitsuba's JIT compilation dominates the run time, so every test renders a few
thousand pixels at low sample counts and shares the variant set-up.

The folders of ``tests/`` mirror the packages, and a test module may build on another's
fixtures and data (``from test_products import planar_lightfield``): every folder is on
``sys.path``, and test module names are unique across folders. This is the only
``conftest.py``: test modules import it by name (``from conftest import VARIANT``), and a
second one in a sub-folder would shadow it for the whole session.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from focalstack import render
from focalstack.camera import Camera, Plane

VARIANT = "llvm_ad_mono"

for _folder in sorted(Path(__file__).parent.iterdir()):
    if _folder.is_dir() and not _folder.name.startswith((".", "_")) and str(_folder) not in sys.path:
        sys.path.append(str(_folder))


@pytest.fixture
def mi():
    """Mitsuba with the test variant set and both sensor plugins registered.

    Set again for every test (cheap once registered), since other tests switch variants.
    """
    render.set_variant(VARIANT)
    import mitsuba

    return mitsuba


@pytest.fixture
def drjit_threads():
    """Sweeps of rendering tasks pin Dr.Jit's thread pool; give the other tests theirs back."""
    from focalstack.render.llvm import configure

    configure()  # before Dr.Jit loads
    import drjit as dr

    before = dr.thread_count()
    yield
    dr.set_thread_count(before)


def make_camera(distances=(0.0515,), *, diameter=0.01, pitch=20e-6, resolution=32, views=5) -> Camera:
    """A small camera: graphene planes in front of an opaque last plane."""
    planes = [Plane.graphene(d) for d in distances[:-1]] + [Plane.opaque(distances[-1])]
    return Camera(0.05, diameter, pitch, (resolution, resolution), tuple(planes), (views, views))


def facing_lens(mi, centre_right_up_z, half_size, radiance):
    """A square area emitter facing the lens; the centre is given as seen from behind the camera.

    The scene frame ``(x right, y up, z)`` maps to Mitsuba's world ``(-x, y, z)``, and a
    ``rectangle`` faces +z, so it is turned around to face the lens at the origin.
    """
    x, y, z = centre_right_up_z
    to_world = (mi.ScalarTransform4f().translate([-x, y, z]).rotate([0, 1, 0], 180)
                .scale([half_size, half_size, 1]))
    return {"type": "rectangle", "to_world": to_world,
            "emitter": {"type": "area", "radiance": radiance}, "bsdf": {"type": "diffuse",
                                                                        "reflectance": 0.0}}


def checker(mi, n=8):
    """A bitmap texture of ``n x n`` squares with values 0.5 and 2 (nearest-neighbour)."""
    tile = 0.5 + 1.5 * ((np.add.outer(np.arange(n), np.arange(n)) % 2) == 0)
    return {"type": "bitmap", "bitmap": mi.Bitmap(tile[..., None].astype(np.float32)), "raw": True,
            "filter_type": "nearest"}


def scene_dict(sensor, *shapes, background=None):
    """A scene with a direct-lighting integrator around ``sensor``."""
    scene = {"type": "scene", "integrator": {"type": "direct"}, "sensor": sensor}
    for i, shape in enumerate(shapes):
        scene[f"shape{i}"] = shape
    if background is not None:
        scene["background"] = {"type": "constant", "radiance": background}
    return scene
