"""Limits and edge cases of issue 11: sizes checked before work, round-off, constant scenes, HCI imports.

Every refusal is one line ``focalstack: error: ...`` with exit status 2 that names
the estimate or the value, and leaves no file behind; the cases that must work are
checked against properties computed independently of the code under test.
"""

from __future__ import annotations

import json

import numpy as np
import OpenEXR
import pytest
from test_bad_input import assert_one_line_error, run
from test_hci import write_benchmark

from focalstack import limits
from focalstack.camera import Camera
from focalstack.cli import main
from focalstack.cli.params import Count
from focalstack.errors import FocalstackError
from focalstack.files import LightField, read_lightfield, read_stack, write_lightfield
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.noise import ROUND_OFF, NoiseModel, nonnegative_signal
from focalstack.placement import near_for_reference, object_distance, place_planes

CAMERA = Camera.from_scene({"focal_length": 0.05, "aperture_diameter": 0.004, "pixel_pitch": 20e-6,
                            "resolution": [12, 14], "views": 3, "working_range": [0.5, 3.0],
                            "planes": {"rule": "fourier", "count": 3}})
PHOTONS = 1000.0




def files_under(folder):
    return sorted(p.name for p in folder.rglob("*") if p.is_file())


def dark_surround(tmp_path, *, low=0.0):
    """A light field with exact zeros around a bright patch (as a rendered disks scene has)."""
    rng = np.random.default_rng(0)
    data = np.full((*CAMERA.views, 16, 18), low)
    data[..., 4:9, 5:11] = rng.uniform(0.5, 1.5, (*CAMERA.views, 5, 6))
    lf = LightField(data * CAMERA.open_cells[..., None, None], CAMERA, 2)
    path = tmp_path / "lf.exr"
    write_lightfield(path, lf)
    return path, lf


# ---------------------------------------------------------------------- fault 1: round-off negatives
def test_synth_with_photons_on_exact_zeros(tmp_path, capfd):
    """The FFT model leaves -1e-16 beside exact zeros; shot noise must treat them as zero."""
    path, lf = dark_surround(tmp_path)
    clean = synthesize_stack(read_lightfield(path)).data
    assert clean.min() < 0 and clean.min() > -ROUND_OFF * clean.max()  # the round-off the fault is about
    status, out, err = run(["synth", path, "-o", tmp_path / "noisy.exr", "--photons", PHOTONS], capfd)
    assert status == 0, err
    noisy = read_stack(tmp_path / "noisy.exr").data.astype(np.float64)
    electrons = noisy * PHOTONS
    # Poisson counts: whole, non-negative numbers of electrons (float32 storage keeps them exact here).
    np.testing.assert_allclose(electrons, np.round(electrons), atol=1e-3)
    assert electrons.min() >= 0
    # A pixel whose expected count is zero to round-off (at most 1e-12 electrons) receives none.
    assert (electrons[np.abs(clean) * PHOTONS < 1e-12] == 0).all()


def test_real_negatives_are_refused_naming_the_file(tmp_path, capfd):
    path, _ = dark_surround(tmp_path, low=-0.05)
    out = tmp_path / "out"
    status, stdout, err = run(["synth", path, "-o", out / "noisy.exr", "--photons", PHOTONS], capfd)
    assert_one_line_error(status, stdout, err, str(path), "negative value", "leave out --photons")
    assert not out.exists()


def test_nonnegative_signal_threshold():
    signal = np.array([2.0, 0.0, -1e-12, 1.0])
    np.testing.assert_array_equal(nonnegative_signal(signal, "s"), [2.0, 0.0, 0.0, 1.0])
    with pytest.raises(FocalstackError, match="s has 1 negative value"):
        nonnegative_signal(np.array([2.0, -1e-6]), "s")
    with pytest.raises(FocalstackError, match="NaN or infinite"):
        nonnegative_signal(np.array([np.inf]), "s")


def test_synth_with_photons_on_a_rendered_disks_light_field(tmp_path, capfd):
    import mitsuba  # noqa: F401 (a dependency of this test: a broken install fails)
    assert main(["render", "disks", "--resolution", "32", "--views", "3", "--spp", "4", "--out",
                 str(tmp_path / "r"), "--quiet"]) == 0
    capfd.readouterr()
    clean = synthesize_stack(read_lightfield(tmp_path / "r" / "lightfield.exr")).data
    assert clean.min() < 0  # the rendered disks' black background gives round-off negatives
    status, out, err = run(["synth", tmp_path / "r" / "lightfield.exr", "-o", tmp_path / "n.exr", "--photons",
                            PHOTONS], capfd)
    assert status == 0, err
    electrons = read_stack(tmp_path / "n.exr").data.astype(np.float64) * PHOTONS
    np.testing.assert_allclose(electrons, np.round(electrons), atol=1e-3)


# ---------------------------------------------------------------------- fault 2: sizes before work
def test_count_option_reads_exponent_notation():
    count = Count()
    assert count.convert("1e9", None, None) == 10**9 and count.convert("12", None, None) == 12
    for bad in ("1.5", "abc", "0", "inf"):
        with pytest.raises(Exception, match="whole number|at least 1"):
            count.convert(bad, None, None)


def test_memory_and_time_checks_state_the_estimate(monkeypatch):
    monkeypatch.setattr(limits, "available_memory", lambda: 10**9)
    limits.check_memory(0.4e9, "x", "y")
    with pytest.raises(FocalstackError, match=r"the cube needs about 2 GB, more than 50% of the 1 GB of memory "
                                              r"available: shrink it"):
        limits.check_memory(2e9, "the cube", "shrink it")
    monkeypatch.setenv(limits.MAX_HOURS_ENV, "1")
    limits.check_time(3599.0, "x", "y")
    with pytest.raises(FocalstackError, match=r"at least 2 hours, over the limit of 60 minutes: wait less \(or set"):
        limits.check_time(7200.0, "the job", "wait less")
    monkeypatch.setenv(limits.MAX_HOURS_ENV, "soon")
    with pytest.raises(FocalstackError, match="FOCALSTACK_MAX_HOURS='soon' must be a positive number"):
        limits.time_limit()


@pytest.fixture(scope="module")
def stack_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("limits")
    lf = LightField(np.random.default_rng(1).uniform(0.5, 1.5, (*CAMERA.views, 16, 18))
                    * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(d / "lf.exr", lf)
    assert main(["synth", str(d / "lf.exr"), "-o", str(d / "stack.exr")]) == 0
    return d


@pytest.mark.parametrize("args, needles", [
    (["recon", "{stack}", "-o", "{out}/l.exr", "--views", "100000"], ["100000 x 100000 views", "TB", "fewer --views"]),
    (["recon", "{stack}", "-o", "{out}/l.exr", "--views", "1e5"], ["100000 x 100000 views"]),
    (["recon", "{stack}", "-o", "{out}/l.exr", "--solver", "cg", "--iterations", "1e12"],
     ["1000000000000 iteration(s)", "years", "fewer --iterations"]),
    (["recon", "{stack}", "-o", "{out}/l.exr", "--solver", "direct", "--lambda", "1e300"], ["--lambda", "at most 1e+06", "1e300"]),
    (["depth", "{lf}", "-o", "{out}/d", "--depths", "1e9"], ["1000000000 depths", "fewer --depths"]),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--photons", "1e308"], ["1e+308 photons", "smaller --photons"]),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--photons", "inf"], ["'inf' is not a finite number"]),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--photons", "1000", "--read-noise", "1e300"], ["read noise", "1e+300"]),
])
def test_absurd_sizes_are_refused_up_front(stack_file, tmp_path, capfd, args, needles):
    out = tmp_path / "out"
    status, stdout, err = run([a.format(stack=stack_file / "stack.exr", lf=stack_file / "lf.exr", out=out)
                               for a in args], capfd)
    assert_one_line_error(status, stdout, err, *needles)
    assert not out.exists()


def test_lambda_limit_is_where_the_light_field_vanishes(stack_file, tmp_path):
    """Just inside the limit the solution is ~1/lambda of the truth: the limit marks numerical zero."""
    assert main(["recon", str(stack_file / "stack.exr"), "-o", str(tmp_path / "l.exr"), "--solver", "direct", "--lambda", "1e6"]) == 0
    shrunk = read_lightfield(tmp_path / "l.exr").interior()
    truth = read_lightfield(stack_file / "lf.exr").interior()
    assert 0 < np.abs(shrunk).max() < 1e-5 * np.abs(truth).max()


def _rewrite_header(source, target, edit):
    with OpenEXR.File(str(source), separate_channels=True) as exr:
        header = dict(exr.header())
        channels = {name: np.array(ch.pixels) for name, ch in exr.channels().items()}
    meta = json.loads(header["lightfield"])
    edit(meta)
    header["lightfield"] = json.dumps(meta)
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(target))


def test_header_sizes_are_checked_before_allocating(stack_file, tmp_path, capfd):
    def huge_resolution(meta):
        meta["camera"]["resolution"] = [10**12, 10**12]

    def huge_views(meta):
        meta["camera"]["views"] = meta["views"] = [10**6, 10**6]

    for name, edit, needle in (("res.exr", huge_resolution, "the metadata says 1000000000004 x 1000000000004"),
                               ("views.exr", huge_views, "1000000 x 1000000 view grid")):
        _rewrite_header(stack_file / "lf.exr", tmp_path / name, edit)
        status, out, err = run(["score", tmp_path / name, "--truth", stack_file / "lf.exr"], capfd)
        assert_one_line_error(status, out, err, str(tmp_path / name), needle)


# ---------------------------------------------------------------------- fault 4: a constant truth
def test_constant_truth_is_scored_by_refocusing_error(tmp_path, capfd):
    """RE of 1.1 x truth is 0.1 at every depth (linearity); PSNR and SSIM are undefined, and said so."""
    truth = LightField(np.full((*CAMERA.views, 16, 18), 0.7) * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(tmp_path / "truth.exr", truth)
    write_lightfield(tmp_path / "rec.exr", LightField(1.1 * truth.data, CAMERA, 2))
    status, out, err = run(["score", tmp_path / "rec.exr", "--truth", tmp_path / "truth.exr", "--json"], capfd)
    assert status == 0, err
    result = json.loads(out)
    np.testing.assert_allclose([p["re"] for p in result["re"]], 0.1, rtol=1e-6)
    assert result["psnr"] is None and result["ssim_mean"] is None and "constant" in result["undefined"]
    status, out, err = run(["score", tmp_path / "rec.exr", "--truth", tmp_path / "truth.exr"], capfd)
    assert status == 0 and "PSNR and SSIM are undefined" in out and "max 0.1000" in out, (out, err)
    status, out, err = run(["compare", tmp_path / "rec.exr", "--truth", tmp_path / "truth.exr", "-o",
                            tmp_path / "report"], capfd)
    assert status == 0, err
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| 0.1000 | 0.1000 | n/a | n/a | n/a | n/a |" in report and "undefined" in report


# ---------------------------------------------------------------------- fault 5: HCI imports and --planes
@pytest.fixture(scope="module")
def hci_lightfield(tmp_path_factory):
    d = tmp_path_factory.mktemp("hci")
    write_benchmark(d / "scene")
    assert main(["import-hci", str(d / "scene"), "-o", str(d / "hci.exr")]) == 0
    return d / "hci.exr"


def test_plain_synth_of_an_hci_import(hci_lightfield, tmp_path, capfd):
    """The import's reference plane is focused mid-range; the default planes must still be real."""
    camera = read_lightfield(hci_lightfield).camera
    z_ref = float(object_distance(camera.focal_length, camera.reference_distance))
    assert camera.working_range[0] < z_ref < camera.working_range[1]  # the situation of the fault
    status, out, err = run(["synth", hci_lightfield, "-o", tmp_path / "s.exr"], capfd)
    assert status == 0, err
    stack = read_stack(tmp_path / "s.exr")
    distances = stack.camera.plane_distances
    assert stack.camera.n_planes == 5 and (distances > camera.focal_length).all()
    assert distances[-1] == camera.reference_distance and (np.diff(distances) > 0).all()
    # The planes are the rule's for the range they cover: they focus between its ends.
    near, far = stack.extra["synth"]["covered_range"]
    assert near < z_ref and far == camera.working_range[1]
    np.testing.assert_allclose(distances, place_planes(camera.focal_length, near, far, 5).distances, rtol=1e-9)
    assert "inside the working range" in out


def test_near_for_reference_puts_the_rule_last_plane_on_it():
    f, far, f_ref = 0.05, 3.0, 0.0512
    for rule in ("fourier", "uniform"):
        near = near_for_reference(f, far, 4, f_ref, rule=rule)
        assert f < near < float(object_distance(f, f_ref))
        assert place_planes(f, near, far, 4, rule=rule).distances[-1] == pytest.approx(f_ref, rel=1e-12)
    with pytest.raises(FocalstackError, match="focused at or beyond the far end"):
        near_for_reference(f, far, 4, 0.0505)


def test_explicit_planes_accept_ref_and_snap_to_it(hci_lightfield, tmp_path, capfd):
    f_ref = read_lightfield(hci_lightfield).camera.reference_distance
    for spec in ("0.098,ref", f"0.098,{f_ref + 1e-9!r}"):
        status, out, err = run(["synth", hci_lightfield, "-o", tmp_path / "s.exr", "--planes", spec], capfd)
        assert status == 0, (spec, err)
        distances = read_stack(tmp_path / "s.exr").camera.plane_distances
        assert distances.tolist() == [0.098, f_ref], spec  # exactly F_ref, not 1e-9 off
    status, out, err = run(["synth", hci_lightfield, "-o", tmp_path / "far.exr", "--planes", f"0.098,{f_ref * 1.001}"],
                           capfd)
    assert_one_line_error(status, out, err, "reference plane", "within 1e-06")
    assert files_under(tmp_path) == ["s.exr"]


# ---------------------------------------------------------------------- fault 6: internal errors
def test_unexpected_exception_is_one_line_with_status_2(stack_file, tmp_path, capfd, monkeypatch):
    from focalstack.lightfield import synthesis

    def broken(*args, **kwargs):
        raise RuntimeError("something broke")

    monkeypatch.delenv("FOCALSTACK_DEBUG", raising=False)
    monkeypatch.setattr(synthesis, "synthesize_stack", broken)
    status, out, err = run(["synth", stack_file / "lf.exr", "-o", tmp_path / "s.exr"], capfd)
    assert_one_line_error(status, out, err, "internal error: RuntimeError: something broke", "FOCALSTACK_DEBUG=1")
    assert not files_under(tmp_path)


def test_noise_model_reads_large_budgets():
    """Ranging budgets reach 6e15 electrons per unit signal on tiny signals: only the counts are bounded."""
    model = NoiseModel(6e15, seed=3)
    draws = model.apply(np.full(1000, 1e-12)) * 6e15
    assert abs(draws.mean() - 6000) < 5 * np.sqrt(6000 / 1000)
