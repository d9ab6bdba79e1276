"""Benchmarks: `python -m benchmarks` (or `make bench`) runs every registered benchmark and writes
one report to benchmarks/results/ (report.md, report.json, throughput.png).

A benchmark is a function returning a dict of rows, {row name: {column: scalar}}; rows with
`series`, `num_envs` and `steps_per_s` columns are drawn in the throughput plot. Register new
ones in `benchmarks/__main__.py`.
"""
