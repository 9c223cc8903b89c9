"""The Python API a notebook meets: the top-level names, short reprs, pictures of stacks and light fields."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
from PIL import Image

import focalstack
from focalstack.camera import Camera
from focalstack.files import LightField
from focalstack.lightfield.synthesis import synthesize_stack

CAMERA = Camera.from_scene({"focal_length": 0.05, "aperture_diameter": 0.004, "pixel_pitch": 20e-6,
                            "resolution": [12, 14], "views": 3, "working_range": [0.5, 3.0],
                            "planes": {"rule": "fourier", "count": 3}})


def test_every_top_level_name_resolves_and_import_stays_light():
    for name in focalstack.__all__:
        assert getattr(focalstack, name) is not None, name
    assert {"reconstruct", "score_lightfield", "refocus", "render_scene", "read_stack"} <= set(dir(focalstack))
    loaded = subprocess.run([sys.executable, "-c", "import sys, focalstack; "
                             "print(sorted(m for m in ('mitsuba', 'drjit', 'dask', 'matplotlib') if m in sys.modules))"],
                            capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "[]"


def test_reprs_are_one_short_line_and_pictures_have_the_data_shape():
    rng = np.random.default_rng(0)
    lf = LightField(rng.uniform(0.5, 1.5, (3, 3, 16, 18)) * CAMERA.open_cells[..., None, None], CAMERA, 2,
                    provenance={"render_id": "abc"})
    stack = synthesize_stack(lf)
    assert repr(lf) == "LightField(3 x 3 views of 14 x 12 px, margin 2, 1 channel, render abc)"
    assert repr(stack).startswith("FocalStack(3 planes of 14 x 12 px, 1 channel, matched grid")
    view = Image.open(io.BytesIO(lf._repr_png_()))
    assert view.size == (14, 12)  # the central view, without the margin
    sheet = Image.open(io.BytesIO(stack._repr_png_()))
    assert sheet.size == (3 * 14 + 2 * 2, 12)  # the planes side by side, 2 px apart
    # Each plane at its own white level: the dim transparent planes are as visible as the reference plane.
    pixels = np.asarray(sheet, dtype=float)
    means = [pixels[:, k * 16:k * 16 + 14].mean() for k in range(3)]
    assert min(means) > 0.7 * max(means)
