"""The planes study's record of why ``gd`` (paper weighting) scores near the baseline (issue 21, item 2)."""

import numpy as np
import pytest

from focalstack.files import FocalStack
from focalstack.noise import MC_VARIANCE_KEY
from focalstack.studies import planes
from focalstack.studies.study import study_scene


def test_stack_noise_is_the_recorded_variance_over_the_signal():
    camera = study_scene("disks", resolution=16, views=3, planes=3).camera
    data = np.stack([np.full(camera.resolution, 2.0 * w, dtype=np.float32) for w in camera.weights])
    variance = [(0.1 * 2.0 * w) ** 2 for w in camera.weights]  # 10 % rms of each plane's signal
    stack = FocalStack(data, camera, provenance={MC_VARIANCE_KEY: variance})
    assert planes.stack_noise(stack) == pytest.approx([0.1] * camera.n_planes)
    assert planes.stack_noise(FocalStack(data, camera)) is None


def test_gd_sentence_states_the_noise_and_the_margin_over_the_baseline():
    rows = [{"solver": "trivial", "stack_noise": [0.30, 0.31, 0.32]},
            {"solver": "gd", "max_re": 0.17, "max_re_trivial": 0.19},
            {"solver": "gd", "max_re": 0.10, "max_re_trivial": 0.15}]
    text = planes.gd_sentence({"spp": 32}, rows)
    assert "1.12-1.50 x better than the trivial baseline" in text
    assert "at 32 spp carry Monte Carlo noise of 31% rms" in text
    # Points of an older run carry no noise record: the sentence says only what the data hold.
    old = planes.gd_sentence({"spp": 32}, [{"solver": "trivial"}, *rows[1:]])
    assert "better than the trivial baseline" in old and "Monte Carlo noise" not in old
    assert planes.gd_sentence({"spp": 32}, rows[:1]) == ""


def _design_rows(scene, counts, ratio):
    """Rows of the planes study for ``scene``: each design's real plane distances, uniform's max RE ``ratio`` x."""
    rows = []
    for rule in ("fourier", "uniform"):
        for n in counts:
            distances = study_scene(scene, resolution=16, views=3, planes=n, rule=rule).camera.plane_distances
            rows.append({"solver": "gd", "rule": rule, "planes": n, "plane_distances": list(distances),
                         "max_re": 0.1 * (ratio if rule == "uniform" else 1.0)})
    return rows


def test_rules_sentence_tells_a_wide_range_from_a_narrow_one():
    # Over 0.3-3 m (disks) the rules differ by millimetres; over 1.97-2.56 m (room) by under a micrometre.
    wide = planes.rules_sentence(_design_rows("disks", (3, 5), 1.25))
    narrow = planes.rules_sentence(_design_rows("room", (3, 5), 1.0))
    gap = lambda text: float(text.split("at most ")[1].split("-")[1].split(" um")[0])  # noqa: E731
    assert gap(wide) > 100 and gap(narrow) < 1
    assert f"| {planes.DATA['']} | 1.250 (1.250-1.250) |" in wide
    assert f"| {planes.DATA['']} | 1.000 (1.000-1.000) |" in narrow
    assert planes.rules_sentence([{"solver": "gd", "rule": "fourier", "planes": 3, "max_re": 0.1}]) == ""


def test_a_setting_the_study_lacks_is_refused_in_one_line(tmp_path, capsys):
    from focalstack.cli import main
    from focalstack.errors import FocalstackError
    from focalstack.studies import run_study

    with pytest.raises(FocalstackError, match="study 'noise' has no setting scene"):
        run_study("noise", tmp_path, quick=True, scheduler="sync", progress=False, scene="disks")
    assert main(["study", "noise", "--quick", "--scene", "disks", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "has no setting scene" in err
    assert not any(tmp_path.iterdir()), "nothing is written"


def test_times_sentence_gives_each_solvers_median_at_its_smallest_and_largest_count():
    rows = [{"solver": "trivial", "planes": 2, "seconds": 0.1},
            *({"solver": "prior", "planes": n, "seconds": s} for n, s in ((2, 10.0), (2, 30.0), (5, 50.0))),
            {"solver": "gd", "planes": 20, "seconds": 7.0}]
    text = planes.times_sentence(rows)
    assert "`prior` 20 s at N = 2, 50 s at N = 5" in text and "`gd` 7 s at N = 20, 7 s at N = 20" in text
    assert "trivial" not in text and planes.times_sentence([]) == ""
