"""Experiments on top of the model: Monte Carlo sweeps, their results, statistics, figures and reports.

This package sits above the pure core and the scenario loader and imports
downward only: :mod:`~cavlc.experiments.plan` (expansion of a sweep into
samples, pure), :mod:`~cavlc.experiments.worker` (one sample -> one result
row, importable by process-pool and Dask workers),
:mod:`~cavlc.experiments.executors` (local pool, in-process, Dask),
:mod:`~cavlc.experiments.results` (streamed Parquet parts, resume,
compaction), :mod:`~cavlc.experiments.stats` (Wilson intervals, per-cell
aggregates), :mod:`~cavlc.experiments.figures` (matplotlib, imported
lazily) and :mod:`~cavlc.experiments.report` (summary.json, report.md,
the reproduction of the paper's numbers).
"""
