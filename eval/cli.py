"""The `urbansim` command line.

Bad input of any kind ends with one line `urbansim: error: FIELD: what is allowed` on
stderr and exit code 2, before anything is written.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
from pathlib import Path
from typing import Callable, Sequence

import mujoco

from eval.outputs import check_folder
from urbansim import defaults
from urbansim.atomic import write_atomic
from urbansim.errors import ConfigError
from urbansim.sim import SimulationDiverged

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: the same one line, exit 2
        # "invalid int value: 'two'" in the words of every other message
        message = re.sub(r"invalid (int|float) value: (.*)$",
                         lambda m: f"must be {'a whole number' if m[1] == 'int' else 'a number'}, got {m[2]}",
                         message)
        print(f"urbansim: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.ArgumentDefaultsHelpFormatter(prog, max_help_position=32, width=100)


def _add_city(sub: argparse._SubParsersAction) -> None:
    from urbansim.realcity import ImportConfig

    p = sub.add_parser("city", formatter_class=_formatter,
                       help="generate or import a city and write city.json, city.xml, city.glb, city.png",
                       description="Generate a procedural city (a preset, or explicit parameters), or import a "
                                   "real one from building footprints (--from), and write "
                                   "city.json (the data), city.xml (the MuJoCo world with its drones), "
                                   "city.glb (a mesh) and city.png (a top-down map) into --out.")
    p.add_argument("--from", dest="source", default=None, metavar="FILE",
                   help="import a real city: OpenStreetMap XML (.osm) or GeoJSON (WGS84 lon/lat) building "
                        "footprints; shaped by the flags below from --bbox on; not with --preset or --extent")
    p.add_argument("--preset", default=None,
                   help="city preset name (tall-dense, tall-sparse, short-dense, short-sparse, mixed); "
                        "tall-dense when neither this nor --extent is given; not with --extent")
    p.add_argument("--seed", type=int, default=0, help="generator seed (integer >= 0)")
    p.add_argument("--out", default="out/city", type=_folder, help="output directory (created if missing)")
    p.add_argument("--agents", type=int, default=10, help="drones placed in city.xml (>= 1)")
    p.add_argument("--extent", type=float, nargs=2, metavar=("L1", "L2"),
                   help="explicit city: map size in metres (x, y); with --buildings and --heights")
    count = p.add_mutually_exclusive_group()
    count.add_argument("--buildings", type=int, default=None,
                       help="explicit city: number of buildings (20 when neither this nor --density is given)")
    count.add_argument("--density", type=float, default=None,
                       help="explicit city: buildings per hectare of map, instead of --buildings")
    p.add_argument("--heights", type=float, nargs=2, metavar=("MIN", "MAX"), default=(3.0, 15.0),
                   help="explicit city: building height range in metres (tallest = MAX)")
    p.add_argument("--street-width", type=float, default=6.0,
                   help=f"explicit city: minimum street width in metres (>= {defaults.MIN_STREET_WIDTH})")
    p.add_argument("--height-profile", choices=("uniform", "skewed"), default="uniform",
                   help="building heights: uniform in the height range, or skewed (most low, few near the "
                        "tallest; urbansim.citygen)")
    import_fields = add_config_flags(p, ImportConfig, extra_help={"bbox": "with --from"})
    p.set_defaults(func=cmd_city, import_fields=import_fields)


def cmd_city(args: argparse.Namespace) -> int:
    from urbansim.citygen import custom_city, preset_city
    from urbansim.export import city_summary, export_glb, export_map_png
    from urbansim.realcity import ImportConfig, import_city
    from urbansim.spec import MissionSpec
    from urbansim.world import WorldConfig, build_world

    if args.seed < 0:
        raise ConfigError("--seed", f"must be a whole number >= 0, got {args.seed}")
    check_folder(args.out, "--out", CITY_FILES)
    explicit = [flag for flag, value, default in (("--buildings", args.buildings, None), ("--density", args.density, None),
                                                  ("--heights", tuple(args.heights), (3.0, 15.0)),
                                                  ("--street-width", args.street_width, 6.0)) if value != default]
    import_values = {name: getattr(args, name) for name in args.import_fields}
    imported = None
    if args.source is not None:
        generated = ["--preset"] * (args.preset is not None) + ["--extent"] * (args.extent is not None) + explicit
        if generated:
            raise ConfigError(generated[0], "describes a generated city; --from imports one: give one or the other")
        imported = import_city(args.source, ImportConfig(**import_values))
    else:
        shaped = [name for name, value in import_values.items() if value != ImportConfig().to_dict()[name]]
        if shaped:
            raise ConfigError("--" + shaped[0].replace("_", "-"), "shapes an imported city: give --from FILE too")
    if args.extent is None and explicit:
        raise ConfigError(explicit[0], "describes an explicit city: give --extent L1 L2 too (or drop it for a preset)")
    if args.extent is not None and args.preset is not None:
        raise ConfigError("--preset", "a preset or an explicit city (--extent), not both")
    if imported is not None:
        city = imported.city
    elif args.extent is not None:
        count = {"density": args.density} if args.density is not None else {
            "n_buildings": 20 if args.buildings is None else args.buildings}
        city = custom_city(tuple(args.extent), seed=args.seed, height_range=tuple(args.heights),
                           street_width=args.street_width, height_profile=args.height_profile, **count)
    else:
        city = preset_city(args.preset or "tall-dense", args.seed, args.height_profile)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=args.agents, seed=args.seed))
    folder = _open_out(args.out, CITY_FILES)
    staging = folder.staging
    try:   # DIR gets all four files or none: one commit point (urbansim.atomic.OutputFolder)
        write_atomic(staging / "city.json", city.to_json())
        world.save_xml(staging / "city.xml")
        export_glb(city, staging / "city.glb")
        export_map_png(city, staging / "city.png")
        folder.commit()
    finally:
        if not folder.committed:
            folder.abort()
    out = Path(args.out)
    if imported is not None:
        print(imported.summary_line())
    print(city_summary(city))
    print(f"drones in city.xml: {args.agents}")
    print(f"wrote {out}/city.json, city.xml, city.glb, city.png")
    return 0


CITY_FILES = ("city.json", "city.xml", "city.glb", "city.png")


def _open_out(path: str, owned: tuple[str, ...]):
    from eval.mission import open_out_dir
    return open_out_dir(path, owned)


def add_config_flags(parser: argparse.ArgumentParser, config_type: type, skip: Sequence[str] = (),
                     extra_help: dict[str, str] | None = None) -> list[str]:
    """One flag per declared field of `config_type` (`urbansim.config`), with its unit,
    allowed values and meaning as help; returns the field names it added.

    A true-by-default switch becomes `--no-NAME`, a false one `--NAME`; the values are
    checked by the config itself, so the flag and the field can never disagree.
    """
    added = []
    for info in config_type.describe():
        if info.name in skip:
            continue
        flag = "--" + info.name.replace("_", "-")
        meaning = info.doc + (f" ({extra_help[info.name]})" if extra_help and info.name in extra_help else "")
        if info.kind == "bool":
            # "%(default).0s" prints nothing: it only stops argparse appending "(default: True)"
            if info.default:
                parser.add_argument("--no-" + info.name.replace("_", "-"), dest=info.name, action="store_false",
                                    help=f"switch off: {meaning} (on by default)%(default).0s")
            else:
                parser.add_argument(flag, dest=info.name, action="store_true",
                                    help=f"{meaning} (off by default)%(default).0s")
            parser.set_defaults(**{info.name: info.default})
        else:
            kind = {"int": int, "float": float}.get(info.kind, str)
            parser.add_argument(flag, dest=info.name, type=_typed(kind, flag), default=info.default,
                                metavar=info.name.upper(), help=f"{meaning}; {info.allowed}")
        added.append(info.name)
    return added


def _folder(text: str) -> str:
    """argparse type of an output folder: an empty path would write into the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty path")
    return text


def _typed(kind: type, flag: str) -> Callable[[str], object]:
    """argparse type that names the flag and the expected kind when a value does not parse."""
    def parse(text: str) -> object:
        try:
            return kind(text)
        except ValueError:
            noun = {int: "a whole number", float: "a number"}.get(kind, "a text")
            raise argparse.ArgumentTypeError(f"must be {noun}, got {text!r}") from None
    parse.__name__ = kind.__name__
    return parse


def _add_run(sub: argparse._SubParsersAction) -> None:
    from eval.mission import MissionConfig
    from planners import known_names
    from urbansim.citygen import PRESETS

    p = sub.add_parser("run", formatter_class=_formatter, help="fly a coverage mission and write its metrics",
                       description="Fly a coverage mission: a planner's targets tracked by the cascaded "
                                   "controller on MuJoCo physics, downward cameras ray-cast against the "
                                   "buildings, and the paper's four metrics. Writes DIR/metrics.json, "
                                   "DIR/timeseries.csv and DIR/mission.png atomically. Every mission "
                                   "flag is a field of eval.mission.MissionConfig.")
    fields_ = add_config_flags(p, MissionConfig, skip=("planner_options",),
                               extra_help={"planner": ", ".join(known_names()) + ", or package.module:ClassOrFactory",
                                           "city": "presets: " + ", ".join(PRESETS.names())})
    p.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                   help="override one option of the planner's config (repeatable), e.g. overlap=0.2 "
                        "or K=12; see planners/README.md for the fields, units and ranges")
    p.add_argument("--out", default="out/run", type=_folder, help="output directory (created if missing)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from eval.logs import cli as logs_cli
    logs_cli.add_run_flags(p, add_config_flags)
    p.set_defaults(func=cmd_run, config_fields=fields_)


RUN_FILES = ("metrics.json", "timeseries.csv", "mission.png", "run.mcap")


def cmd_run(args: argparse.Namespace) -> int:
    from eval.logs import cli as logs_cli
    from eval.mission import MissionConfig, parse_planner_options, run_mission
    from eval.report import observing_warning, summary_table

    values = {name: getattr(args, name) for name in args.config_fields}
    config = MissionConfig(**values, planner_options=parse_planner_options(args.planner_option)).validate()
    log = logs_cli.log_config(args)
    out = check_folder(args.out, "--out", RUN_FILES)
    progress = None if args.quiet else _progress_bar(config.steps, config.tick)
    try:
        result = run_mission(config, out_dir=out, progress=progress, log=log)
    finally:
        if progress is not None:
            progress.close()  # type: ignore[attr-defined]
    print(summary_table(result))
    if (warning := observing_warning(result)) is not None:
        print(warning, file=sys.stderr)
    print(f"wrote {out / 'metrics.json'}, {out / 'timeseries.csv'}, {out / 'mission.png'}"
          + (f" and {out / 'run.mcap'}" if log.log else ""))
    return 0


def _progress_bar(total: int, tick: float) -> Callable[[int, float], None]:
    """A tqdm bar with the simulated-to-wall time ratio, opened at the first tick so that
    errors found while building the mission stay the only thing printed."""
    from tqdm import tqdm

    state: dict = {"bar": None, "last": 0.0}

    def update(done: int, wall: float) -> None:
        bar = state["bar"]
        if bar is None:
            bar = state["bar"] = tqdm(total=total, unit="tick", file=sys.stderr, dynamic_ncols=True,
                                      mininterval=0.5)
        bar.update(done - bar.n)
        if wall - state["last"] > 0.5 or done == total:
            state["last"] = wall
            bar.set_postfix_str(f"sim/wall {done * tick / max(wall, 1e-9):.0f}x", refresh=False)

    def close() -> None:
        if state["bar"] is not None:
            state["bar"].close()

    update.close = close  # type: ignore[attr-defined]
    return update


def _add_bench(sub: argparse._SubParsersAction) -> None:
    from eval import bench
    bench.add_parser(sub, _formatter)


def _add_tune(sub: argparse._SubParsersAction) -> None:
    from eval import tune
    tune.add_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="urbansim", formatter_class=_formatter,
                     description="MuJoCo testbed for quadrotor swarms doing multi-agent coverage of cities. "
                                 "Units are SI (m, s, rad unless a flag says deg); world frame ENU.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_city(sub)
    _add_run(sub)
    _add_tune(sub)
    _add_bench(sub)
    from eval.experiments import cli as experiments_cli
    experiments_cli.add_parsers(sub, _formatter)
    from eval import contract
    contract.add_parser(sub, _formatter)
    from eval.logs import cli as logs_cli
    logs_cli.add_parsers(sub, _formatter)
    from eval.media import cli as media_cli
    media_cli.add_parsers(sub, _formatter, add_config_flags)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # the handler goes in first: a stop while the parser imports the packages is one line too
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_BAD_INPUT
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"urbansim: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SimulationDiverged as exc:
        print(f"urbansim: error: simulation diverged: {exc}; no results were written", file=sys.stderr)
        return 1
    except mujoco.FatalError as exc:   # e.g. the arena's stack ran out (more contacts than <size memory>)
        text = " ".join(str(exc).split())
        print(f"urbansim: error: MuJoCo stopped the simulation: {text}; no results were written", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("urbansim: interrupted; no partial results were written", file=sys.stderr)
        return 130
    except Terminated:
        print("urbansim: terminated; no partial results were written", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)


class Terminated(BaseException):
    """SIGTERM arrived: unwinds like Ctrl-C, so atomic writes clean up after themselves."""


def _terminated(signum: int, frame: object) -> None:
    raise Terminated()


if __name__ == "__main__":
    raise SystemExit(main())
