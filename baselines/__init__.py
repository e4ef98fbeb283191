"""Baselines and the benchmark harness: policies x scenarios x seeds -> metrics, and training.

The ``panelnav`` command (:mod:`panelnav.baselines.cli`) runs episodes, benchmarks and
training from the shell.
"""
