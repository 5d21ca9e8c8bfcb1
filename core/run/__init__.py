"""Run a matrix: datasets, fitting and calibration, then test episodes, into the store.

Work is split into content-addressed units so a re-run skips what is stored and a killed
run loses at most its in-flight episodes. Workers are separate processes (spawned); only the
parent writes to SQLite. Every random choice derives from (cell content, episode index), so
results do not depend on the worker count or completion order.

`jobs`: the work a cell needs; `tasks`: what a worker does with it; `executors`: where tasks
run (a local process pool or Ray); `scheduler`: the order they run in and what is stored;
`provenance`: what a run's results come from; `summary`: what a run reports.
"""
