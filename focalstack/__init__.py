"""focalstack: simulate and invert a focal-stack light-field camera of transparent detectors.

The distribution installs one import package, ``focalstack``, with three parts:

:mod:`focalstack.recon`
    the NumPy/SciPy core (camera, placement, files, operators, solvers, metrics,
    products, the command line); needs no renderer.
:mod:`focalstack.render`
    the Mitsuba 3 sensor plugins and the rendering pipeline (extra ``focalstack[render]``).
:mod:`focalstack.scenes`
    scene descriptions (TOML) and their trimesh builders (trimesh comes with ``[render]``).

``python -m focalstack`` is the ``focalstack`` command line.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("focalstack")
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
