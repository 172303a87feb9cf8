"""What a run leaves behind: the trace file, the Rerun recording and the run summary.

- :mod:`~cavlc.outputs.tracefile`: per-step trace files (CSV, Parquet) and atomic publishing;
- :mod:`~cavlc.outputs.recording`: the Rerun recording of a run and its blueprint;
- :mod:`~cavlc.outputs.summary`: what a run reports, as a table or JSON.

These read the core's results (:mod:`cavlc.core`) and the scenario language
(:mod:`cavlc.scenario`); the core imports nothing of them.
"""
