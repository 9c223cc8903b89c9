"""Benchmark of the viewer page (issue 22): refocusing frames per second in headless Chromium.

The page of ``focalstack view`` for a light field and its truth at the demo's size (the
``disks`` camera at 151 x 151 px and 11 x 11 views: three panes, the reconstruction, the
truth and their difference) is opened in Debian's Chromium with SwiftShader (the CPU
implementation of WebGL that a machine without a GPU has), and ``benchmark(frames)`` of the
page sweeps the focus across the working range, one frame per animation frame, each drawn
and finished. Measured in one run, interleaved: the WebGL2 renderer at full aperture and
as a pinhole, and the 2D-canvas fallback at full aperture; the ratio WebGL2 / fallback is
the number that does not depend on the machine.

Prints a table and writes the numbers, with provenance, to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from focalstack.cli import main as cli
from focalstack.files import LightField, write_lightfield
from focalstack.lightfield import products
from focalstack.output import write_json
from focalstack.provenance import provenance
from focalstack.scenes import load_scene

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CASES = {"webgl2, full aperture": "aperture=1", "webgl2, pinhole": "aperture=0",
         "2d fallback, full aperture": "aperture=1&renderer=2d"}


def demo_page(folder: Path, resolution: int, views: int) -> Path:
    """A viewer of a textured plane's light field (the demo's camera) beside a noisy copy of it."""
    camera = load_scene("disks", resolution=resolution, views=views).camera
    margin = 10
    b = float(products.shear_of_depth(camera, 0.6))
    ny, nx = (n + 2 * margin for n in camera.resolution)
    y, x = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    data = np.zeros((*camera.views, ny, nx))
    rng = np.random.default_rng(0)
    for q, p, u, v in products.grid_views(camera):
        xs, ys = x - b * u / camera.pixel_pitch, y - b * v / camera.pixel_pitch
        data[q, p] = 1 + 0.5 * np.cos(0.3 * xs) * np.cos(0.21 * ys)
    truth = LightField(data, camera, margin)
    noisy = LightField(data * (1 + 0.02 * rng.standard_normal(data.shape)) * camera.open_cells[..., None, None],
                       camera, margin)
    write_lightfield(folder / "truth.exr", truth)
    write_lightfield(folder / "rec.exr", noisy)
    if cli(["view", str(folder / "rec.exr"), "--truth", str(folder / "truth.exr"), "-o", str(folder / "page"), "-q"]):
        raise SystemExit("focalstack view failed")
    return folder / "page" / "index.html"


def measure(page: Path, frames: int, repeats: int) -> dict[str, list[float]]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.support.ui import WebDriverWait

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--window-size=1400,1000"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    driver.set_script_timeout(600)
    fps: dict[str, list[float]] = {name: [] for name in CASES}
    try:
        for _ in range(repeats):
            for name, fragment in CASES.items():
                driver.get("about:blank")
                driver.get(f"{page.resolve().as_uri()}#{fragment}")
                WebDriverWait(driver, 120).until(lambda d: d.execute_script(
                    "return !!(window.focalstackViewer && window.focalstackViewer.ready)"))
                result = driver.execute_async_script(
                    f"window.focalstackViewer.benchmark({frames}).then(arguments[arguments.length - 1])")
                fps[name].append(result["fps"])
    finally:
        driver.quit()
    return fps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/viewer.json"))
    parser.add_argument("--resolution", type=int, default=151)
    parser.add_argument("--views", type=int, default=11)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        fps = measure(demo_page(Path(folder), args.resolution, args.views), args.frames, args.repeats)
    best = {name: max(values) for name, values in fps.items()}
    ratio = best["webgl2, full aperture"] / best["2d fallback, full aperture"]
    print(f"viewer refocusing, {args.resolution} px, {args.views} x {args.views} views, 3 panes "
          f"(best of {args.repeats}, {args.frames} frames each):")
    for name, value in best.items():
        print(f"  {name:<28} {value:7.1f} frames/s")
    print(f"  ratio webgl2 / 2d fallback  {ratio:7.2f}")
    write_json(args.out, {"fps": fps, "best_fps": best, "ratio_webgl2_to_fallback": ratio,
                          "resolution": args.resolution, "views": args.views, "frames": args.frames,
                          "provenance": provenance()})
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
