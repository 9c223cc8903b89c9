"""``focalstack study``: run (or resume) one of the studies and write its report."""

from __future__ import annotations

import click

from focalstack.cli.params import Count, common_options, output_option
from focalstack.studies import run_study

#: Kept here (not imported from recon.studies) so that --help loads nothing heavy.
STUDY_NAMES = ("speed-accuracy", "planes", "noise", "stability", "adaptive", "scaling", "design")


@common_options
@click.command()
@click.argument("name", type=click.Choice(STUDY_NAMES))
@output_option("out", type=click.Path(file_okay=False), default="out/study", show_default=True,
              help="Parent folder; the study writes OUT/NAME/ (plots, results.json, summary.md, points/).")
@click.option("--scheduler", default="local", show_default=True,
              help="'local' (a Dask LocalCluster of spawned workers), 'sync' (in this process) or the address "
                   "of a running Dask scheduler (tcp://host:8786).")
@click.option("--workers", "n_workers", type=Count(minimum=1), help="Local worker processes (default: min(2, cores); "
                                                        "timing studies use 1).")
@click.option("--quick", is_flag=True, help="The small configuration (minutes on a laptop).")
@click.option("--resolution", type=Count(minimum=1), help="Pixels per side of the study grid (overrides the configuration).")
@click.option("--scene", help="The scene of a one-scene study (planes, scaling), e.g. 'disks' for a wide working range; "
                             "give it its own -o, since a study folder holds one configuration's points.")
@click.option("--own-truths", is_flag=True,
              help="Score every design against a light field ray traced on its own reference plane, not the truth "
                   "resampled along the rays (planes; the design study always does): one more light field a design.")
@click.option("--no-progress", is_flag=True, hidden=True, help="The older spelling of -q.")
def study(name: str, out: str, scheduler: str, n_workers: int | None, quick: bool, resolution: int | None,
          scene: str | None, own_truths: bool, no_progress: bool) -> None:
    """Run study NAME through a Dask sweep; finished points are kept, so a rerun resumes.

    \b
    speed-accuracy  time against max refocusing error for every solver (Pareto front)
    planes          max refocusing error against the number of planes, fitted RE = a N^-b
    noise           error against photon budget for 1-3 graphene layers, automatic regularisation
    stability       failure boundaries and the toolkit's messages there
    adaptive        automatic angular resolution / spp / model choice against fixed settings
    scaling         time and memory of every step against pixels x views, fitted exponents
    design          the optimised plane placement against the rule's, ray traced (predicted vs measured)
    """

    result = run_study(name, out, quick=quick, scheduler=scheduler, n_workers=n_workers,
                       progress=not no_progress, resolution=resolution, scene=scene, own_truths=own_truths or None)
    click.echo(f"{name}: {result['ran']} points run, {result['skipped']} reused; report in "
               f"{result['directory']}/summary.md")
