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

The main functions are also at the top level, imported on first use (``import focalstack``
stays light and never loads Mitsuba)::

    import focalstack as fs
    scene = fs.load_scene("disks", resolution=64, views=7)
    rendered = fs.render_scene(scene)                   # the truth at the spp its noise floor needs
    lf = fs.reconstruct(rendered.stack)                 # the default solver, parameters from the data
    print(fs.score_lightfield(lf, rendered.lightfield)["max_re"])
"""

import importlib
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("focalstack")
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "0+unknown"

#: Top-level name -> the module that defines it.
_API = {
    "Camera": "focalstack.camera",
    "FocalStack": "focalstack.files", "LightField": "focalstack.files",
    "read_stack": "focalstack.files", "write_stack": "focalstack.files",
    "read_lightfield": "focalstack.files", "write_lightfield": "focalstack.files",
    "add_noise": "focalstack.noise", "declare_noise": "focalstack.noise", "NoiseModel": "focalstack.noise",
    "load_scene": "focalstack.scenes",
    "render_scene": "focalstack.simulation",
    "synthesize_stack": "focalstack.lightfield.synthesis",
    "refocus": "focalstack.lightfield.products",
    "reconstruct": "focalstack.recon.reconstruct", "trivial_lightfield": "focalstack.recon.reconstruct",
    "score_lightfield": "focalstack.recon.metrics", "refocusing_error": "focalstack.recon.metrics",
    "truth_noise_floor": "focalstack.recon.metrics",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'focalstack' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
