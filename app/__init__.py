"""The application layer: run configuration, estimator registry, pipeline, summary, report, CLI.

It imports every layer below it (core, stages, solvers) and nothing imports it except
``diacube.benchmarks``.
"""
