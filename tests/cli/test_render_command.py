"""``focalstack render`` and the pipeline behind it, on tiny versions of the shipped scenes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_camera

from focalstack.cli import main
from focalstack.cli.render import stack_sheet_figure, write_previews
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField, read_lightfield, read_stack
from focalstack.render import pipeline

TINY = ["--resolution", "16", "--views", "3", "--quiet"]


def run(capsys, *args):
    status = main(["render", *args])
    out, err = capsys.readouterr()
    return status, out, err


def test_uniform_scene_files_hold_the_weights_and_unit_radiance(tmp_path, capsys, mi):
    status, out, _ = run(capsys, "uniform", "--out", str(tmp_path), *TINY)
    assert status == 0, out
    stack, light_field = read_stack(tmp_path / "stack.exr"), read_lightfield(tmp_path / "lightfield.exr")
    assert np.allclose(stack.data, stack.camera.weights[:, None, None], rtol=1e-6)
    assert np.allclose(light_field.data[light_field.camera.open_cells], 1.0, rtol=1e-6)
    assert light_field.margin == light_field.data.shape[2] // 2 - 8 > 0
    made = stack.provenance
    for key in ("scene", "spp", "seed", "variant", "mitsuba", "drjit", "render_seconds", "passes"):
        assert key in made and key in light_field.provenance
    assert made["scene"] == "uniform" and made["variant"] == "llvm_ad_mono"
    for name in ("stack_sheet.png", "central_view.png", "lightfield_sheet.png", "previews/plane04.png"):
        assert (tmp_path / name).is_file()
    assert "stack: 5 planes of 16 x 16 px in" in out


def test_same_seed_same_files_other_seed_only_noise(tmp_path, capsys, mi):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        status, out, _ = run(capsys, "disks", "--out", str(tmp_path / name), "--spp", "8", "--seed", str(seed),
                             *TINY)
        assert status == 0, out
        runs[name] = (read_stack(tmp_path / name / "stack.exr").data,
                      read_lightfield(tmp_path / name / "lightfield.exr").data)
    for first, again, other in zip(runs["a"], runs["b"], runs["c"]):
        assert np.array_equal(first, again)
        difference = (other - first).astype(np.float64)
        assert np.abs(difference).max() > 0
        assert abs(difference.mean()) < 4 * difference.std() / np.sqrt(difference.size)


def test_rgb_variant_writes_colour_files(tmp_path, capsys, mi):
    status, out, _ = run(capsys, "uniform", "--out", str(tmp_path), "--variant", "llvm_ad_rgb", "--no-lightfield",
                         *TINY)
    assert status == 0, out
    stack = read_stack(tmp_path / "stack.exr")
    assert stack.data.shape == (5, 16, 16, 3)
    assert np.allclose(stack.data, stack.camera.weights[:, None, None, None], rtol=1e-5)
    assert not (tmp_path / "lightfield.exr").exists()


def test_auto_views_meet_the_shear_bound_and_are_recorded(tmp_path, capsys, mi):
    from focalstack.design.sampling import MAX_SHEAR_PX

    status, out, _ = run(capsys, "uniform", "--out", str(tmp_path), "--resolution", "16", "--spp", "1", "--quiet")
    assert status == 0, out
    light_field = read_lightfield(tmp_path / "lightfield.exr")
    cam = light_field.camera
    shears = np.concatenate([cam.shears, cam.reference_distance / (1 / (1 / cam.focal_length - 1 / np.array(
        cam.working_range))) - 1])
    largest = np.abs(shears).max() * cam.du / cam.pixel_pitch
    n = cam.views[0]
    assert largest <= MAX_SHEAR_PX < np.abs(shears).max() * cam.aperture_diameter / (n - 2) / cam.pixel_pitch
    assert n % 2 == 1 and cam.views == (n, n) and n != 11  # the scene file's 11 views are not what it needs
    for made in (light_field.provenance, read_stack(tmp_path / "stack.exr").provenance):
        assert made["sampling"]["rule"] == "auto" and made["sampling"]["views"] == n
        assert made["sampling"]["max_shear_px"] == pytest.approx(largest)
        assert made["sampling"]["spp"] == 1 and made["sampling"]["spp_rule"] == "--spp"
    assert f"views {n} x {n}: largest shear {largest:.3g} px per view cell" in out


def test_auto_views_stay_within_the_light_field_budget():
    from conftest import make_camera

    from focalstack.cli.render import auto_views

    cam = make_camera((0.0505, 0.0515), diameter=0.02, resolution=32)
    free, _, record = auto_views(cam, 4)
    assert record["views_for_bound"] == free and record["max_shear_px"] <= 1.0
    budget = cam.with_grid(views=(free - 2, free - 2)).n_open * 40**2  # room for two counts fewer
    n, reason, capped = auto_views(cam, 4, max_pixels=budget)
    assert n == free - 2 and capped["max_shear_px"] > 1.0 and f"needs {free} x {free}" in reason


@pytest.mark.parametrize("views, rule, expected", [("5", "fixed", 5), ("scene", "scene", 11)])
def test_explicit_views_override_the_automatic_choice(tmp_path, capsys, mi, views, rule, expected):
    status, out, _ = run(capsys, "uniform", "--out", str(tmp_path), "--resolution", "8", "--views", views,
                         "--spp", "1", "--no-lightfield", "--quiet")
    assert status == 0, out
    stack = read_stack(tmp_path / "stack.exr")
    assert stack.camera.views == (expected, expected)
    assert stack.provenance["sampling"]["rule"] == rule and stack.provenance["sampling"]["views"] == expected


@pytest.mark.parametrize("define, expected", [("camera.views=7", 7), ("camera.du=0.0005", 11)])
def test_view_grid_override_implies_views_scene(tmp_path, capsys, mi, define, expected):
    status, out, _ = run(capsys, "uniform", "--out", str(tmp_path), "--resolution", "8", "-D", define, "--spp", "1",
                         "--no-lightfield", "--quiet")
    assert status == 0, out
    stack = read_stack(tmp_path / "stack.exr")
    assert stack.camera.views == (expected, expected)  # uniform.toml: 11 views
    if define.startswith("camera.du"):
        assert stack.camera.du == pytest.approx(0.0005)  # not D / 11 = 0.545 mm
    assert stack.provenance["sampling"]["rule"] == "scene"
    assert f"-D {define} sets the view grid: --views scene" in out


def test_view_grid_override_with_fixed_views_fails_in_one_line(tmp_path, capsys):
    status, _, err = run(capsys, "uniform", "--out", str(tmp_path / "out"), "--views", "5", "-D", "camera.du=0.002",
                         "--quiet")
    assert status == 2 and err.count("\n") == 1 and "--views 5 and -D camera.du=0.002" in err
    assert not (tmp_path / "out").exists()
    from focalstack import scenes  # the library refuses it too instead of dropping the override

    with pytest.raises(FocalstackError, match="views=5 and -D camera.views=7 both set the view grid"):
        scenes.load_scene("uniform", ["camera.views=7"], views=5)


def test_out_under_a_file_fails_before_rendering(tmp_path, capsys, monkeypatch):
    from focalstack.render import pipeline as rendering

    monkeypatch.setattr(rendering, "render_scene", lambda *a, **k: pytest.fail("rendered before checking --out"))
    (tmp_path / "file").write_text("")
    status, out, err = run(capsys, "uniform", "--out", str(tmp_path / "file" / "out"), *TINY)
    assert status == 2 and err.count("\n") == 1 and "is a file, not a folder" in err


def test_bad_views_fail_in_one_line(tmp_path, capsys):
    status, _, err = run(capsys, "uniform", "--out", str(tmp_path / "out"), "--views", "many", "--quiet")
    assert status == 2 and "--views" in err and "auto, scene or a positive integer" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, words", [
    (["nowhere"], "unknown scene 'nowhere'"),
    (["uniform", "-D", "render.colour=1"], "colour"),
    (["uniform", "--variant", "scalar_rgb"], "scalar_rgb"),
    (["uniform", "--spp", "0"], "--spp"),
])
def test_bad_input_fails_in_one_line_and_writes_nothing(tmp_path, capsys, args, words):
    status, out, err = run(capsys, *args, "--out", str(tmp_path / "out"), *TINY)
    assert status == 2
    assert words in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("pixels, spp", [(10, 1), (1000, 64), (1000, 40_000), (114_005, 160), (3_000_000, 64),
                                         (20_000_000, 7)])
def test_pass_plan_covers_spp_in_powers_of_two_within_the_sample_budget(pixels, spp):
    plan = pipeline.pass_plan(pixels, spp)
    assert sum(plan) == spp
    assert all(n & (n - 1) == 0 for n in plan)  # a power of two divides the LLVM block: no pixel straddles two
    assert max(plan) <= pipeline.LLVM_BLOCK_SIZE
    assert max(plan) * pixels <= pipeline.MAX_SAMPLES_PER_PASS or max(plan) == 1
    fits = max(1, pipeline.MAX_SAMPLES_PER_PASS // pixels)  # samples per pixel one pass can hold
    cap = min(fits, pipeline.LLVM_BLOCK_SIZE)
    assert len(plan) <= -(-spp // cap) + cap.bit_length()  # few passes: full ones, then one per binary digit


def test_llvm_block_size_is_dr_jits():
    """The determinism of the pass plan rests on Dr.Jit's LLVM work-block size; ask the library for it."""
    import ctypes
    import os

    import drjit
    core = ctypes.CDLL(os.path.join(os.path.dirname(drjit.__file__), "libdrjit-core.so"))
    try:
        block_size = getattr(core, "_Z19jit_llvm_block_sizev")  # C++ symbol jit_llvm_block_size()
    except AttributeError:
        pytest.skip("this Dr.Jit build does not export jit_llvm_block_size")
    block_size.restype = ctypes.c_uint32
    assert block_size() == pipeline.LLVM_BLOCK_SIZE


@pytest.mark.parametrize("spp", [160, 1000])
def test_same_seed_same_pixels_at_high_spp(mi, spp):
    """Not a power of two: before the power-of-two passes, 160 spp differed by ~1e-6 between runs."""
    from focalstack import scenes

    scene = scenes.load_scene("disks", [f"render.spp={spp}"], resolution=16, views=3)
    first, again = (pipeline.render_scene(scene, lightfield=False).stack for _ in range(2))
    assert first.provenance["passes"] == pipeline.pass_plan(5 * 16 * 16, spp)
    assert np.array_equal(first.data, again.data)


def test_pass_seeds_are_distinct_per_stream_and_pass():
    seeds = {pipeline.pass_seed(seed, stream, k) for seed in range(3) for stream in range(2) for k in range(50)}
    assert len(seeds) == 300


# ---------------------------------------------------------------------- --spp auto (pilot renders)
def plane_noise(a, b):
    """Relative rms noise of each plane from two independent renders: sqrt(<d^2>/2) / <mean signal>."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    return np.sqrt(((a - b) ** 2).mean(axis=(1, 2)) / 2) / ((a + b) / 2).mean(axis=(1, 2))


def test_auto_spp_meets_the_noise_target_and_is_recorded(tmp_path, capsys, mi):
    target, small = 0.1, ["--resolution", "16", "--views", "3", "--no-lightfield", "--quiet"]
    status, out, _ = run(capsys, "disks", "--out", str(tmp_path / "a"), "--noise-target", str(target), "--seed", "1",
                         *small)
    assert status == 0, out
    first = read_stack(tmp_path / "a" / "stack.exr")
    sampling = first.provenance["sampling"]
    spp = sampling["spp"]
    assert sampling["spp_rule"] == "auto" and first.provenance["spp"] == spp and sampling["noise_target"] == target
    assert len(sampling["pilot_noise"]) == 5 and sampling["pilot_spp"] == 4 and spp < sampling["spp_cap"]
    # The chosen count is the fewest spp whose predicted worst-plane noise (the pilot's, falling as
    # 1/sqrt(spp) from 4 spp) meets the target.
    worst = max(sampling["pilot_noise"])
    assert worst * np.sqrt(4 / spp) <= target * (1 + 1e-12) < worst * np.sqrt(4 / (spp - 1))
    assert sampling["predicted_noise"] == pytest.approx(target, rel=0.05)
    assert f"spp {spp}: pilot 2 x 4 spp in" in out
    # A second, independent render at that spp measures the noise actually reached.
    status, out, _ = run(capsys, "disks", "--out", str(tmp_path / "b"), "--spp", str(spp), "--seed", "2", *small)
    assert status == 0, out
    achieved = plane_noise(first.data, read_stack(tmp_path / "b" / "stack.exr").data).max()
    assert 0.75 * target < achieved < 1.25 * target  # within the sampling error of two 256-pixel estimates


@pytest.mark.parametrize("args, spp, rule", [(["--spp", "3"], 3, "--spp"), (["--spp", "scene"], 4, "scene file"),
                                             (["-D", "render.spp=5"], 5, "scene file"), ([], 1, "auto")])
def test_explicit_spp_overrides_the_automatic_choice(tmp_path, capsys, mi, args, spp, rule):
    status, out, _ = run(capsys, "uniform", "--out", str(tmp_path), "--resolution", "8", "--views", "3",
                         "--no-lightfield", "--quiet", *args)
    assert status == 0, out
    made = read_stack(tmp_path / "stack.exr").provenance
    assert made["spp"] == spp and made["sampling"]["spp"] == spp and made["sampling"]["spp_rule"] == rule
    assert ("pilot_noise" in made["sampling"]) == (rule == "auto")
    if rule == "auto":  # every ray of the uniform scene sees radiance 1: no noise, one sample suffices
        assert made["sampling"]["pilot_noise"] == [0.0] * 5
    assert ("-D render.spp sets the samples per pixel: --spp scene" in out) == (args[:1] == ["-D"])


def test_spp_for_noise_scales_the_worst_plane_and_caps():
    from focalstack.design.sampling import spp_for_noise

    assert spp_for_noise([0.05, 0.2, 0.1], 4, 0.1) == (16, 16)  # (0.2 / 0.1)^2 x 4
    assert spp_for_noise([0.2], 4, 0.01, max_spp=100) == (100, 1600)
    assert spp_for_noise([0.0, 0.0], 8, 0.01) == (1, 1)
    for bad, words in (([0.1], "noise_target"), ([np.nan], "finite"), ([-0.1], "non-negative")):
        with pytest.raises(FocalstackError, match=words):
            spp_for_noise(bad, 4, 0.0 if words == "noise_target" else 0.01)


def test_black_pilot_fails_in_one_line(tmp_path, capsys, mi):
    status, _, err = run(capsys, "disks", "--out", str(tmp_path / "out"), "-D", "disks.0.radiance=[0.0, 0.0]",
                         "-D", "disks.1.radiance=[0.0, 0.0]", *TINY)
    assert status == 2 and err.count("\n") == 1 and "pilot render is black" in err


# ---------------------------------------------------------------------- one set of files per render
def folder_state(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_render_is_one_set_with_one_render_id(tmp_path, capsys, mi):
    args = ["uniform", "--out", str(tmp_path), "--spp", "1", *TINY]
    assert run(capsys, *args)[0] == 0
    first = read_stack(tmp_path / "stack.exr").provenance["render_id"]
    assert read_lightfield(tmp_path / "lightfield.exr").provenance["render_id"] == first
    assert run(capsys, *args)[0] == 0
    again = read_stack(tmp_path / "stack.exr").provenance["render_id"]
    assert again != first and read_lightfield(tmp_path / "lightfield.exr").provenance["render_id"] == again
    assert not [p for p in tmp_path.rglob(".*")]  # no stage or temporary left
    # a stack-only render replaces the whole set: no light field of the old render stays beside it
    assert run(capsys, *args, "--no-lightfield")[0] == 0
    assert not (tmp_path / "lightfield.exr").exists() and not (tmp_path / "central_view.png").exists()
    assert (tmp_path / "stack.exr").is_file() and (tmp_path / "stack_sheet.png").is_file()


def test_a_render_failing_while_writing_leaves_the_old_set(tmp_path, capsys, mi, monkeypatch):
    from focalstack.cli import render as commands

    args = ["uniform", "--out", str(tmp_path), "--spp", "1", *TINY]
    assert run(capsys, *args)[0] == 0
    before = folder_state(tmp_path)

    def fail(out, stack, lightfield):  # after stack.exr and lightfield.exr of the new render are written
        assert (out / "stack.exr").is_file() and (out / "lightfield.exr").is_file()
        raise FocalstackError(f"cannot write {out / 'stack_sheet.png'}: No space left on device")

    monkeypatch.setattr(commands, "write_previews", fail)
    status, out, err = run(capsys, *args, "--seed", "5")
    assert status == 2 and err.count("\n") == 1
    assert f"cannot write {tmp_path / 'stack_sheet.png'}" in err and ".tmp" not in err  # the user's path
    assert folder_state(tmp_path) == before  # the old set, whole, and nothing hidden beside it


def test_previews_label_every_plane_and_place_every_view(tmp_path):
    """The contact sheets of a render (built here from a hand-made stack and light field: no render)."""
    camera = make_camera((0.0505, 0.0515, 0.053), resolution=10, views=3)
    rng = np.random.default_rng(2)
    stack = FocalStack(rng.uniform(0, 1, (3, 10, 10)) * camera.weights[:, None, None], camera)
    views = rng.uniform(0.5, 1, (3, 3, 14, 14)) * camera.open_cells[:, :, None, None]
    written = write_previews(tmp_path, stack, LightField(views, camera, 2))
    for name in ("stack_sheet.png", "lightfield_sheet.png", "central_view.png", "previews/plane02.png"):
        assert (tmp_path / name) in written and (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    fig = stack_sheet_figure(stack.data / camera.weights[:, None, None], camera)
    titles = [ax.get_title() for ax in fig.axes if ax.get_images()]
    assert titles == [f"plane {k + 1}\nF = {d * 1e3:.3f} mm, w = {w:.3g}"
                      for k, (d, w) in enumerate(zip(camera.plane_distances, camera.weights))]
    assert "S_i / w_i" in fig.get_suptitle()


def test_render_writes_the_depth_truth_in_its_set_and_depth_scores_against_it(tmp_path, capsys, mi):
    """depth.exr: one render id with the stack, the disks' distances, +inf on the black background."""
    import json

    from focalstack.files import read_depth_truth

    status, out, _ = run(capsys, "disks", "--out", str(tmp_path), "--spp", "4", "--lightfield-spp", "4",
                         "--resolution", "24", "--views", "3", "--quiet")
    assert status == 0, out
    truth = read_depth_truth(tmp_path / "depth.exr")
    assert truth.provenance["render_id"] == read_stack(tmp_path / "stack.exr").provenance["render_id"]
    finite = np.unique(np.round(truth.depth[truth.valid], 5))
    assert finite.tolist() == [0.467, 0.6481] and 0.2 < truth.valid.mean() < 0.8
    assert "depth truth: central view, one ray per pixel" in out
    assert main(["depth", str(tmp_path / "lightfield.exr"), "-o", str(tmp_path / "est"), "--truth",
                 str(tmp_path / "depth.exr"), "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)["scores"]
    assert scores["valid_pixels"] == int(truth.valid.sum()) and 0 <= scores["badpix"]["0.07"] <= 1
