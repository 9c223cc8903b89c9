"""focalstack.recon: the inversion, from a focal stack to its light field.

The analytic forward model and its adjoint (:mod:`~focalstack.recon.operators`,
:mod:`~focalstack.recon.linop`), resampling and weighting, regularisation, the solvers
(:mod:`~focalstack.recon.solvers`, :mod:`~focalstack.recon.priors`,
:mod:`~focalstack.recon.layer_tv`, collected in :mod:`~focalstack.recon.registry`), the
pipeline :func:`reconstruct` and the refocusing-error metric. Depends on NumPy, SciPy and
the shared core only: never on Mitsuba, Dask, click, the CLI, ``render`` or ``scenes``.
"""

from focalstack.recon.linop import LinearOperator, dot_test
from focalstack.recon.metrics import refocusing_error, score_lightfield
from focalstack.recon.operators import FocalStackOperator, refocus_operator
from focalstack.recon.problem import Problem, Solver
from focalstack.recon.reconstruct import reconstruct, trivial_lightfield
from focalstack.recon.registry import SOLVERS, register

__all__ = ["SOLVERS", "FocalStackOperator", "LinearOperator", "Problem", "Solver", "dot_test", "reconstruct",
           "refocus_operator", "refocusing_error", "register", "score_lightfield", "trivial_lightfield"]
