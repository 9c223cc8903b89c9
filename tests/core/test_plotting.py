"""The figure helpers of ``focalstack.plotting``: what each figure draws, read back from the Figure."""

import io

import numpy as np
import pytest
from conftest import make_camera
from PIL import Image

from focalstack.files import png_bytes
from focalstack.placement import place_planes
from focalstack.plotting import (
    FLOOR_LABEL,
    OBJECTS_LABEL,
    labelled_sheet,
    mark_objects,
    mark_truth_floor,
    new_figure,
    object_depths,
    placement_figure,
    plane_labels,
    sector_extent,
    srgb8,
    view_sheet,
)


@pytest.mark.parametrize("rule", ["fourier", "uniform"])
@pytest.mark.parametrize("near, far, n", [(0.3, 3.0, 5), (1.97, 2.56, 5), (0.06, float("inf"), 3)])
def test_placement_sector_panel_is_fitted_to_the_sector(near, far, n, rule):
    placement = place_planes(0.05, near, far, n, rule=rule)
    # The extent of the double wedge and the slices on the unit circle, from the angles directly.
    angles = np.r_[np.linspace(*placement.sector, 1001), placement.angles]
    u_ext, x_ext = np.abs(np.cos(angles)).max(), np.abs(np.sin(angles)).max()
    full = placement_figure(placement).axes[0]
    for (low, high), extent in ((full.get_xlim(), u_ext), (full.get_ylim(), x_ext)):
        assert low == pytest.approx(-high)
        assert extent * (1 - 1e-6) <= high <= 1.5 * max(extent, 1e-3)  # everything inside, little empty space
    assert sector_extent(placement)[0][1] == pytest.approx(u_ext, rel=1e-4)


def test_demo_placement_panel_zooms_in_on_the_narrow_sector():
    """The demo's sector spans about +-0.15 in w_u: the panel no longer shows +-1.1 of it."""
    full = placement_figure(place_planes(0.05, 0.3, 3.0, 5)).axes[0]
    assert full.get_xlim()[1] < 0.25 and full.get_ylim()[1] > 1.0
    assert "stretched" in full.get_xlabel()


def test_srgb8_is_what_the_png_previews_hold():
    image = np.random.default_rng(0).uniform(0, 2, (7, 9))
    decoded = np.asarray(Image.open(io.BytesIO(png_bytes(image, white=1.5))))
    assert np.array_equal(srgb8(image, 1.5), decoded)


def test_labelled_sheet_titles_every_plane_and_shows_its_pixels():
    camera = make_camera((0.0505, 0.0515, 0.053), resolution=12)
    planes = np.random.default_rng(1).uniform(0, 1, (camera.n_planes, 12, 12))
    labels = plane_labels(camera)
    assert labels[0].startswith("plane 1: F = 50.500 mm, w = ") and labels[-1].startswith("plane 3: F = 53.000 mm")
    assert labels[-1].endswith(f"w = {camera.weights[-1]:.3g}")
    fig = labelled_sheet(planes, labels, white=1.0)
    shown = [ax for ax in fig.axes if ax.get_images()]
    assert len(shown) == camera.n_planes
    for k, ax in enumerate(shown):
        name, rest = labels[k].split(": ")
        assert ax.get_title() == f"{name}\n{rest}"
        assert np.array_equal(ax.get_images()[0].get_array(), srgb8(planes[k], 1.0))
    with pytest.raises(ValueError, match="as many labels"):
        labelled_sheet(planes, labels[:2])


def test_view_sheet_labels_view_columns_and_rows():
    views = np.ones((5, 5, 8, 10))
    views[0, 0] = 0.0
    ax = view_sheet(views, white=1.0).axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "1", "2", "3", "4"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["0", "1", "2", "3", "4"]
    assert ax.get_xticks()[1] - ax.get_xticks()[0] == 12 and ax.get_yticks()[1] - ax.get_yticks()[0] == 10
    assert "view column" in ax.get_xlabel() and "view row" in ax.get_ylabel()


DISKS_SOURCE = {"scene": {"builder": "disks"},
                "disks": [{"name": "back", "distance": 0.6481}, {"name": "front", "distance": 0.467}]}


@pytest.mark.parametrize("record, expected", [
    ({"scene_source": DISKS_SOURCE}, [("front", 0.467), ("back", 0.6481)]),
    ({"scene_source": {"objects": [{"name": "table", "center": [0.0, -0.25, 2.26]}, {"center": [0, 0, 2.0]}]}},
     [("objects[1]", 2.0), ("table", 2.26)]),
    ({"scene": "disks"}, []),                              # no scene source recorded: nothing guessed
    ({"scene_source": {"disks": [{"name": "x", "distance": "far"}, 3]}}, []),
    (None, []),
])
def test_object_depths_come_from_the_recorded_scene_only(record, expected):
    assert object_depths(record) == expected


def test_floor_line_and_object_rug():
    fig = new_figure()
    ax = fig.add_subplot()
    ax.plot([400, 700], [0.1, 0.2])
    mark_truth_floor(ax, 0.004, limited_factor=4.0)
    top = mark_objects(ax, [("front", 0.467), ("back", 0.6481), ("far", 2.0)], span=(0.4, 0.7))
    floor = [line for line in ax.get_lines() if line.get_label().startswith(FLOOR_LABEL)]
    assert len(floor) == 1 and np.allclose(floor[0].get_ydata(), 0.004) and floor[0].get_linestyle() == "--"
    band = [p for p in ax.patches if "limited by the truth" in p.get_label()]
    assert len(band) == 1 and band[0].get_y() == 0 and band[0].get_height() == pytest.approx(0.016)  # 4 x floor
    rug = [line for line in ax.get_lines() if line.get_color() == "tab:green"]
    assert [line.get_xdata()[0] for line in rug] == pytest.approx([467.0, 648.1])
    assert rug[0].get_label() == OBJECTS_LABEL
    assert list(top.get_xticks()) == pytest.approx([467.0, 648.1])  # named along the top; "far" is off the span
    assert [t.get_text() for t in top.get_xticklabels()] == ["front", "back"] and top in ax.child_axes


def test_unknown_floor_and_objects_draw_nothing():
    fig = new_figure()
    ax = fig.add_subplot()
    mark_truth_floor(ax, None, limited_factor=4.0)
    assert mark_objects(ax, [("far", 2.0)], span=(0.4, 0.7)) is None
    assert not ax.get_lines() and not ax.patches and not ax.child_axes
