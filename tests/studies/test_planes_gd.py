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
