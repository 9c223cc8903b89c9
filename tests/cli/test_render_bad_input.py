"""Bad scene input to ``focalstack render``: one line naming the file, the override and the key, exit 2.

All cases fail while the scene is loaded, before Mitsuba renders anything, so no
output folder or file appears.
"""

from __future__ import annotations

import pytest

from focalstack.cli import main


@pytest.mark.parametrize("define, needle", [
    ("camera.planes=[{distance=0.06},{distance=0.055}]", "distances must be strictly increasing"),
    ("camera.planes=[{distance=0.055, transmission=1.5},{distance=0.06}]", "planes[0].transmission must be <= 1, got 1.5"),
    ("camera.planes=[{distance=0.055, transmission=0},{distance=0.06}]", "planes[0].transmission must be > 0, got 0"),
    ("camera.planes.transmission=-0.1", "planes[0].transmission must be > 0, got -0.1"),
    ('camera.planes=[{distance="a"},{distance=0.06}]', "planes[0].distance must be a finite number, got 'a'"),
    ('camera.planes=[{distance=0.055, transmission="x"},{distance=0.06}]', "planes[0].transmission must be a finite number, got 'x'"),
    ("camera.planes.count=0", "number of planes must be a positive integer"),
    ("render.spp=0", "render.spp must be a positive integer"),
])
def test_bad_overrides_are_one_line(tmp_path, capfd, define, needle):
    out = tmp_path / "render"
    status = main(["render", "disks", "--out", str(out), "-D", define, "--quiet"])
    lines = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"focalstack: error: disks.toml with -D {define}: ") and needle in lines[0], lines[0]
    assert not out.exists()


def test_malformed_scene_file_is_one_line(tmp_path, capfd):
    scene = tmp_path / "broken.toml"
    scene.write_text("[scene\nbuilder = ")
    assert main(["render", str(scene), "--out", str(tmp_path / "render")]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "broken.toml: malformed TOML" in lines[0], lines
    assert not (tmp_path / "render").exists()


@pytest.mark.parametrize("option, define", [(["--spp", "8"], "render.spp=16"), (["--seed", "3"], "render.seed=4"),
                                            (["--grid", "matched"], "render.grid=physical")])
def test_an_option_contradicting_a_define_is_refused(tmp_path, capfd, option, define):
    """The option used to win silently over the -D; the contradiction is named instead."""
    out = tmp_path / "render"
    status = main(["render", "disks", "--out", str(out), *option, "-D", define, "--quiet"])
    lines = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1, lines
    assert f"{option[0]} {option[1]} and -D {define} both set {define.split('=')[0]}" in lines[0], lines[0]
    assert not out.exists()


def test_define_errors_list_only_what_the_user_typed(tmp_path, capfd):
    out = tmp_path / "render"
    status = main(["render", "disks", "--out", str(out), "--spp", "8", "--seed", "3", "--grid", "matched",
                   "-D", "camera.planes.count=0", "--quiet"])
    lines = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1, lines
    assert lines[0].startswith("focalstack: error: disks.toml with -D camera.planes.count=0: "), lines[0]
    # a bad option value next to a good -D is not blamed on the -D
    status = main(["render", "disks", "--out", str(out), "--variant", "scalar_rgb", "-D", "render.margin=2",
                   "--quiet"])
    lines = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and lines[0].startswith("focalstack: error: disks.toml: render.variant")
    assert not out.exists()


@pytest.mark.parametrize("args, needles", [
    (["--views", "300"], ["300 x 300 views", "EXR channels, more than the 32767", "--no-lightfield"]),
    (["--views", "3e2"], ["300 x 300 views"]),
    (["--spp", "1e9"], ["rendering 1000000000 spp", "days, over the limit", "smaller --spp"]),  # the stack alone
    (["--spp", "1.5"], ["expected auto, scene or a positive integer, got '1.5'"]),
    (["--resolution", "100000"], ["5 planes of 100000 x 100000 px", "TB, more than 50%", "smaller --resolution"]),
    (["--resolution", "100000", "--no-lightfield"], ["5 planes of 100000 x 100000 px", "TB"]),
    (["--pilot-spp", "1e8"], ["the --spp auto pilot (2 x 100000000 spp)", "smaller --pilot-spp"]),
])
def test_sizes_are_refused_before_rendering(tmp_path, capfd, args, needles):
    """Estimated memory, EXR channels or time beyond the limits: one line with the estimate, nothing written."""
    out = tmp_path / "render"
    status = main(["render", "disks", "--out", str(out), "--quiet", *args])
    lines = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and lines[0].startswith("focalstack: error: "), lines
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out.exists()
