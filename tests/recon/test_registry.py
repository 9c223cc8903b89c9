"""The solver registry: a solver added in one place is found by ``--solver``, its help, its checks and ``reconstruct()``.

The toy solver is the least-squares multiple of the back-projection, ``c A^T y``; the oracle is the same
library function called by hand on the weighted problem the pipeline builds, so what is tested is the
dispatch (the registry record reaches the solve with the pipeline's problem), not the formula.
"""

import numpy as np
import pytest
from test_recon_cli import CAMERA, smooth_lightfield

from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, read_lightfield, write_stack
from focalstack.recon import registry
from focalstack.recon.history import History, Recorder
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.problem import Solver
from focalstack.recon.reconstruct import problem, reconstruct
from focalstack.recon.solvers import scaled_backprojection


def backprojection(prob, *, iterations=None, lambda_=None, truth=None, score=None, callback=None):
    """``c A^T y`` in one step: a solver that takes no parameter."""
    history = History("backprojection", {})
    record = Recorder(history, prob.operator, truth, score, callback)
    x = scaled_backprojection(prob.operator, prob.data)
    norm = float(np.linalg.norm(prob.operator.forward(x) - prob.data))
    record(x, norm, 0.5 * norm**2)
    return x, history


TOY = Solver("backprojection", backprojection, "the least-squares multiple of A^T y (a toy solver of the tests)")


@pytest.fixture
def toy(monkeypatch):
    """The toy solver registered for one test (``registry.register``), and removed after it."""
    monkeypatch.setattr(registry, "SOLVERS", dict(registry.SOLVERS))
    return registry.register(TOY)


@pytest.fixture(scope="module")
def stack():
    op = FocalStackOperator(CAMERA)
    data = op.forward(smooth_lightfield(CAMERA, op.margin)).astype(np.float32)
    return FocalStack(data, CAMERA, "matched", {"made": "test"})


def test_a_registered_solver_is_in_the_help_and_runs_from_the_command_line(toy, stack, tmp_path, capsys):
    assert main(["recon", "--help"]) == 0
    help_text = " ".join(capsys.readouterr().out.split())  # the help wraps its lines
    assert "backprojection" in help_text and "a toy solver of the tests" in help_text
    write_stack(tmp_path / "stack.exr", stack)
    assert main(["recon", str(tmp_path / "stack.exr"), "-o", str(tmp_path / "lf.exr"),
                 "--solver", "backprojection"]) == 0
    lf = read_lightfield(tmp_path / "lf.exr")
    assert lf.extra["reconstruction"]["solver"] == "backprojection"
    _, problems, _ = problem(stack)
    expected = scaled_backprojection(problems[0].operator, problems[0].data)
    np.testing.assert_allclose(lf.data, expected.astype(np.float32), rtol=1e-6, atol=1e-7)


def test_a_registered_solver_runs_through_reconstruct_and_its_record_checks_the_overrides(toy, stack):
    lf = reconstruct(stack, solver="backprojection")
    _, problems, _ = problem(stack)
    np.testing.assert_allclose(lf.data, scaled_backprojection(problems[0].operator, problems[0].data), rtol=1e-6)
    with pytest.raises(FocalstackError, match="--iterations does not apply to the backprojection solver"):
        reconstruct(stack, solver="backprojection", iterations=3)
    with pytest.raises(FocalstackError, match="--lambda does not apply to backprojection"):
        reconstruct(stack, solver="backprojection", lambda_=0.1)


def test_unregistered_and_duplicate_solvers_are_refused_in_one_line(stack, capsys, tmp_path):
    with pytest.raises(FocalstackError, match=r"unknown solver 'backprojection' \(choose from tv, prior"):
        reconstruct(stack, solver="backprojection")
    write_stack(tmp_path / "stack.exr", stack)
    assert main(["recon", str(tmp_path / "stack.exr"), "-o", str(tmp_path / "lf.exr"), "--solver", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown solver 'nope'" in err and not (tmp_path / "lf.exr").exists()
    with pytest.raises(FocalstackError, match="registered already"):
        registry.register(Solver("prior", backprojection, "a second prior"))


def test_every_registered_solver_states_its_defaults():
    """The CLI's help and checks come from the records: each one says what it is and what it takes."""
    for name, record in registry.SOLVERS.items():
        assert record.name == name and record.summary and callable(record.run)
        assert record.iterations is None or record.iterations >= 1
        assert record.recorded_iterations() >= 1
    assert registry.DEFAULT_SOLVER in registry.SOLVERS
