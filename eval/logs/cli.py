"""`urbansim log`, and the log flags of `urbansim run`: added to the command line from here."""

from __future__ import annotations

import argparse
import json
from typing import Any, Callable

from urbansim.errors import ConfigError


def add_run_flags(parser: argparse.ArgumentParser,
                  add_config_flags: Callable[..., list[str]]) -> None:
    """`--no-log` and the rate flags, generated from `LogConfig`'s fields like the mission's."""
    from eval.logs.writer import LogConfig

    group = parser.add_argument_group("flight log (DIR/run.mcap, opens in Foxglove)")
    names = add_config_flags(group, LogConfig)
    parser.set_defaults(log_fields=names)


def log_config(args: argparse.Namespace) -> Any:
    """The `LogConfig` the run flags ask for."""
    from eval.logs.writer import LogConfig

    return LogConfig(**{name: getattr(args, name) for name in args.log_fields}).validate()


def add_parsers(sub: argparse._SubParsersAction, formatter: Callable[[str], argparse.HelpFormatter]) -> None:
    p = sub.add_parser("log", formatter_class=formatter, help="read a run's flight log and check it",
                       description="Read RUN_DIR/run.mcap (or a .mcap file), print what it holds and "
                                   "recompute the metrics from it; with metrics.json beside it, exit 1 "
                                   "unless they are equal.")
    p.add_argument("run", metavar="RUN_DIR", help="a run folder (or its run.mcap)")
    p.add_argument("--partial", action="store_true",
                   help="accept a truncated log (a killed run): read it up to its last whole chunk")
    p.set_defaults(func=cmd_log)


def cmd_log(args: argparse.Namespace) -> int:
    from eval.logs.reader import read_log, recompute_metrics

    log = read_log(args.run, allow_truncated=args.partial)
    c = log.config
    print(f"{log.path}: {c['planner']}, {log.n_agents} drones, {c['city']}, {log.last_tick} ticks "
          f"({log.last_tick * log.tick:g} s){', truncated' if log.truncated else ''}; "
          f"{len(log.contacts)} contacts, {len(log.failures)} failures")
    metrics = recompute_metrics(log)
    print(f"coverage {metrics['coverage_percent']:.2f} %, mean visits {metrics['visits_mean']:.3f}")
    reference = log.path.parent / "metrics.json"
    if reference.is_file() and not log.truncated:
        try:
            written = json.loads(reference.read_text())["metrics"]
        except (ValueError, KeyError):
            raise ConfigError("run", f"{str(reference)!r} is not a metrics.json") from None
        differ = sorted(k for k in set(written) | set(metrics) if written.get(k) != metrics.get(k))
        if differ:
            print(f"metrics from the log differ from {reference}: {', '.join(differ)}")
            return 1
        print(f"metrics from the log equal {reference}")
    return 0
