"""The expected-error model against ray tracing: predicted and measured max RE of rendered designs."""

import json

import numpy as np
import pytest

from focalstack.cli import main

#: Designs of the disks (48 px, 5 x 5 views, at 2 spp noise-dominated, at 16 spp less so): the rule at 2 to 7
#: planes, uniform, and one clustered near the reference plane; -D overrides of the scene.
DESIGNS = {
    "f2": ["-D", "camera.planes.count=2"], "f3": ["-D", "camera.planes.count=3"], "f5": [],
    "f7": ["-D", "camera.planes.count=7"], "u3": ["-D", "camera.planes.rule=uniform", "-D", "camera.planes.count=3"],
    "c5": ["-D", "camera.planes=[" + ", ".join(f"{{distance = {d}, layers = 1}}"
                                               for d in (0.0555, 0.0565, 0.0575, 0.0582, 0.0589468)) + "]"],
}


@pytest.mark.slow
@pytest.mark.parametrize("spp", [2, 16])
def test_predicted_max_re_tracks_the_rendered(tmp_path, capsys, spp):
    """Issue 20's agreement (Spearman >= 0.8, within 30 %) on 6 designs (pilot: the rule's 5-plane stack).

    Measured with the disc's layer model (stack and prediction): at 2 spp Spearman 1.0, largest relative
    error 25 % (the 2-plane rule, under-predicted), median ratio 0.90; at 16 spp 0.94, 14 %, 0.94. With the
    cells' model: 0.98, 13 %, 0.97 at 2 spp and 0.73, 24 %, 0.91 at 16 spp, where that model's error dominated."""
    from scipy.stats import spearmanr

    from focalstack.design.expected_error import ScenePrior, expected_refocusing_error
    from focalstack.files import read_stack
    from focalstack.recon.metrics import sweep_depths
    from focalstack.recon.weighting import plane_noise

    measured, stacks = {}, {}
    for name, extra in DESIGNS.items():
        out = tmp_path / name
        assert main(["render", "disks", "-o", str(out), "--resolution", "48", "--views", "5", "--spp", str(spp), "-q",
                     *extra]) == 0
        assert main(["recon", str(out / "stack.exr"), "--solver", "prior", "-o", str(out / "rec.exr"), "-q"]) == 0
        capsys.readouterr()
        assert main(["score", str(out / "rec.exr"), "--truth", str(out / "lightfield.exr"), "--json"]) == 0
        measured[name] = json.loads(capsys.readouterr().out)
        stacks[name] = read_stack(out / "stack.exr")
    prior = ScenePrior.from_stack(stacks["f5"])   # one pilot stack for every design
    predicted = {}
    for name, stack in stacks.items():
        cam = stack.camera
        result = expected_refocusing_error(cam, prior, noise_variance=plane_noise(stack).sigma ** 2,
                                           depths=sweep_depths(cam), pixel_grid=stack.grid,
                                           aperture=stack.aperture)
        predicted[name] = float(np.hypot(result.max_re, measured[name]["truth_floor_max_re"]))
    p = np.array([predicted[n] for n in DESIGNS])
    m = np.array([measured[n]["max_re"] for n in DESIGNS])
    assert spearmanr(p, m).statistic >= 0.8, (p, m)
    assert np.all(np.abs(p / m - 1) <= 0.3), (p, m)
