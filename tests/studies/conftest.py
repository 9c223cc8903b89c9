"""Fixtures shared by the study tests."""

import pytest


@pytest.fixture
def drjit_threads():
    """Sweeps of rendering tasks pin Dr.Jit's thread pool; give the other tests theirs back."""
    from focalstack.render.llvm import configure

    configure()  # before Dr.Jit loads
    import drjit as dr

    before = dr.thread_count()
    yield
    dr.set_thread_count(before)
