"""The analytic forward model against ray tracing: cases, sweeps, per-plane errors and the report."""
