"""``focalstack range``: ranging a point source with two stacked transparent detectors (issue 6)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from typing import Any

import click
import numpy as np

from focalstack.checks import check_keys
from focalstack.cli.params import Count, common_options, output_option
from focalstack.errors import FocalstackError
from focalstack.output import refuse_overwrite, strict_json, write_json
from focalstack.plotting import new_figure, save_figure
from focalstack.provenance import provenance
from focalstack.ranging.inversion import Localisation, calibrate, find_peaks, full_width_half_maximum, localise
from focalstack.ranging.model import RangingSetup, detector_signals
from focalstack.render.ranging_trace import monte_carlo_variance, raytrace_sweep
from focalstack.scenes import SCENE_DIR, available, scene_path

_TABLES = ("scene", "lens", "detectors", "source", "noise", "sweep", "inversion", "array", "render")


def load_ranging_scene(name_or_path: str) -> tuple[dict[str, Any], str]:
    """Read a ranging scene (a shipped name such as ``ranging`` or a ``.toml`` path) and check its tables."""

    path = scene_path(name_or_path, kind="ranging")
    try:
        source = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise FocalstackError(f"{path.name}: malformed TOML: {exc}") from None
    if "camera" in source and "lens" not in source:
        raise FocalstackError(f"{path.name}: a camera scene, not a ranging experiment: use 'focalstack render "
                              f"{path.stem if path.parent == SCENE_DIR else path}' (ranging scenes: "
                              f"{', '.join(available('ranging'))})")
    try:
        check_keys("scene file", source, _TABLES, ("lens", "detectors", "source", "noise", "sweep", "inversion"))
        check_keys("sweep", source["sweep"], ("near", "far", "positions"), ("near", "far"))
        check_keys("inversion", source["inversion"], ("samples", "max_standard_error", "consistency", "seed"),
                   ("max_standard_error",))
        check_keys("array", source.get("array", {}), ("pixels", "lateral", "depths"))
        check_keys("render", source.get("render", {}), ("spp", "variant", "seed"))
        RangingSetup.from_scene(source)
    except FocalstackError as exc:
        raise FocalstackError(f"{path.name}: {exc}") from None
    return source, str(path)


def _localisation(setup: RangingSetup, table: dict[str, Any], inversion: dict[str, Any], seed: int,
                  near: float, far: float) -> Localisation:
    """Locate every (lateral, depth) source of the ``[array]`` table from noisy array images."""
    arrays = setup.with_pixels(tuple(table.get("pixels", (4, 4))))
    calibration = calibrate(arrays, near, far, samples=int(inversion.get("samples", 1201)),
                            max_standard_error=inversion["max_standard_error"],
                            consistency=inversion.get("consistency", 5.0))
    truth, found, reasons = [], [], []
    noise = arrays.noise(seed)
    positions = [(tuple(xy), z) for xy in table.get("lateral", [(0.0, 0.0)]) for z in table.get("depths", [])]
    images = [detector_signals(arrays, z, lateral=xy)[:, 0] for xy, z in positions]
    noisy = noise.apply(np.array(images)) if images else []
    for (xy, z), image in zip(positions, noisy):
        estimate, reason = localise(arrays, calibration, image)
        truth.append([xy[0], xy[1], z])
        found.append(estimate)
        reasons.append(reason)
    return Localisation(np.array(truth).reshape(-1, 3), np.array(found).reshape(-1, 3), tuple(reasons))


def _nan_to_none(values: np.ndarray) -> list:
    return [None if not math.isfinite(v) else float(v) for v in np.ravel(values)]


@common_options
@click.command(name="range")
@click.argument("scene")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object (metres, amperes).")
@output_option("out", type=click.Path(dir_okay=False), help="Also write the JSON object, with provenance, here.")
@click.option("--plot", type=click.Path(dir_okay=False), help="Draw both detectors' signals against distance (PNG).")
@click.option("--positions", type=Count(minimum=5), help="Source positions of the sweep [default: the scene's].")
@click.option("--spp", type=Count(minimum=1), help="Ray-tracing samples per pixel [default: the scene's].")
@click.option("--seed", type=Count(minimum=0), help="Seed of the ray tracing and of the noise [default: the scene's].")
@click.option("--no-raytrace", is_flag=True, help="Skip Mitsuba: analytic model only.")
@click.option("--variant", help="Mitsuba JIT variant [default: the scene's, else llvm_ad_mono].")
def range_(scene: str, as_json: bool, out: str | None, plot: str | None, positions: int | None, spp: int | None,
           seed: int | None, no_raytrace: bool, variant: str | None) -> None:
    """Range a point source on the axis with the two stacked detectors of SCENE (e.g. 'ranging').

    Sweeps the source from far to near, ray traces both detectors with Mitsuba and
    evaluates the analytic model (geometric spot plus diffraction), reports each
    peak against the thin-lens conjugate and its axial FWHM against the Rayleigh
    range, inverts the normalised difference of noisy detector readings to a
    distance, and locates sources in 3D with the [array] detector arrays.
    The ray-traced sweep, with the same seeded detector noise, is inverted too,
    against the geometric model (the ray tracer has no diffraction): its error
    and its bias against the analytic inversion are reported per distance.
    """
    source, path = load_ranging_scene(scene)
    refuse_overwrite([path], [w for w in (out, plot) if w])
    setup = RangingSetup.from_scene(source)
    inversion = source["inversion"]
    run = _sweep(source, positions=positions, seed=seed, spp=spp, variant=variant)
    distances = run.distances

    analytic = detector_signals(setup, distances).sum(axis=(2, 3))
    geometric = detector_signals(setup, distances, diffraction=False).sum(axis=(2, 3))
    calibration_options = _calibration_options(inversion)
    calibration = calibrate(setup, run.near, run.far, **calibration_options)
    noisy = setup.noise(run.seed).apply(analytic)
    found = calibration.estimate(noisy[0], noisy[1])
    raytraced, traced = (None, None) if no_raytrace else _raytrace(setup, run, calibration_options,
                                                                   progress=not as_json)
    located = _localisation(setup, source["array"], inversion, run.seed, run.near, run.far) \
        if "array" in source else None
    result = _result(path, setup, distances, analytic=analytic, geometric=geometric, raytraced=raytraced,
                     calibration=calibration, noisy=noisy, found=found, traced=traced, located=located,
                     misranged_limit=calibration.consistency * inversion["max_standard_error"])
    if out:
        write_json(out, result | {"provenance": provenance(scene=path, spp=None if no_raytrace else run.spp,
                                                            seed=run.seed,
                                                            variant=None if no_raytrace else run.variant)})
    if plot:
        plot_ranging(setup, distances, analytic, geometric, raytraced, calibration, plot)
    if as_json:
        click.echo(strict_json(result))
        return
    _report(setup, result, located, out, plot)


@dataclass(frozen=True)
class _Sweep:
    """The sweep of one ranging run: its ends [m], the source distances (far to near), seed, spp and variant."""

    near: float
    far: float
    distances: np.ndarray
    seed: int
    spp: int
    variant: str


def _sweep(source: dict[str, Any], *, positions: int | None, seed: int | None, spp: int | None,
           variant: str | None) -> _Sweep:
    """The sweep the options ask for, the scene's tables filling in what they leave out."""
    sweep, inversion, render_table = source["sweep"], source["inversion"], source.get("render", {})
    near, far = float(sweep["near"]), float(sweep["far"])
    n = positions or int(sweep.get("positions", 81))
    return _Sweep(near=near, far=far,
                  distances=np.linspace(far, near, n),  # from far to near, as the source moves
                  seed=int(inversion.get("seed", 0)) if seed is None else seed,
                  spp=int(render_table.get("spp", 65536)) if spp is None else spp,
                  variant=variant or render_table.get("variant", "llvm_ad_mono"))


def _calibration_options(inversion: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of :func:`calibrate` that the ``[inversion]`` table sets."""
    return {"samples": int(inversion.get("samples", 1201)),
            "max_standard_error": inversion["max_standard_error"],
            "consistency": inversion.get("consistency", 5.0)}


def _raytrace(setup: RangingSetup, run: _Sweep, calibration_options: dict[str, Any], *,
              progress: bool) -> tuple[np.ndarray, dict[str, Any]]:
    """Ray trace the sweep; its signals, and their noisy readings inverted against the geometric model."""
    pixels = raytrace_sweep(setup, run.distances, spp=run.spp, seed=run.seed, variant=run.variant,
                            progress=progress)
    raytraced = pixels.sum(axis=(2, 3))
    # The ray tracer has no diffraction: invert against the geometric model, with the same
    # seeded detector noise, and let the consistency test know the Monte Carlo noise.
    geometric_calibration = calibrate(setup, run.near, run.far, diffraction=False, **calibration_options)
    traced_noisy = setup.noise(run.seed).apply(raytraced)
    traced_found = geometric_calibration.estimate(
        traced_noisy[0], traced_noisy[1],
        extra_variance=monte_carlo_variance(setup, pixels, run.spp).sum(axis=(2, 3)))
    return raytraced, {"noisy": traced_noisy, "found": traced_found, "calibration": geometric_calibration}


def _result(path: str, setup: RangingSetup, distances: np.ndarray, *, analytic: np.ndarray, geometric: np.ndarray,
            raytraced: np.ndarray | None, calibration, noisy: np.ndarray, found, traced: dict[str, Any] | None,
            located: Localisation | None, misranged_limit: float) -> dict[str, Any]:
    """The JSON object of a ranging run: signals and peaks, both inversions, the 3D localisation, the setup."""
    return {
        **_signal_entries(path, setup, distances, analytic=analytic, geometric=geometric, raytraced=raytraced),
        **_inversion_entries(distances, calibration=calibration, noisy=noisy, found=found,
                             misranged_limit=misranged_limit),
        **_raytraced_inversion(traced, distances, found.distance, misranged_limit),
        "localisation_3d": _localisation_entry(located),
        "setup": setup.to_dict(),
        "units": {"distances": "m", "signals": "A (photocurrent)", "estimate_error": "m"},
    }


def _signal_entries(path: str, setup: RangingSetup, distances: np.ndarray, *, analytic: np.ndarray,
                    geometric: np.ndarray, raytraced: np.ndarray | None) -> dict[str, Any]:
    """The JSON entries of the sweep's signals: the distances, each model's signals, peaks and FWHM."""
    z_r = float(setup.rayleigh_range())
    fwhm = [full_width_half_maximum(distances[::-1], s[::-1]) for s in analytic]
    measured = raytraced if raytraced is not None else analytic
    return {
        "scene": path,
        "distances": distances.tolist(),
        "normalised_distances": setup.normalise(distances).tolist(),
        "signals": measured.tolist(),
        "signals_from": "raytraced" if raytraced is not None else "analytic",
        "analytic_signals": analytic.tolist(),
        "geometric_signals": geometric.tolist(),
        "peaks": find_peaks(distances[::-1], measured[:, ::-1]).tolist(),
        "analytic_peaks": find_peaks(distances[::-1], analytic[:, ::-1]).tolist(),
        "predicted_peaks": setup.conjugates.tolist(),
        "rayleigh_range": z_r,
        "fwhm": fwhm,
        "fwhm_rayleigh": [w / z_r for w in fwhm],
    }


def _inversion_entries(distances: np.ndarray, *, calibration, noisy: np.ndarray, found,
                       misranged_limit: float) -> dict[str, Any]:
    """The JSON entries of the inversion of the noisy analytic sweep: usable range, errors and failures."""
    error = found.distance - distances
    inside = calibration.inside(distances)
    return {
        "usable_range": list(calibration.usable_range),
        "noisy_signals": noisy.tolist(),
        "estimate_error": _nan_to_none(error),
        "estimate_status": [r or "ok" for r in found.reason],
        "accepted_outside": int(np.sum(found.valid & ~inside)),
        "misranged": int(np.sum(np.abs(np.nan_to_num(error)) > misranged_limit)),
        "rms_error_inside": float(np.sqrt(np.nanmean(error[inside] ** 2))) if inside.any() else None,
    }


def _localisation_entry(located: Localisation | None) -> dict[str, Any] | None:
    """The JSON entry of the 3D localisation (None without an ``[array]`` table)."""
    if located is None:
        return None
    return {"truth": located.truth.tolist(), "estimate": [_nan_to_none(e) for e in located.estimate],
            "error": [_nan_to_none(e) for e in located.error], "status": [r or "ok" for r in located.reason],
            **located.summary()}


def _micrometres(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e6:+.2f}"


def _raytraced_inversion(traced: dict[str, Any] | None, distances: np.ndarray, analytic_estimate: np.ndarray,
                         misranged_limit: float) -> dict[str, Any]:
    """The JSON entries of the inversion of the noisy ray-traced sweep (all None without ray tracing).

    ``raytraced_estimate_error`` is the estimate minus the true distance and
    ``raytraced_bias`` the estimate minus the analytic inversion's [m], per distance,
    None where either gives no estimate (outside its usable range).
    """
    keys = ("raytraced_noisy_signals", "raytraced_calibration", "raytraced_usable_range", "raytraced_estimate_error",
            "raytraced_bias", "raytraced_estimate_status", "raytraced_rms_error_inside", "raytraced_accepted_outside",
            "raytraced_misranged")
    if traced is None:
        return dict.fromkeys(keys)
    found, cal = traced["found"], traced["calibration"]
    error = found.distance - distances
    inside = cal.inside(distances)
    return dict(zip(keys, (
        traced["noisy"].tolist(), "geometric (diffraction=False: the ray tracer has no diffraction)",
        list(cal.usable_range), _nan_to_none(error), _nan_to_none(found.distance - analytic_estimate),
        [r or "ok" for r in found.reason],
        float(np.sqrt(np.nanmean(error[inside] ** 2))) if np.isfinite(error[inside]).any() else None,
        int(np.sum(found.valid & ~inside)),
        int(np.sum(np.abs(np.nan_to_num(error)) > misranged_limit)))))


def _report(setup: RangingSetup, result: dict[str, Any], located: Localisation | None, out: str | None,
            plot: str | None) -> None:
    z_r = result["rayleigh_range"]
    click.echo(f"ranging: f = {setup.focal_length * 1e3:.1f} mm, D = {setup.aperture_diameter * 1e3:.1f} mm, "
               f"source {setup.source_diameter * 1e6:.0f} um at {setup.wavelength * 1e9:.1f} nm, "
               f"Rayleigh range {z_r * 1e6:.1f} um, signals {result['signals_from']}")
    click.echo(f"{'detector':>8} {'F [mm]':>9} {'conjugate [mm]':>15} {'peak [mm]':>10} {'analytic [mm]':>14} "
               f"{'FWHM [mm]':>10} {'FWHM/z_R':>9}")
    for i in range(2):
        click.echo(f"{i + 1:>8} {setup.distances[i] * 1e3:>9.3f} {result['predicted_peaks'][i] * 1e3:>15.4f} "
                   f"{result['peaks'][i] * 1e3:>10.4f} {result['analytic_peaks'][i] * 1e3:>14.4f} "
                   f"{result['fwhm'][i] * 1e3:>10.4f} {result['fwhm_rayleigh'][i]:>9.2f}")
    lo, hi = result["usable_range"]
    rms = result["rms_error_inside"]
    click.echo(f"usable range {lo * 1e3:.4f} to {hi * 1e3:.4f} mm ({(hi - lo) * 1e3:.3f} mm); rms error inside "
               f"{'n/a' if rms is None else f'{rms * 1e6:.2f} um'}; outside: "
               f"{sum(s != 'ok' for s in result['estimate_status'])} reported as outside, "
               f"{result['accepted_outside']} accepted just outside, {result['misranged']} mis-ranged")
    if result["raytraced_estimate_error"] is not None:
        lo, hi = result["raytraced_usable_range"]
        rms = result["raytraced_rms_error_inside"]
        click.echo(f"ray-traced inversion, {result['raytraced_calibration']}: usable range {lo * 1e3:.4f} to "
                   f"{hi * 1e3:.4f} mm; rms error inside {'n/a' if rms is None else f'{rms * 1e6:.2f} um'}; "
                   f"{result['raytraced_accepted_outside']} accepted outside, {result['raytraced_misranged']} "
                   "mis-ranged (Monte Carlo noise widens the total-signal test)")
        click.echo(f"{'z [mm]':>9} {'analytic error [um]':>20} {'ray-traced error [um]':>22} {'bias [um]':>10}")
        for z, e, t, b in zip(result["distances"], result["estimate_error"], result["raytraced_estimate_error"],
                              result["raytraced_bias"]):
            if e is not None or t is not None:
                click.echo(f"{z * 1e3:>9.4f} {_micrometres(e):>20} {_micrometres(t):>22} {_micrometres(b):>10}")
    if located is not None:
        summary = located.summary()
        rms3 = summary["rms_error"]
        click.echo(f"3D ({summary['located']}/{summary['positions']} located): "
                   f"rms error x {rms3['x'] * 1e6:.2f} um, y {rms3['y'] * 1e6:.2f} um, z {rms3['z'] * 1e6:.2f} um")
    for what, where in (("json", out), ("plot", plot)):
        if where:
            click.echo(f"{what}: {where}")


def plot_ranging(setup: RangingSetup, distances: np.ndarray, analytic: np.ndarray, geometric: np.ndarray,
                 raytraced: np.ndarray | None, calibration, path: str) -> None:
    """Both detectors against distance: ray traced (points), analytic with and without diffraction (lines).

    The top axis gives the distance in Rayleigh ranges from the mid-conjugate; the
    shaded band is the usable range, the dotted lines the thin-lens conjugates.
    """
    fig = new_figure(7.0, 4.8)
    ax = fig.add_subplot()
    mm = distances * 1e3
    colours = ("tab:blue", "tab:red")
    for i, colour in enumerate(colours):
        ax.plot(mm, analytic[i] * 1e9, color=colour, lw=1.8, label=f"detector {i + 1}, analytic")
        ax.plot(mm, geometric[i] * 1e9, color=colour, lw=1, ls="--", label=f"detector {i + 1}, geometric only")
        if raytraced is not None:
            ax.plot(mm, raytraced[i] * 1e9, "o", ms=3, color=colour, label=f"detector {i + 1}, ray traced")
        ax.axvline(setup.conjugates[i] * 1e3, color=colour, ls=":", lw=1)
    lo, hi = calibration.usable_range
    ax.axvspan(lo * 1e3, hi * 1e3, color="0.85", zorder=0, label="usable range")
    ax.set_xlabel("object distance z [mm]")
    ax.set_ylabel("photocurrent [nA]")
    ax.set_xlim(mm.min(), mm.max())
    top = ax.secondary_xaxis("top", functions=(lambda x: setup.normalise(np.asarray(x) / 1e3),
                                               lambda t: (setup.mid_conjugate + np.asarray(t) * setup.rayleigh_range()) * 1e3))
    top.set_xlabel(r"$(z - z_\mathrm{mid}) / z_R$")
    ax.legend(fontsize=7, loc="upper right")
    save_figure(fig, path)
