"""``focalstack validate``: the analytic model against the ray tracer, with a report."""

from __future__ import annotations

from pathlib import Path

import click

from focalstack.cli.params import Count, common_options, output_option
from focalstack.output import check_output_folder
from focalstack.progress import progress_bar
from focalstack.provenance import provenance
from focalstack.render import require_renderer
from focalstack.validation.cases import load_case_scene
from focalstack.validation.report import write_report
from focalstack.validation.sweeps import FULL, QUICK, SWEEPS, run_validation


def _views(text: str | None) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        return tuple(sorted({int(v) for v in text.split(",") if v.strip()}))
    except ValueError:
        raise click.BadParameter(f"expected comma-separated integers, got {text!r}", param_hint="--views") from None


@common_options
@click.command()
@click.argument("scene")
@output_option("out_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (default out/validate/SCENE).")
@click.option("--quick", is_flag=True, help="Small sizes (32 px, views 3,5,9, 32 spp) for a check in seconds.")
@click.option("--resolution", type=Count(minimum=8), help="Base pixels per side at the scene's field of view.")
@click.option("--views", "views_text", metavar="N,N,...", help="Views per side of the angular sweep, e.g. 5,7,9,11,15,21.")
@click.option("--base-views", type=Count(minimum=1), help="Views of the base setting (one of --views).")
@click.option("--spp", type=Count(minimum=1), help="Base samples per pixel and view of the light field.")
@click.option("--stack-spp-factor", type=Count(minimum=1),
              help="Stack samples per pixel as a multiple of --spp (default 4: stacks are cheap to render).")
@click.option("--seed", type=Count(0, 2**32 - 2), default=0, show_default=True,
              help="First seed; each setting is rendered with --renders consecutive seeds.")
@click.option("--renders", type=Count(minimum=2), help="Independent renders per setting (noise floor).")
@click.option("--sweep", "sweeps", multiple=True, type=click.Choice(SWEEPS),
              help="Run only these sweeps (repeatable; default all).")
@click.option("-D", "defines", multiple=True, metavar="KEY=VALUE", help="Override a scene-file entry (repeatable).")
def validate(scene: str, out_dir: Path | None, quick: bool, resolution: int | None, views_text: str | None,
             base_views: int | None, spp: int | None, stack_spp_factor: int | None, seed: int, renders: int | None,
             sweeps: tuple[str, ...], defines: tuple[str, ...]) -> None:
    """Render SCENE's light field and focal stacks, apply the analytic model, report the errors.

    Every setting is rendered with independent seeds so that the Monte Carlo noise
    floor stands beside every error. Writes OUT/report.md, OUT/results.json and the
    figures (error against du and dx, error maps of the worst plane).
    """
    import dataclasses


    load_case_scene(scene, defines, resolution=None, views=None)  # a bad scene fails before any output

    sizes = QUICK if quick else FULL
    views = _views(views_text) or sizes.views
    changes = {"resolution": resolution, "spp": spp, "stack_spp_factor": stack_spp_factor, "seeds": renders,
               "views": views,
               "base_views": base_views or (sizes.base_views if sizes.base_views in views else views[len(views) // 2])}
    sizes = dataclasses.replace(sizes, **{k: v for k, v in changes.items() if v is not None})
    require_renderer()
    out_dir = check_output_folder(out_dir or Path("out") / "validate" / Path(scene).stem)  # before minutes of renders
    import time

    start = time.perf_counter()
    with progress_bar(desc=f"validate {scene}", unit="case",
                      bar_format="{desc}: {n} cases, {elapsed} {postfix}") as bar:
        def progress(text: str) -> None:
            bar.set_postfix_str(text.strip())
            if not text.startswith(" "):  # a new case; indented lines are its renders
                bar.update(1)

        results = run_validation(scene, sizes=sizes, overrides=defines, seed=seed, sweeps=sweeps or SWEEPS,
                                 progress=progress)
    seconds = time.perf_counter() - start
    report = write_report(results, out_dir, made_by=provenance(scene=scene, sizes=dataclasses.asdict(sizes),
                                                               overrides=list(defines), seed=seed,
                                                               sweeps=list(sweeps or SWEEPS),
                                                               seconds=round(seconds, 1)))
    click.echo(f"validated {scene} in {seconds:.0f} s: {len(results['rows'])} settings -> {report}")
