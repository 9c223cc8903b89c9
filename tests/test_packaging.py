"""One import namespace: the checkout's recon/, render/ and scenes/ install as focalstack.* only.

Run from a folder that holds packages of its own named ``scenes`` and ``render`` (common in
rendering projects), as a user would.
"""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def foreign_folder(tmp_path):
    """A user's project with its own scenes/ and render/ packages that would shadow bare imports."""
    for name in ("scenes", "render", "recon"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(f"raise ImportError('the user\\'s own {name} package')\n")
    return tmp_path


def run(args, cwd, **kwargs):
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=300, **kwargs)


@pytest.mark.parametrize("command", [[sys.executable, "-m", "focalstack"], [str(Path(sys.executable).parent / "focalstack")]])
def test_render_works_beside_packages_named_scenes_and_render(foreign_folder, command):
    result = run([*command, "render", "disks", "--resolution", "16", "--views", "3", "--spp", "2", "--quiet",
                  "--out", "out"], foreign_folder)
    assert result.returncode == 0, result.stderr
    assert (foreign_folder / "out" / "stack.exr").exists() and (foreign_folder / "out" / "lightfield.exr").exists()


@pytest.mark.parametrize("name", ["recon", "render", "scenes"])
def test_no_bare_top_level_packages_are_installed(tmp_path, name):
    result = run([sys.executable, "-c", f"import {name}"], tmp_path)
    assert result.returncode != 0 and "ModuleNotFoundError" in result.stderr


def test_importing_the_package_has_no_side_effects(tmp_path):
    code = ("import os, sys; os.environ.pop('DRJIT_LIBLLVM_PATH', None); "
            "import focalstack.recon, focalstack.render, focalstack.scenes; "
            "assert 'DRJIT_LIBLLVM_PATH' not in os.environ, 'import set DRJIT_LIBLLVM_PATH'; "
            "assert 'mitsuba' not in sys.modules and 'drjit' not in sys.modules, 'import loaded Mitsuba'")
    result = run([sys.executable, "-c", code], tmp_path)
    assert result.returncode == 0, result.stderr


def test_a_missing_extra_is_named_in_one_line(tmp_path):
    """Mitsuba hidden from the interpreter, as in an install without focalstack[render]."""
    (tmp_path / "sitecustomize.py").write_text(
        "import sys\n"
        "class Hide:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('mitsuba', 'drjit'):\n"
        "            raise ModuleNotFoundError(f\"No module named '{name}'\", name=name)\n"
        "sys.meta_path.insert(0, Hide())\n")
    result = run([sys.executable, "-m", "focalstack", "render", "disks", "--out", "out", "--spp", "1"], tmp_path,
                 env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "pip install 'focalstack[render]'" in lines[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_the_wheel_holds_one_top_level_package(tmp_path):
    result = run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)], tmp_path)
    assert result.returncode == 0, result.stderr
    (wheel,) = tmp_path.glob("focalstack-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"focalstack"}, tops
    assert "focalstack/scenes/disks.toml" in names and "focalstack/cli/__init__.py" in names
    assert {"focalstack/recon/operators.py", "focalstack/render/pipeline.py", "focalstack/camera.py"} <= set(names)
    assert {"focalstack/lightfield/viewer-page/index.html", "focalstack/lightfield/viewer-page/viewer.js"} <= set(names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "focalstack = focalstack.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()
