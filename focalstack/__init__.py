"""focalstack: simulate and invert a focal-stack light-field camera of transparent detectors.

The distribution installs one import package, ``focalstack``. Its root holds the shared core
that every part uses (:mod:`~focalstack.camera`, :mod:`~focalstack.placement`,
:mod:`~focalstack.files`, :mod:`~focalstack.output`, :mod:`~focalstack.provenance`,
:mod:`~focalstack.checks`, :mod:`~focalstack.errors`, :mod:`~focalstack.noise`,
:mod:`~focalstack.limits`, :mod:`~focalstack.hci`, :mod:`~focalstack.plotting`); beside it:

:mod:`focalstack.recon`
    the inversion (operators, solvers, priors, the pipeline, metrics); NumPy and SciPy only.
:mod:`focalstack.render`
    the Mitsuba 3 sensor plugins and the rendering pipeline (extra ``focalstack[render]``).
:mod:`focalstack.scenes`
    scene descriptions (TOML) and their trimesh builders (trimesh comes with ``[render]``).
:mod:`focalstack.lightfield`
    what a light field gives: refocusing, views, stereo, depth, stack synthesis, the viewer,
    the comparison report.
:mod:`focalstack.design`, :mod:`focalstack.ranging`, :mod:`focalstack.studies`, :mod:`focalstack.validation`
    camera sampling design, the depth-ranging instrument, the studies (on Dask) and the
    analytic model against ray tracing.
:mod:`focalstack.cli`
    the ``focalstack`` command line, one module per subcommand (``python -m focalstack``).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("focalstack")
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
