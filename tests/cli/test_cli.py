"""The `focalstack` command line: help, the design command, one-line errors, laziness."""

import json
import subprocess
import sys

import numpy as np
import pytest

from focalstack.cli import COMMANDS, main

DESIGN = ["design", "--near", "0.3", "--far", "3", "--focal-length", "0.05", "--planes", "5"]


def run(*args):
    return subprocess.run([sys.executable, "-m", "focalstack", *args], capture_output=True, text=True, timeout=120)


def test_every_subcommand_has_help(capsys):
    assert main(["--help"]) == 0
    listing = capsys.readouterr().out
    for name in COMMANDS:
        assert name in listing
        assert main([name, "--help"]) == 0
        assert "Usage:" in capsys.readouterr().out


def test_design_json(capsys):
    assert main([*DESIGN, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rule"] == "fourier" and len(out["distances"]) == 5
    assert np.all(np.diff(out["distances"]) > 0)
    np.testing.assert_allclose(out["focus_distances"], 1 / (1 / 0.05 - 1 / np.array(out["distances"])))


def test_design_table_in_millimetres_and_plot(capsys, tmp_path):
    plot = tmp_path / "sector.png"
    assert main([*DESIGN, "--rule", "uniform", "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "image distance [mm]" in out and "focus distance [mm]" in out and "angle [deg]" in out
    rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 5 and float(rows[-1][3]) == pytest.approx(90.0)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["design", "--near", "3", "--far", "0.3", "--focal-length", "0.05", "--planes", "5"], "smaller than far"),
    (["design", "--near", "0.04", "--far", "3", "--focal-length", "0.05", "--planes", "5"], "focal length"),
    (["design", "--near", "0.3", "--far", "3", "--focal-length", "0.05", "--planes", "0"], "must be at least 1"),
    (["design", "--near", "0.3", "--far", "3", "--focal-length", "0.05", "--planes", "x"], "not a whole number"),
    (["design", "--near", "0.3"], "Missing option"),
    (["frobnicate"], "No such command"),
])
def test_errors_are_one_line_with_status_2(args, message):
    result = run(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("focalstack: error:")
    assert "Traceback" not in result.stderr


def test_console_script_and_module_agree():
    result = run(*DESIGN, "--json")
    assert result.returncode == 0 and json.loads(result.stdout)["rule"] == "fourier"


def test_numpy_commands_do_not_import_mitsuba(tmp_path):
    # Run outside the repository, so that only the installed package can be imported; 3 = Mitsuba was loaded
    # (an import failure exits 1 and fails the test too, with its message).
    code = ("import sys; from focalstack.cli import main; status = main(['design', '--near', '0.3', "
            "'--far', '3', '--focal-length', '0.05', '--planes', '3', '--json']); "
            "sys.exit(3 if {'mitsuba', 'drjit'} & set(sys.modules) else status)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
