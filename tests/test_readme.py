"""The README's claims: its code blocks run, and the numbers it states are the code's.

Every command line of the README's indented code blocks is either run here (in a
temporary folder) or listed in :data:`NOT_RUN` with the reason, so a new line in the
README must be classified before the suite passes. Every ``focalstack`` subcommand
shown gets ``--help`` (exit 0) and a bad option (exit 2, one line on stderr). Every Python
block (an indented block starting with ``import`` or ``from``) is executed: the Scenes snippet
with the sensor dictionary it assumes, the Python API section's blocks in order in one namespace.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from focalstack.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()

#: README lines not run here, by their start, and why.
NOT_RUN = {
    ". .venv/bin/activate": "changes the user's shell, not a command to test",
    "focalstack info": "reads the demo's stack (tests/cli/test_first_hour.py runs info on its own files)",
    "make demo": "installs the environment and renders for minutes; CI's clean clone runs make",
    "make test": "the test suite itself",
    "make render": "the full-size room scene (minutes)",
    "make validate": "about 10-13 minutes of renders",
    "make ranging": "the 16384-spp ray-traced sweep (tests/render/test_ranging_raytrace.py runs it, marked slow)",
    "make study": "all seven studies (minutes; tests/studies/test_studies.py runs each in a tiny configuration)",
    "pip install": "installs packages from the network",
    "focalstack refocus": "needs a light field LF.exr (placeholder)",
    "focalstack views": "needs a light field LF.exr (placeholder)",
    "focalstack stereo": "needs a light field LF.exr (placeholder)",
    "focalstack depth": "needs a light field LF.exr (placeholder)",
    "focalstack synth": "needs a light field LF.exr (placeholder)",
    "focalstack import-hci": "needs an HCI benchmark folder DIR (tests/core/test_hci.py writes one)",
    "focalstack import-matlab": "needs a MAT file FILE.mat (tests/core/test_matlab.py writes one)",
    "focalstack validate": "renders for minutes (tests/validation/test_validate.py runs the harness on tiny renders)",
    "focalstack range": "ray traces 81 positions by default (tests/render/test_ranging_raytrace.py)",
    "focalstack study": "NAME is a placeholder; each study runs for minutes",
    "focalstack view": "LF.exr is a placeholder (tests/lightfield/test_viewer.py runs view and drives the page)",
    "focalstack compare": "rec_a.exr rec_b.exr ... are placeholders (tests/cli/test_compare.py runs compare)",
}
#: Run as written (options in brackets dropped, then added one at a time) in the fast tier.
FAST = ("focalstack design",)
#: The README's own render -> recon -> score chain, run in the slow tier (about 10 s).
CHAIN = ("focalstack render", "focalstack recon", "focalstack score")


def code_blocks(text: str) -> list[list[str]]:
    """The indented (4-space) code blocks of a Markdown text, each a list of lines without the indent.

    A block starts with an indented line after a blank line and ends at the next blank line.
    """
    blocks: list[list[str]] = []
    current: list[str] | None = None
    previous_blank = True
    for line in text.splitlines():
        if line.startswith("    ") and (current is not None or previous_blank):
            current = (current or []) + [line[4:]]
        elif current is not None:
            blocks.append(current)
            current = None
        previous_blank = not line.strip()
    if current:
        blocks.append(current)
    return blocks


def shell_lines(block: list[str]) -> list[str]:
    """The command lines of a block: comments dropped, indented continuation lines joined."""
    lines: list[str] = []
    for line in block:
        code = line.split("  #")[0].rstrip()
        if line.startswith(" ") and lines:
            lines[-1] += " " + code.strip()
        elif code:
            lines.append(code)
    return lines


BLOCKS = code_blocks(README)
PYTHON = [b for b in BLOCKS if b[0].startswith(("import ", "from "))]
#: The Python API section's blocks: one session, run in order by :func:`test_python_api_blocks_run_in_order`.
API = [b for b in code_blocks(README.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0])
       if b[0].startswith(("import ", "from "))]
#: The Scenes section's snippet, which assumes a sensor dictionary (:func:`test_python_block_runs`).
SNIPPET = [b for b in PYTHON if b not in API]
LISTINGS = [b for b in BLOCKS if b[0].startswith("focalstack/  ")]  # the Layout section
COMMAND_LINES = [line for b in BLOCKS if b not in PYTHON and b not in LISTINGS for line in shell_lines(b)]
SUBCOMMANDS = sorted({line.split()[1] for line in COMMAND_LINES if line.startswith("focalstack ")})


def variants(line: str) -> list[list[str]]:
    """``line`` without its bracketed options, then with each one added (``a|b`` choices one by one)."""
    groups = re.findall(r"\[([^\]]*)\]", line)
    base = shlex.split(re.sub(r"\s*\[[^\]]*\]", "", line))
    out = [base]
    for group in groups:
        option, *value = group.split(maxsplit=1)
        for choice in (value[0].split("|") if value else [None]):
            out.append(base + [option] + ([choice] if choice else []))
    return out


def test_every_command_line_is_run_or_has_a_reason():
    """The classification above covers every line; no reason names a line the README no longer has."""
    classified = FAST + CHAIN + tuple(NOT_RUN)
    for line in COMMAND_LINES:
        assert line.startswith(classified), f"README line neither run nor explained in NOT_RUN: {line!r}"
    for start in classified:
        assert any(line.startswith(start) for line in COMMAND_LINES), f"{start!r} is not in the README any more"
    assert len(SNIPPET) == 1 and len(API) == 5 and len(LISTINGS) == 1 and len(SUBCOMMANDS) >= 10


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_each_subcommand_shown_has_help_and_refuses_a_bad_option_in_one_line(name, capsys):
    assert name in COMMANDS
    assert main([name, "--help"]) == 0
    assert "Usage:" in capsys.readouterr().out
    assert main([name, "--no-such-option"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("focalstack: error:") and "Traceback" not in err[0]


def test_console_script_help():
    """The installed ``focalstack`` script (as the README calls it) lists every subcommand."""
    script = Path(sys.executable).with_name("focalstack")
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and all(name in result.stdout for name in COMMANDS)


@pytest.mark.parametrize("args", [v for line in COMMAND_LINES if line.startswith(FAST) for v in variants(line)],
                         ids=lambda v: " ".join(v[1:]))
def test_fast_command_lines_run_as_written(args, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(args[1:]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    if "--json" in args:  # the keys the README lists for design --json, and only those
        listed = re.search(r"`--json` prints one object \(([^)]*)\)", README.replace("\n", " ")).group(1)
        assert set(json.loads(out)) == set(re.findall(r"`(\w+)`", listed))
    if "--plot" in args:
        assert (tmp_path / args[args.index("--plot") + 1]).read_bytes()[:4] == b"\x89PNG"


def test_python_block_runs():
    """The scene snippet, with the sensor dictionary it assumes (``render.pipeline.stack_sensor``)."""
    from focalstack import render
    from focalstack.render import pipeline

    render.set_variant("llvm_ad_mono")
    namespace: dict = {}
    lines = SNIPPET[0]
    exec("\n".join(lines[:-1]), namespace)  # noqa: S102 - the README's own code
    namespace["sensor_dict"] = pipeline.stack_sensor(namespace["scene"].camera, "llvm_ad_mono")
    exec(lines[-1].split("  #")[0], namespace)  # noqa: S102
    assert namespace["scene_dict"]["type"] == "scene"
    assert namespace["scene"].camera.resolution == (101, 101) and namespace["scene"].camera.views == (5, 5)


def test_python_api_blocks_run_in_order(tmp_path, monkeypatch, capsys):
    """Render -> reconstruct -> score -> refocus -> a user's lsmr, as written, in one namespace (a few seconds)."""
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in API:
        exec("\n".join(block), namespace)  # noqa: S102 - the README's own code
    out = capsys.readouterr().out
    assert (tmp_path / "stack.exr").is_file() and (tmp_path / "near.png").read_bytes()[:4] == b"\x89PNG"
    rec, truth, mine = namespace["rec"], namespace["truth"], namespace["mine"]
    assert rec.data.shape == mine.data.shape and namespace["near"].shape == truth.camera.resolution
    # Both reconstructions beat the trivial light field (every view S_ref / w_ref) by the refocusing error.
    from focalstack.recon.metrics import score_lightfield
    from focalstack.recon.reconstruct import trivial_lightfield

    trivial = score_lightfield(trivial_lightfield(namespace["stack"], margin=rec.margin), truth)["max_re"]
    assert namespace["scores"]["max_re"] < trivial and score_lightfield(mine, truth)["max_re"] < trivial
    assert f"maximum refocusing error {namespace['scores']['max_re']:.1%}" in out and "lsmr: maximum" in out


def test_layout_lists_files_that_exist():
    """Every folder and ``.py`` file named in the Layout section is where it says."""
    checked, parent = 0, None
    for line in LISTINGS[0]:
        if not line.startswith(" "):
            parent, _, line = line.partition(" ")
            assert (ROOT / parent).is_dir(), parent
        for name in re.findall(r"\b\w+\.py\b|\b[a-z]+/(?=\s|$)", line):
            assert (ROOT / parent / name).exists(), f"{parent}{name} is not in the tree"
            checked += 1
    assert checked > 20


def test_pass_budget_is_the_one_stated():
    """'passes of at most 2^23 (8.4 M) samples', and the disks light field film that exceeds it."""
    from focalstack import render, scenes
    from focalstack.render import pipeline

    assert pipeline.MAX_SAMPLES_PER_PASS == 2**23 and "2^23 (8.4 M) samples" in README.replace("\n", " ")
    render.set_variant("llvm_ad_mono")
    scene = scenes.load_scene("disks")
    film = pipeline.lightfield_sensor(scene.camera, "llvm_ad_mono", margin=scene.render.margin)["film"]
    pixels = film["width"] * film["height"]
    assert scene.camera.views == (11, 11) and f"is a {pixels / 1e6:.1f} M pixel film" in README.replace("\n", " ")
    assert pixels > pipeline.MAX_SAMPLES_PER_PASS and pipeline.pass_plan(pixels, 3) == [1, 1, 1]


@pytest.mark.slow
def test_render_recon_score_chain_runs_as_written(tmp_path, monkeypatch, capsys):
    """The README's render line, then its recon line with each solver and its score line, in one folder."""
    monkeypatch.chdir(tmp_path)
    # The reference section's chain (the last of each; the quick start's lines read the demo's outputs).
    lines = {start: [line for line in COMMAND_LINES if line.startswith(start)][-1] for start in CHAIN}
    assert main(shlex.split(lines["focalstack render"])[1:] + ["--quiet"]) == 0, capsys.readouterr().err
    for args in variants(lines["focalstack recon"]):
        if any(re.fullmatch(r"[A-Z]", a) for a in args):  # --iterations K, --lambda X: placeholders
            continue
        assert main(args[1:]) == 0, (args, capsys.readouterr().err)
    for args in variants(lines["focalstack score"]):
        assert main(args[1:]) == 0, (args, capsys.readouterr().err)
    assert (tmp_path / "re.png").read_bytes()[:4] == b"\x89PNG"
