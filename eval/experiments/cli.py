"""`urbansim sweep`, `gather`, `plot` and `report`: added to the command line by `add_parsers`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Callable

from urbansim.errors import ConfigError


def add_parsers(sub: argparse._SubParsersAction, formatter: Callable[[str], argparse.HelpFormatter]) -> None:
    p = sub.add_parser("sweep", formatter_class=formatter, help="run an experiment's grid of missions on Dask",
                       description="Run every mission of an experiment file (TOML; see experiments/paper.toml) "
                                   "on Dask distributed: an embedded LocalCluster on 127.0.0.1 with one "
                                   "single-threaded worker process per core, or an existing cluster with "
                                   "--scheduler. Each finished run is written atomically to DIR/runs/<hash of "
                                   "its config>/; a rerun skips finished runs. Ends by gathering the tables.")
    p.add_argument("experiment", metavar="EXPERIMENT.toml", help="the experiment file")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep folder (created if missing; reused to resume)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the embedded cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="use the Dask scheduler at this address instead of an embedded cluster")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--flight-logs", action="store_true",
                   help="also write each run's flight log (run.mcap, 20-35 MB a 15000-tick run, about 10 %% "
                        "of its CPU time); off, a run writes metrics.json and timeseries.csv only")
    p.set_defaults(func=cmd_sweep)

    for name, help_text, func in (
            ("gather", "write DIR/runs.csv, overtime.csv.gz and series.csv.gz from a sweep folder", cmd_gather),
            ("plot", "draw the paper's Figs. 2-4 per city and a summary figure (PNG and PDF)", cmd_plot),
            ("report", "write DIR/REPORT.md: cities, final metrics, and a verdict on each of the paper's findings",
             cmd_report)):
        q = sub.add_parser(name, formatter_class=formatter, help=help_text, description=help_text + ".")
        q.add_argument("dir", metavar="DIR", help="the --out folder of `urbansim sweep`")
        q.set_defaults(func=func)


def cmd_sweep(args: argparse.Namespace) -> int:
    from eval.experiments.gather import gather
    from eval.experiments.spec import load_experiment
    from eval.experiments.sweep import MANIFEST_FILE, run_sweep
    from eval.outputs import check_folder

    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"must be a whole number >= 1, got {args.workers}")
    check_folder(args.out, "--out", (MANIFEST_FILE,))
    experiment = load_experiment(args.experiment)
    summary = run_sweep(experiment, args.out, workers=args.workers, scheduler=args.scheduler,
                        progress=not args.quiet, flight_logs=args.flight_logs)
    for line in summary.lines():
        print(line)
    info = gather(args.out)
    print(f"gathered {info['finished_runs']} of {info['planned_runs']} runs into {Path(args.out) / 'runs.csv'} "
          f"and overtime.csv.gz; next: urbansim plot {args.out}; urbansim report {args.out}")
    return 1 if summary.failed else 0


def cmd_gather(args: argparse.Namespace) -> int:
    from eval.experiments.gather import gather

    info = gather(args.dir)
    print(json.dumps(info))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from eval.experiments.figures import plot_all
    from eval.experiments.gather import load_tables, manifest

    runs, overtime, info = load_tables(args.dir)
    axes = info.get("axes") or manifest(Path(args.dir)).get("axes")
    written = plot_all(Path(args.dir), runs, overtime, info.get("axis"), axes=axes)
    print(f"wrote {len(written)} files into {Path(args.dir) / 'figures'}")
    return 0


def _experiment_name(out: Path) -> str:
    """The name in the folder's copy of its experiment file (a results folder without its manifest)."""
    import tomllib

    try:
        name = tomllib.loads((out / "experiment.toml").read_text()).get("name", "")
    except (OSError, ValueError):
        return ""
    return name if isinstance(name, str) else ""


def cmd_report(args: argparse.Namespace) -> int:
    from eval.experiments.gather import load_tables, manifest
    from eval.experiments.report import write_report

    out = Path(args.dir)
    runs, overtime, info = load_tables(out)
    if not info.get("axes"):  # tables gathered before [[axes]] existed: the manifest says
        info = {**info, "axes": manifest(out).get("axes") or []}
    path, findings = write_report(out, runs, overtime, info, name=manifest(out).get("name") or _experiment_name(out))
    for f in findings:
        print(f"finding {f.number}: {f.verdict}")
    print(f"wrote {path}")
    return 0
