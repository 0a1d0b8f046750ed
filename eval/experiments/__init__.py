"""The paper's experiments as commands: sweeps of missions on Dask, their tables, figures and report.

spec     the experiment file (TOML): the grid, overrides, one optional extra axis; validation
sweep    runs the grid on Dask distributed, one folder per run named by its config's hash
gather   the tidy tables: a row per run, and metric means over time
figures  the paper's Figs. 2-4 per city, and one summary figure
findings the paper's eight findings, each evaluated on the tables by code
report   REPORT.md: cities, final metrics, verdicts
cli      the `sweep`, `gather`, `plot` and `report` subcommands
"""
