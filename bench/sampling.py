"""Benchmark of Mitsuba's samplers for the ground-truth light field and the focal stack (issue 21).

For each scene and each sampler (``independent``, ``stratified``, ``multijitter``,
``orthogonal``, ``ldsampler``) the light field (or, with ``--sensor stack``, the focal
stack) is rendered in ``--passes`` independently seeded passes of ``--pass-spp`` samples
per pixel (seeds :func:`focalstack.render.pipeline.pass_seed`, as the pipeline's passes;
a sampler that rounds the count, ``orthogonal`` to a prime square, renders what it
rounds to, and the table says so). Each pass is timed (after one warm-up pass that
compiles the kernels; the fastest of the repeats counts, other processes only ever
slow a pass down). From the passes:

- **floor**: the truth's noise floor as the studies measure it
  (:func:`focalstack.recon.metrics.truth_noise_floor`), max RE over the depth sweep of
  the mean of the first half of the passes against the mean of the second half, scaled
  by ``1/sqrt(2)`` to the mean of all passes (for the stack: the relative rms noise of
  the reference plane, from the same two halves);
- **seconds**: the render time of all passes;
- **efficiency** against ``independent`` at the same pass size: ``(floor_i^2 t_i) / (floor_s^2 t_s)``, how many
  times less render time the sampler needs for the same floor (the floor of unbiased
  passes falls as ``1/sqrt(passes)``), and the same at equal samples per pixel (column
  "per spp", free of the timing's noise on a loaded machine);
- **variance check**: the per-pixel variance of the mean predicted from the spread of
  the passes (what ``mc_variance_per_view`` / ``mc_variance`` record and the weighting
  uses) against the squared error of the mean against a high-spp ``independent``
  reference (its own predicted variance subtracted), as the ratio
  ``mean squared error / mean predicted variance`` over all pixels (1 when the
  estimate is right; the range over the views or planes is given too). A ratio off 1
  by more than 20 % disqualifies a sampler as a default.

Prints a table and writes the numbers, with provenance, to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from focalstack import render, scenes
from focalstack.files import LightField
from focalstack.output import write_json
from focalstack.provenance import provenance
from focalstack.recon.metrics import truth_noise_floor
from focalstack.render import pipeline

SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
#: Seed stream of the reference (apart from every measured pass).
REFERENCE_STREAM = 100
#: Largest relative error of the predicted variance that a default sampler may have.
VALID_RATIO = 0.2


def sensor_dict(scene, sensor: str, sampler: str) -> dict:
    """The pipeline's sensor dictionary of ``scene`` with ``sampler`` in place of ``independent``."""
    camera, settings = scene.camera, scene.render
    if sensor == "lightfield":
        out = pipeline.lightfield_sensor(camera, settings.variant, margin=settings.margin)
    else:
        out = pipeline.stack_sensor(camera, settings.variant, grid=settings.grid, aperture=settings.aperture,
                                    cos4=settings.cos4)
    return out | {"sampler": {"type": sampler}}


def to_array(image: np.ndarray, scene, sensor: str) -> np.ndarray:
    """A film as ``L[v, u, y, x(, c)]`` (open views) or ``S[i, y, x(, c)]``, float64."""
    if sensor == "lightfield":
        return pipeline.film_to_lightfield(image, scene.camera, scene.render.margin).astype(np.float64)
    return pipeline.film_to_stack(image, scene.camera).astype(np.float64)


def render_set(scene, sensor: str, samplers, spp: int, passes: int, stream: int, repeats: int = 1):
    """``passes`` films of each sampler at ``spp`` (seeds of ``stream``), the fastest time of each, the spp traced.

    The samplers take turns pass by pass, so that the load of other processes falls on all alike.
    """
    import mitsuba as mi

    loaded = {}
    for sampler in samplers:
        mi_scene = pipeline.load(scenes.mitsuba_scene(scene, sensor_dict(scene, sensor, sampler)))
        mi_sensor = mi_scene.sensors()[0]
        mi.render(mi_scene, sensor=mi_sensor, spp=spp, seed=0)  # warm-up: compile the kernels
        loaded[sampler] = (mi_scene, mi_sensor, int(mi_sensor.sampler().sample_count()))
    films = {s: [] for s in samplers}
    times = {s: [] for s in samplers}
    for k in range(passes):
        for sampler, (mi_scene, mi_sensor, _) in loaded.items():
            best = np.inf
            for _ in range(repeats):
                start = time.perf_counter()
                image = np.array(mi.render(mi_scene, sensor=mi_sensor, spp=spp,
                                           seed=pipeline.pass_seed(scene.render.seed, stream, k)), dtype=np.float64)
                best = min(best, time.perf_counter() - start)
            films[sampler].append(to_array(image, scene, sensor))
            times[sampler].append(best)
    return {s: (np.stack(films[s]), np.array(times[s]), loaded[s][2]) for s in samplers}


def open_axis(data: np.ndarray, scene, sensor: str) -> np.ndarray:
    """``[k, view or plane, pixels...]``: the open views of a light field, the planes of a stack."""
    if sensor == "lightfield":
        return data[:, scene.camera.open_cells]
    return data


def variance_check(films: np.ndarray, reference: np.ndarray, reference_var: np.ndarray, scene, sensor: str) -> dict:
    """Predicted variance of the mean of ``films`` (spread of the passes) against its error to ``reference``."""
    p = films.shape[0]
    mean = films.mean(axis=0)
    predicted = films.var(axis=0, ddof=1) / p
    error = (mean - reference) ** 2 - reference_var
    predicted, error = (open_axis(a[None], scene, sensor)[0] for a in (predicted, error))
    axes = tuple(range(1, predicted.ndim))
    per_group = error.mean(axis=axes) / predicted.mean(axis=axes)
    return {"ratio": float(error.mean() / predicted.mean()), "ratio_min": float(per_group.min()),
            "ratio_max": float(per_group.max()), "predicted_variance": float(predicted.mean()),
            "squared_error": float(error.mean())}


def floor_of(films: np.ndarray, scene, sensor: str) -> float:
    """Noise floor of the mean of all ``films``: two half means, as two renders with different seeds."""
    half = films.shape[0] // 2
    a, b = films[:half].mean(axis=0), films[half:2 * half].mean(axis=0)
    if sensor == "lightfield":
        camera, margin = scene.camera, scene.render.margin
        floor = truth_noise_floor(LightField(a.astype(np.float32), camera, margin),
                                  LightField(b.astype(np.float32), camera, margin))["max_re"]
    else:  # relative rms noise of the reference (last) plane
        floor = float(np.sqrt(np.mean((a[-1] - b[-1]) ** 2) / 2) / np.mean((a[-1] + b[-1]) / 2))
    return float(floor / np.sqrt(2.0))  # the halves hold half the passes each


def measure(name: str, resolution: int, views: int, sensor: str, samplers, pass_spps, passes: int,
            reference_spp: int, repeats: int, seed: int) -> dict:
    """Every sampler at every pass size on one scene and sensor."""
    scene = scenes.load_scene(name, resolution=resolution, views=views, settings={"seed": seed})
    render.set_variant(scene.render.variant)
    film = sensor_dict(scene, sensor, "independent")["film"]
    film_pixels = int(film["width"]) * int(film["height"])
    ref_pass = pipeline.pass_plan(film_pixels, reference_spp)[0]  # the largest pass the pipeline allows
    start = time.perf_counter()
    ref_films, _, _ = render_set(scene, sensor, ["independent"], ref_pass, max(2, reference_spp // ref_pass),
                                 REFERENCE_STREAM)["independent"]
    reference = ref_films.mean(axis=0)
    reference_var = ref_films.var(axis=0, ddof=1) / ref_films.shape[0]
    ref_seconds = time.perf_counter() - start
    rows = []
    for pass_spp in pass_spps:
        group = []
        for sampler, (films, times, traced) in render_set(scene, sensor, samplers, pass_spp, passes,
                                                          pipeline.LIGHTFIELD_STREAM, repeats).items():
            group.append({"sampler": sampler, "asked_spp": pass_spp, "pass_spp": traced, "passes": passes,
                          "seconds": float(times.sum()), "pass_seconds": times.tolist(),
                          "floor": floor_of(films, scene, sensor),
                          "variance": variance_check(films, reference, reference_var, scene, sensor)})
        base = next((r for r in group if r["sampler"] == "independent"), group[0])
        for r in group:  # against independent at the same pass size
            r["efficiency"] = (base["floor"] ** 2 * base["seconds"]) / (r["floor"] ** 2 * r["seconds"])
            # The same at equal samples (no timing): how many times fewer samples reach the same floor.
            r["sample_efficiency"] = (base["floor"] ** 2 * base["pass_spp"]) / (r["floor"] ** 2 * r["pass_spp"])
            r["valid_variance"] = bool(abs(r["variance"]["ratio"] - 1) <= VALID_RATIO)
        rows += group
    camera = scene.camera
    return {"scene": name, "sensor": sensor, "variant": scene.render.variant, "resolution": list(camera.resolution),
            "views": list(camera.views), "open_views": camera.n_open, "margin": scene.render.margin,
            "film_pixels": film_pixels, "pipeline_pass_spp": pipeline.pass_plan(film_pixels, 1 << 14)[0],
            "reference": {"sampler": "independent", "spp": int(ref_films.shape[0] * ref_pass),
                          "seconds": round(ref_seconds, 3)},
            "rows": rows}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/sampling.json"))
    parser.add_argument("--scene", action="append", dest="scenes", help="Scenes (repeatable; default disks, room).")
    parser.add_argument("--resolution", type=int, default=48)
    parser.add_argument("--views", type=int, default=5)
    parser.add_argument("--sensor", choices=("lightfield", "stack"), action="append", dest="sensors",
                        help="What to render (repeatable; default both).")
    parser.add_argument("--sampler", action="append", dest="samplers", choices=SAMPLERS,
                        help="Samplers (repeatable; default all five).")
    parser.add_argument("--pass-spp", type=int, action="append", dest="pass_spps",
                        help="Samples per pixel of each pass (repeatable; default 4 and 16).")
    parser.add_argument("--seed", type=int, default=0, help="Scene seed of every pass and of the reference.")
    parser.add_argument("--passes", type=int, default=8, help="Independently seeded passes per sampler.")
    parser.add_argument("--reference-spp", type=int, default=1024, help="Samples per pixel of the reference.")
    parser.add_argument("--repeats", type=int, default=1, help="Timed repeats of each pass (the fastest counts).")
    args = parser.parse_args()

    results = [measure(name, args.resolution, args.views, sensor, args.samplers or SAMPLERS,
                       args.pass_spps or (4, 16), args.passes, args.reference_spp, args.repeats, args.seed)
               for name in (args.scenes or ("disks", "room")) for sensor in (args.sensors or ("lightfield", "stack"))]
    for res in results:
        n_y, n_x = res["resolution"]
        print(f"\n{res['scene']} {res['sensor']} ({n_x} x {n_y} px, {res['views'][0]} x {res['views'][1]} views, "
              f"{res['variant']}; reference independent {res['reference']['spp']} spp; the pipeline would trace "
              f"{res['pipeline_pass_spp']} spp per pass at this size)")
        print(f"  {'sampler':<12} {'spp/pass':>8} {'passes':>6} {'floor':>9} {'seconds':>8} {'efficiency':>10} "
              f"{'per spp':>8} {'err/var':>8} {'(views or planes)':>17} valid")
        for r in res["rows"]:
            v = r["variance"]
            print(f"  {r['sampler']:<12} {r['pass_spp']:>8} {r['passes']:>6} {r['floor']:>9.5f} {r['seconds']:>8.2f} "
                  f"{r['efficiency']:>9.2f}x {r['sample_efficiency']:>7.2f}x {v['ratio']:>8.3f} {v['ratio_min']:>8.2f}-{v['ratio_max']:<8.2f} "
                  f"{'yes' if r['valid_variance'] else 'NO'}")
    write_json(args.out, {"settings": vars(args) | {"out": str(args.out)}, "results": results,
                          "provenance": provenance()})
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
