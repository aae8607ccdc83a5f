"""Experiment tooling: evaluation, cross-play, sweeps, reports, the results table and plots."""
