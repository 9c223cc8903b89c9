"""Benchmark of the renderer (issue 3).

1. Samples per second of the ``focalstack`` sensor against Mitsuba's built-in
   ``thinlens`` camera on the same scene and sample count, measured in one run
   (interleaved repeats after a warm-up render compiles both kernels, best of
   the repeats); ``thinlens`` renders the reference plane's field of view with
   ``N`` times the samples per pixel, so both trace the same number of rays
   into the same part of the scene. The ratio is the number to watch (aim: at
   least 0.9).
2. Wall time of each shipped scene at its default size (focal stack and light
   field), or of the scenes named with ``--scene``.

Prints a table and writes the numbers, with provenance, to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from focalstack import render, scenes
from focalstack.output import write_json
from focalstack.provenance import provenance
from focalstack.render import pipeline


def sensor_ratio(scene_name: str, spp: int, repeats: int) -> dict:
    """Samples/s of the focal-stack sensor and of ``thinlens`` on one scene and sample count."""
    import mitsuba as mi

    scene = scenes.load_scene(scene_name)
    render.set_variant(scene.render.variant)
    camera, variant = scene.camera, scene.render.variant
    ours = pipeline.stack_sensor(camera, variant, grid=scene.render.grid, aperture=scene.render.aperture)
    n_y, n_x = camera.resolution
    # thinlens renders the reference plane's field of view with N times the samples per pixel:
    # the same sample count over the same part of the scene as the N planes side by side.
    fov = np.degrees(2 * np.arctan(n_x * camera.pixel_pitch / (2 * camera.reference_distance)))
    thinlens = {"type": "thinlens", "aperture_radius": camera.aperture_diameter / 2,
                "focus_distance": float(camera.focus_distances[-1]), "fov": fov, "fov_axis": "x",
                "film": pipeline.film(n_x, n_y, variant), "sampler": {"type": "independent"}}
    scene_dict = scenes.mitsuba_scene(scene, ours)
    scene_dict["thinlens"] = thinlens
    mi_scene = pipeline.load(scene_dict)
    sensors = {type(s).__name__: s for s in mi_scene.sensors()}
    focal, builtin = sensors["FocalStackSensor"], next(s for k, s in sensors.items() if k != "FocalStackSensor")
    samples = camera.n_planes * n_x * n_y * spp
    runs = (("focalstack", focal, spp), ("thinlens", builtin, camera.n_planes * spp))
    times = {"focalstack": [], "thinlens": []}
    for _, sensor, n in runs:  # warm-up: compile the kernels
        np.array(mi.render(mi_scene, sensor=sensor, spp=n, seed=0))
    for k in range(repeats):
        for name, sensor, n in runs:
            start = time.perf_counter()
            np.array(mi.render(mi_scene, sensor=sensor, spp=n, seed=k + 1))
            times[name].append(time.perf_counter() - start)
    # The fastest repeat: other processes on the machine only ever slow a run down.
    rate = {name: samples / min(t) for name, t in times.items()}
    return {"scene": scene_name, "variant": variant, "planes": camera.n_planes, "resolution": [n_y, n_x],
            "spp": spp, "samples": samples, "repeats": repeats, "seconds": times, "samples_per_second": rate,
            "ratio": rate["focalstack"] / rate["thinlens"]}


def scene_time(name: str, lightfield: bool) -> dict:
    """Wall time of :func:`focalstack.render.pipeline.render_scene` for a shipped scene at its default size."""
    scene = scenes.load_scene(name)
    start = time.perf_counter()
    result = pipeline.render_scene(scene, lightfield=lightfield, progress=True)
    total = time.perf_counter() - start
    camera = scene.camera
    return {"scene": name, "variant": scene.render.variant, "spp": scene.render.spp,
            "resolution": list(camera.resolution), "planes": camera.n_planes, "open_views": camera.n_open,
            "margin": scene.render.margin, "seconds": {k: round(v, 3) for k, v in result.seconds.items()},
            "total_seconds": round(total, 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/render.json"))
    parser.add_argument("--ratio-scene", default="disks", help="Scene of the sensor-versus-thinlens rate.")
    parser.add_argument("--spp", type=int, default=16, help="Samples per pixel of the rate measurement.")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scene", action="append", dest="scenes", help="Time only these scenes (repeatable).")
    parser.add_argument("--stack-only", action="store_true", help="Skip the light fields in the scene timings.")
    args = parser.parse_args()

    ratio = sensor_ratio(args.ratio_scene, args.spp, args.repeats)
    rate = ratio["samples_per_second"]
    n_y, n_x = ratio["resolution"]
    print(f"sensor rate on {ratio['scene']} ({ratio['planes']} planes of {n_x} x {n_y} px at {ratio['spp']} spp; "
          f"thinlens: one {n_x} x {n_y} film at {ratio['planes'] * ratio['spp']} spp; {ratio['variant']}, "
          f"best of {ratio['repeats']}):")
    print(f"  {'focalstack':<12} {rate['focalstack'] / 1e6:9.2f} Msamples/s")
    print(f"  {'thinlens':<12} {rate['thinlens'] / 1e6:9.2f} Msamples/s")
    print(f"  ratio        {ratio['ratio']:9.3f}  (aim >= 0.9)")

    timings = [scene_time(name, not args.stack_only) for name in (args.scenes or scenes.available())]
    print(f"\n{'scene':<10} {'variant':<13} {'pixels':>9} {'planes':>6} {'views':>5} {'spp':>6} "
          f"{'stack [s]':>10} {'light field [s]':>15}")
    for t in timings:
        lf = t["seconds"].get("lightfield")
        print(f"{t['scene']:<10} {t['variant']:<13} {t['resolution'][1]:>4} x{t['resolution'][0]:>4} "
              f"{t['planes']:>6} {t['open_views']:>5} {t['spp']:>6} {t['seconds']['stack']:>10.2f} "
              f"{'-' if lf is None else f'{lf:.2f}':>15}")
    write_json(args.out, {"sensor_rate": ratio, "scenes": timings, "provenance": provenance()})
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
