"""`urbansim tune`: fly the standard manoeuvres, check the requirements, optionally search gains.

The work is in `controllers.tuning`; this module is only the command line around it.
Exit codes: 0 all requirements pass, 1 a requirement fails, 2 bad input (one line
`urbansim: error: FIELD: message` on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

from eval.outputs import check_file, check_folder
from urbansim.errors import ConfigError

DEFAULT_OUT = "out/tune"
DEFAULT_ITERATIONS = 200
MAX_ITERATIONS = 100_000  # cost evaluations of one search: about four hours at 0.15 s each
OBJECTIVES = ("manoeuvres", "flight-task")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the `tune` subcommand on `subparsers`."""
    from controllers.gains import GAINS_TOML
    from controllers.tuning import MANOEUVRES

    p = subparsers.add_parser(
        "tune", help="fly the controller's standard manoeuvres, print metrics and PASS/FAIL, search gains",
        description="Fly the standard manoeuvres (one drone, empty city, motor lag, thrust limits, drag on), "
                    "print rise time, overshoot, settling, tracking errors, tilt and rotor saturation, check "
                    "the required performance (PASS/FAIL per requirement) and write step-response plots. "
                    "With --optimize, first search the gains with bounded Nelder-Mead and write them as TOML. "
                    "Exit code 0: all requirements pass; 1: one fails; 2: bad input.")
    p.add_argument("--manoeuvres", default="all", metavar="LIST",
                   help=f"comma-separated manoeuvres to fly, from {', '.join(MANOEUVRES)}; "
                        "default: all")
    p.add_argument("--optimize", action="store_true",
                   help="search the gains first (about 0.15 s of wall time per evaluation), write them to --save, "
                        "then fly the manoeuvres with them; default: off")
    p.add_argument("--gains", default=str(GAINS_TOML), metavar="PATH",
                   help="gains TOML to fly (with --optimize: the search's start point), or 'defaults' for "
                        "the built-in defaults of controllers/gains.py; default: assets/gains.toml")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"directory for the plots (one PNG per manoeuvre), created if missing; default: {DEFAULT_OUT}")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS, metavar="N",
                   help="with --optimize: most cost evaluations of the search (count, >= 1); "
                        f"default: {DEFAULT_ITERATIONS}")
    p.add_argument("--save", default=None, metavar="PATH",
                   help="with --optimize: where to write the tuned gains TOML (written atomically); "
                        "default: DIR/gains.toml under --out")
    p.add_argument("--objective", default="manoeuvres", choices=OBJECTIVES, metavar="NAME",
                   help="with --optimize: how the search flies each manoeuvre: 'manoeuvres' (the tuner's own "
                        "loop) or 'flight-task' (through the dm-control flight task, eval/tasks/flight.py; "
                        "the same flights and cost); default: manoeuvres")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots; default: plots on")
    p.set_defaults(func=run)
    return p


def _manoeuvres(text: str) -> tuple[str, ...]:
    from controllers.tuning import MANOEUVRES

    if text.strip() == "all":
        return MANOEUVRES
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise ConfigError("--manoeuvres", f"needs at least one of {', '.join(MANOEUVRES)} (or 'all'), got {text!r}")
    for name in names:
        if name not in MANOEUVRES:
            raise ConfigError("--manoeuvres", f"unknown manoeuvre {name!r}; known: {', '.join(MANOEUVRES)}")
    return names


def schedule_table(gains) -> str:
    """Which loop of the cascade runs at which rate, at the default physics timestep."""
    from controllers import CascadeController
    from urbansim import defaults

    rows = CascadeController(gains).schedule(defaults.PHYSICS_TIMESTEP)
    lines = [f"loop schedule at {1 / defaults.PHYSICS_TIMESTEP:.0f} Hz physics:"]
    lines += [f"  {r.stage:<6}{r.hz:>6.0f} Hz  every {r.every_steps} step(s)  {r.loop}" for r in rows]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run `urbansim tune` from parsed arguments; returns the exit code."""
    try:
        return _run(args)
    except ConfigError as exc:
        print(f"urbansim: error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from controllers.gains import ControllerGains, load_gains, save_gains
    from controllers.tuning import evaluate, optimize, plot

    # all input checks first: nothing is written before they pass
    if not args.optimize:  # flags of the search would be silently ignored without one
        objective = getattr(args, "objective", "manoeuvres")
        for flag, value, given in (("--save", args.save, args.save is not None),
                                   ("--iterations", args.iterations, args.iterations != DEFAULT_ITERATIONS),
                                   ("--objective", objective, objective != "manoeuvres")):
            if given:
                raise ConfigError(flag, f"is used only with --optimize (the gains search), got {value!r} without it; "
                                        "add --optimize or drop it")
    names = _manoeuvres(args.manoeuvres)
    gains = ControllerGains().validate() if args.gains == "defaults" else load_gains(args.gains)
    # every destination is proved writable now: a search's gains must not be lost at its end
    out = check_folder(args.out, "--out") if not args.no_plots or (args.optimize and args.save is None) \
        else Path(args.out)
    save = Path(args.save) if args.save is not None else out / "gains.toml"
    if args.optimize:
        if not isinstance(args.iterations, int) or not 1 <= args.iterations <= MAX_ITERATIONS:
            raise ConfigError("--iterations", f"must be a whole number in [1, {MAX_ITERATIONS}], "
                                              f"got {args.iterations!r}")
        check_file(args.save if args.save is not None else save, "--save")

    # the plots (and the gains, when saved under --out) have one commit point: --out
    # appears complete or not at all (urbansim.atomic.OutputFolder), claimed before any work
    save_inside = args.optimize and save.resolve().parent == out.resolve()
    owned = OWNED + ((save.name,) if save_inside else ())
    folder = _open(out, owned) if (save_inside or not args.no_plots) else None
    try:
        return _tune(args, names, gains, out, save, save_inside, folder, owned, optimize, evaluate, plot, save_gains)
    finally:
        if folder is not None and not folder.committed:
            folder.abort()


def _open(out: Path, owned: tuple[str, ...]):
    from eval.mission import open_out_dir
    return open_out_dir(out, owned)


OWNED = ("*.png", "gains.toml")


def _tune(args, names, gains, out, save, save_inside, folder, owned, optimize, evaluate, plot, save_gains) -> int:
    if args.optimize:
        t0 = time.perf_counter()
        print(f"searching gains from {args.gains}: at most {args.iterations} evaluations", flush=True)
        flyer = None
        if getattr(args, "objective", "manoeuvres") == "flight-task":
            from eval.tasks import fly_in_task
            flyer = fly_in_task
        result = optimize(gains, args.iterations, progress=lambda line: print(line, flush=True), flyer=flyer)
        wall = time.perf_counter() - t0
        command = f"urbansim tune --optimize --iterations {args.iterations} --gains {args.gains} --save {save}"
        if flyer is not None:
            command += " --objective flight-task"
        header = (f"Cascade controller gains (controllers/cascade.py), SI units; see controllers/gains.py.\n"
                  f"Produced by: {command}\n"
                  f"Search: bounded Nelder-Mead on controllers.tuning.cost, {result.evaluations} evaluations, "
                  f"{wall:.0f} s; cost {result.start_cost:.4f} -> {result.cost:.4f}.")
        if save_inside:
            # the search's product is kept at once (a stop during the plots must not lose it);
            # the folder is then claimed again for the plots, the gains carried into it
            save_gains(result.gains, folder.staging / save.name, header=header)
            folder.commit()
            folder = _open(out, owned)
            import shutil
            shutil.copy2(out / save.name, folder.staging / save.name)
        else:
            save.parent.mkdir(parents=True, exist_ok=True)
            save_gains(result.gains, save, header=header)
        print(f"cost {result.start_cost:.4f} -> {result.cost:.4f} in {result.evaluations} evaluations "
              f"({wall:.0f} s); gains written to {save}")
        gains = result.gains

    try:
        print(schedule_table(gains), flush=True)
        evaluation = evaluate(gains, names, robustness=True)
        print(f"{'manoeuvre':<14} metrics")
        for name, m in evaluation.metrics.items():
            print(f"{name:<14} {m.summary()}")
        print()
        for r in evaluation.requirements:
            print(r.line())
        print("robustness (informative, not a requirement):")
        for r in evaluation.robustness:
            print(f"  {r.line()}")
        if not args.no_plots:
            written = plot(evaluation, folder.staging)
        if folder is not None:
            folder.commit()
        if not args.no_plots:
            print(f"plots: {len(written)} PNG in {out}")
    finally:
        if folder is not None and not folder.committed:
            folder.abort()
    return 0 if evaluation.passed else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: `python -m eval.tune ...` (the same as `urbansim tune ...`)."""
    parser = argparse.ArgumentParser(prog="urbansim")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["tune", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
