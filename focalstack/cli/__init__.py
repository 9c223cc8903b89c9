"""The ``focalstack`` command line.

Each subcommand lives in its own module and is imported only when it runs (or when
its help is shown), so the NumPy-only commands never load Mitsuba. Every error
reaches the user as one line on stderr with exit status 2; an unexpected
exception is reported in one line too (``FOCALSTACK_DEBUG=1`` shows the traceback).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
import threading

import click

from focalstack.errors import FocalstackError

#: Subcommand name -> "module:attribute" of its click command.
COMMANDS = {
    "design": "focalstack.cli.design:design",
    "range": "focalstack.cli.range:range_",
    "refocus": "focalstack.cli.refocus:refocus",
    "views": "focalstack.cli.views:views",
    "stereo": "focalstack.cli.stereo:stereo",
    "depth": "focalstack.cli.depth:depth",
    "synth": "focalstack.cli.synth:synth",
    "import-hci": "focalstack.cli.import_hci:import_hci",
    "import-matlab": "focalstack.cli.import_matlab:import_matlab",
    "render": "focalstack.cli.render:render",
    "validate": "focalstack.cli.validate:validate",
    "study": "focalstack.cli.study:study",
    "recon": "focalstack.cli.recon:recon",
    "score": "focalstack.cli.score:score",
    "compare": "focalstack.cli.compare:compare",
    "view": "focalstack.cli.view:view",
    "info": "focalstack.cli.info:info",
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module, attribute = COMMANDS[name].split(":")
        return getattr(importlib.import_module(module), attribute)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="focalstack")
def cli() -> None:
    """Simulate and invert a focal-stack light-field camera made of transparent detectors.

    Distances are in metres on the command line and in files.
    """


#: Optional dependency -> the extra that installs it.
EXTRAS = {"mitsuba": "render", "drjit": "render", "trimesh": "render", "dask": "studies", "distributed": "studies"}


def _fail(message: str, status: int = 2) -> int:
    click.echo(f"focalstack: error: {message}", err=True)
    return status


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is so that it unwinds as on Ctrl-C (stages and temporaries removed)."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


@contextlib.contextmanager
def _sigterm_unwinds():
    """While a command runs, SIGTERM (``kill``, a batch system's time limit) unwinds like Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI and turn every failure into one line on stderr."""
    debug = os.environ.get("FOCALSTACK_DEBUG") == "1"
    try:
        with _sigterm_unwinds():
            result = cli.main(args=argv, prog_name="focalstack", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except (click.exceptions.Abort, KeyboardInterrupt) as exc:  # click turns Ctrl-C into Abort
        kept = "finished outputs are kept, partial ones were discarded"
        if isinstance(exc, Terminated) or isinstance(exc.__cause__, Terminated):
            return _fail(f"terminated; {kept}", 128 + signal.SIGTERM)
        return _fail(f"interrupted; {kept}", 130)
    except click.ClickException as exc:
        hint = ""
        ctx = getattr(exc, "ctx", None)
        if ctx is not None:
            hint = f" (see '{ctx.command_path} --help')"
        return _fail(exc.format_message().replace("\n", " ") + hint)
    except FocalstackError as exc:
        return _fail(str(exc).replace("\n", " "))
    except ModuleNotFoundError as exc:
        top = (exc.name or "").split(".")[0]
        if top not in EXTRAS:
            if debug:
                raise
            return _fail(f"internal error: {exc} (set FOCALSTACK_DEBUG=1 for the traceback)")
        return _fail(f"this command needs {top}, which is not installed: pip install 'focalstack[{EXTRAS[top]}]'")
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return _fail(f"{where}{exc.strerror or exc}")
    except Exception as exc:  # noqa: BLE001 (the promise is: never a traceback)
        if debug:
            raise
        return _fail(f"internal error: {type(exc).__name__}: {exc} (set FOCALSTACK_DEBUG=1 for the traceback)")
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
