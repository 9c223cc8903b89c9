"""Every numeric option of every subcommand, fuzzed: a clear refusal or a sound run, never a crash.

The cases are generated from the commands themselves (click's option table), so an option
added tomorrow is fuzzed the day it is added: each option whose type reads a number
(:class:`~focalstack.cli.params.Count`, :class:`~focalstack.cli.params.Real`, click's
numbers, or a count parsed by a callback) gets 0, -1, NaN, inf, 1e308, a huge integer and
an exponent count (``5e0``), appended to a tiny valid invocation of its command (the last
occurrence of an option wins; a group's options go before its subcommand). Each run must exit 0 or 2; exit 2 is one line
``focalstack: error: ...`` (never "internal error") and leaves nothing in the output
folder (not even an empty one). The NumPy commands run in the fast tier; those that render with Mitsuba are slow.
"""

from __future__ import annotations

import importlib

import click
import numpy as np
import pytest
from test_hci import write_benchmark
from test_matlab import sideboard, write_mat

from focalstack.camera import Camera
from focalstack.cli import COMMANDS, main
from focalstack.cli.params import Count, Real
from focalstack.files import LightField, write_lightfield, write_stack
from focalstack.lightfield.synthesis import synthesize_stack

VALUES = ("0", "-1", "nan", "inf", "1e308", "99999999999999999999", "5e0")
#: Options that read a number but are typed as text (parsed by their command or a callback).
TEXT_NUMBERS = {"render": ("--spp", "--views", "--lightfield-spp"), "synth": ("--planes",),
                "validate": ("--views",), "import-matlab": ("--focal-stack-distances", "--work-range")}
#: Options every command shares (focalstack.cli.params.common_options): one option, fuzzed on one command.
COMMON, COMMON_FUZZED_ON = ("--threads",), "info"
#: Commands that run Mitsuba: their cases are in the slow tier.
RENDERING = ("render", "validate", "study", "range")
#: A tiny valid invocation of each command ({lf}, {stack}, {mat} inputs; {out} the output folder).
BASE = {
    "info": ["{lf}"],
    "score": ["{lf}", "--truth", "{lf}"],
    "view": ["{lf}", "-o", "{out}"],
    "import-hci": ["{hci}", "-o", "{out}/h.exr"],
    "design": ["--near", "0.5", "--far", "3", "--focal-length", "0.05", "--planes", "3", "--plot", "{out}/p.png"],
    "refocus": ["{lf}", "-o", "{out}/r.png", "--depth", "1"],
    "views": ["{lf}", "-o", "{out}"],
    "stereo": ["{lf}", "-o", "{out}/s", "--baseline", "0.0005"],
    "depth": ["{lf}", "-o", "{out}/d", "--depths", "4"],
    "synth": ["{lf}", "-o", "{out}/s.exr"],
    "recon": ["{stack}", "-o", "{out}/l.exr", "--solver", "direct", "--no-camera-check"],
    "compare": ["{lf}", "--truth", "{lf}", "-o", "{out}"],
    "import-matlab": ["{mat}", "-o", "{out}/m.exr", "--what", "lightfield", "--nx", "12", "--ny", "12", "--nu", "3",
                      "--nv", "3", "--dx", "0.04", "--dy", "0.04", "--du", "80", "--dv", "80",
                      "--focal-length", "{focal}", "--aperture-size", "160", "--focal-stack-distances", "{planes}",
                      "--work-range", "{work_range}"],
    "render": ["disks", "-o", "{out}", "--resolution", "8", "--spp", "1", "--views", "3", "--no-lightfield",
               "--quiet"],
    "range": ["ranging", "--no-raytrace", "--json", "-o", "{out}/r.json"],
    "validate": ["disks", "--quick", "-o", "{out}", "--quiet", "--resolution", "8", "--views", "3", "--base-views", "3",
                 "--spp", "1", "--renders", "2"],
    "study": ["--quick", "-o", "{out}", "-q", "--resolution", "8", "{fuzz}", "noise"],
}


def numeric_options(name: str) -> list[str]:
    module, attribute = COMMANDS[name].split(":")
    command = getattr(importlib.import_module(module), attribute)
    numeric = (Count, Real, click.types.IntParamType, click.types.FloatParamType)
    found = [p.opts[-1] for p in command.params
             if isinstance(p, click.Option) and not p.is_flag and isinstance(p.type, numeric)
             and (p.opts[-1] not in COMMON or name == COMMON_FUZZED_ON)]
    return found + [o for o in TEXT_NUMBERS.get(name, ()) if o not in found]


def cases():
    for name in sorted(COMMANDS):
        for option in numeric_options(name):
            for value in VALUES:
                marks = [pytest.mark.slow] if name in RENDERING else []
                yield pytest.param(name, option, value, marks=marks, id=f"{name} {option} {value}")


def test_every_command_with_numeric_options_is_covered():
    """A new command whose options read numbers needs its BASE invocation here."""
    missing = [name for name in COMMANDS if numeric_options(name) and name not in BASE]
    assert not missing, missing


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz-inputs")
    camera = Camera.from_scene({"focal_length": 0.05, "aperture_diameter": 0.004, "pixel_pitch": 20e-6,
                                "resolution": [12, 12], "views": 3, "working_range": [0.5, 3.0],
                                "planes": {"rule": "fourier", "count": 3}})
    rng = np.random.default_rng(0)
    lf = LightField(rng.uniform(0.5, 1.5, (*camera.views, 16, 16)) * camera.open_cells[..., None, None], camera, 2)
    write_lightfield(d / "lf.exr", lf)
    write_stack(d / "stack.exr", synthesize_stack(lf))
    table = sideboard(12)
    write_mat(d / "lf.mat", lf=rng.uniform(0.5, 1.5, (12, 12, 3, 3)))
    write_benchmark(d / "hci")
    return {"lf": d / "lf.exr", "stack": d / "stack.exr", "mat": d / "lf.mat", "hci": d / "hci",
            "planes": ",".join(f"{z:.6f}" for z in table["focalStackDis"]),
            "work_range": ",".join(str(z) for z in table["workRange"]), "focal": str(table["focalLen"])}


@pytest.mark.parametrize("name, option, value", list(cases()))
def test_a_numeric_option_is_refused_in_one_line_or_runs(inputs, tmp_path, capfd, name, option, value):
    out = tmp_path / "out"
    base = BASE[name] if "{fuzz}" in BASE[name] else [*BASE[name], "{fuzz}"]
    args = [name]
    for a in base:  # the fuzzed option goes where {fuzz} stands (before a group's subcommand), else last
        args += [option, value] if a == "{fuzz}" else [a.format(out=out, **inputs)]
    status = main(args)
    _, err = capfd.readouterr()
    assert status in (0, 2), (status, err)
    assert "internal error" not in err and "Traceback" not in err, err
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("focalstack: error: "), err
        left = sorted(str(p.relative_to(out)) for p in out.rglob("*")) if out.exists() else []
        assert not out.exists(), f"a refused command left {out} ({left})"


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if n in RENDERING else [])
                                  for n in sorted(BASE)])
def test_the_base_invocation_runs(inputs, tmp_path, capfd, name):
    """Each fuzzed invocation starts from one that works: a refusal is the option's, not the base's."""
    args = [name, *(a.format(out=tmp_path / "out", **inputs) for a in BASE[name] if a != "{fuzz}")]
    assert main(args) == 0, capfd.readouterr().err
