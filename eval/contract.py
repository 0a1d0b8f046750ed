"""`urbansim check-planner NAME`: the Planner contract, checked on any planner.

Each check is a behaviour a mission relies on, tested on the planner's whole pipeline (its
core and the layers it asked for):

1. targets: every field of `Targets` has the contract's shape and dtype;
2. finite: no NaN or infinity in any target;
3. inside the map: target positions lie in the map box (`MissionSpec.map_box`);
4. out of buildings: a target inside a tall footprint is above its roof and marked not
   observing (a crossing), never a point inside the building;
5. deterministic: the same seed gives the same targets, tick for tick;
6. no global randomness: numpy's and Python's global generators are left untouched;
7. cost: a planner tick at n = 25 costs less than the physics of the tick it plans for
   (25 drones, 25 physics steps), printed beside the built-ins' cost;
8. closed loop: short flights in MuJoCo on two presets end with no contact and no failure.

Checks 1-6 fly the drones kinematically (each moves toward its target at the controller's
limits), so they are fast and exact; 8 flies the real mission.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import shapely

from eval.mission import MissionConfig, build_mission
from planners import make_planner, planner_names
from urbansim.citygen import preset_city
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, sample_start_positions

KINEMATIC_TICKS = 300
COST_TICKS = 200
FLIGHT_TICKS = 300
FLIGHT_PRESETS = ("tall-sparse", "short-dense")


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str


def kinematic_flight(planner: Any, spec: MissionSpec, starts: np.ndarray, seed: int, ticks: int,
                     on_tick: Callable[[int, np.ndarray, Targets], None] | None = None) -> list[Targets]:
    """Fly point drones toward the targets at the spec's limits; returns every tick's targets."""
    planner.reset(spec, starts.copy(), np.random.default_rng(seed))
    pos = starts.copy()
    vel = np.zeros_like(pos)
    dt = spec.tick
    out = []
    for k in range(ticks):
        targets = planner.plan(k * dt, pos.copy(), vel.copy())
        out.append(targets.copy())
        if on_tick is not None:
            on_tick(k, pos, targets)
        goal = targets.position + (0.0 if targets.velocity is None else targets.velocity * dt)
        step = goal - pos
        h = np.hypot(step[:, 0], step[:, 1])
        scale = np.minimum(1.0, spec.u_max * dt / np.maximum(h, 1e-12))
        new = pos.copy()
        new[:, :2] += step[:, :2] * scale[:, None]
        new[:, 2] += np.clip(step[:, 2], -spec.descent_rate * dt, spec.climb_rate * dt)
        vel = (new - pos) / dt
        pos = new
    return out


def _target_problems(targets: Targets, n: int) -> list[str]:
    problems = []
    for field, shape, kind in (("position", (n, 3), "f"), ("velocity", (n, 3), "f"), ("yaw", (n,), "f"),
                               ("observing", (n,), "b")):
        value = getattr(targets, field)
        if value is None:
            problems.append(f"{field} is None after the layers")
            continue
        a = np.asarray(value)
        if a.shape != shape or a.dtype.kind != kind:
            problems.append(f"{field} is {a.dtype}{list(a.shape)}, not {'bool' if kind == 'b' else 'float'}{list(shape)}")
    return problems


def check_planner(name: str, options: dict[str, Any] | None = None, seed: int = 0, n_agents: int = 10,
                  flight: bool = True) -> list[Check]:
    """Run the contract suite on planner `name` (any planner name) with `options`."""
    options = dict(options or {})
    make_planner(name, **options)  # a name or option that cannot work is bad input: ConfigError
    city = preset_city("tall-dense", 0)
    spec = MissionSpec(city=city, limits=_shipped_limits())
    starts = sample_start_positions(spec, WorldConfig(n_agents=n_agents, seed=seed), np.random.default_rng(seed))
    checks: list[Check] = []

    state_np, state_py = np.random.get_state(), random.getstate()
    np.random.seed(12345)
    random.seed(12345)
    before = (np.random.get_state()[1].copy(), random.getstate())
    try:
        run_a = kinematic_flight(make_planner(name, **options), spec, starts, seed, KINEMATIC_TICKS)
    except ConfigError as exc:
        np.random.set_state(state_np)
        random.setstate(state_py)
        return [Check("runs", False, str(exc))]
    after = (np.random.get_state()[1].copy(), random.getstate())
    np.random.set_state(state_np)
    random.setstate(state_py)

    shape_problems = sorted({p for t in run_a for p in _target_problems(t, n_agents)})
    checks.append(Check("targets: shapes and dtypes", not shape_problems,
                        "; ".join(shape_problems) or f"{KINEMATIC_TICKS} ticks, every field (n, 3) / (n,)"))
    finite = all(np.isfinite(t.position).all() and (t.velocity is None or np.isfinite(t.velocity).all())
                 and (t.yaw is None or np.isfinite(t.yaw).all()) for t in run_a)
    checks.append(Check("targets: finite", finite, "all finite" if finite else "NaN or inf in a target"))
    x0, y0, x1, y1 = spec.map_box
    outside = sum(int(((t.position[:, 0] < x0 - 1e-9) | (t.position[:, 0] > x1 + 1e-9)
                       | (t.position[:, 1] < y0 - 1e-9) | (t.position[:, 1] > y1 + 1e-9)).sum()) for t in run_a)
    checks.append(Check("targets: inside the map", outside == 0,
                        f"{outside} targets outside [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m"))
    inside = _inside_buildings(city, spec, run_a)
    checks.append(Check("targets: out of buildings", inside == 0,
                        f"{inside} targets inside a building below its roof, or over it marked observing"))
    run_b = kinematic_flight(make_planner(name, **options), spec, starts, seed, KINEMATIC_TICKS)
    same = all(np.array_equal(a.position, b.position) and _same(a.velocity, b.velocity)
               and _same(a.observing, b.observing) for a, b in zip(run_a, run_b))
    checks.append(Check("deterministic: same seed, same targets", same,
                        "identical over two runs" if same else "two runs with seed "
                        f"{seed} gave different targets"))
    untouched = np.array_equal(before[0], after[0]) and before[1] == after[1]
    checks.append(Check("no global randomness", untouched,
                        "numpy and random global state untouched" if untouched
                        else "the planner drew from np.random or random; use the rng given to reset()"))
    checks.append(_cost(name, options, seed))
    if flight:
        checks.extend(_flights(name, options, seed))
    return checks


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def _shipped_limits() -> Any:
    from controllers import load_gains

    return load_gains().flight_limits()


def _inside_buildings(city: Any, spec: MissionSpec, run: list[Targets]) -> int:
    tall = [b for b in city.buildings if b.height > spec.altitude - spec.clearance]
    if not tall:
        return 0
    polys = [b.polygon for b in tall]
    heights = np.array([b.height for b in tall])
    tree = shapely.STRtree(polys)
    bad = 0
    for t in run:
        pts = shapely.points(t.position[:, 0], t.position[:, 1])
        drone, poly = tree.query(pts, predicate="within")
        low = t.position[drone, 2] <= heights[poly]
        watching = np.zeros(len(drone), dtype=bool) if t.observing is None else t.observing[drone]
        bad += int((low | watching).sum())
    return bad


def _plan_cost(name: str, options: dict[str, Any], seed: int, spec: MissionSpec, starts: np.ndarray) -> float:
    planner = make_planner(name, **options)
    times: list[float] = []

    def timed(k: int, pos: np.ndarray, targets: Targets) -> None:
        times.append(time.perf_counter())

    kinematic_flight(planner, spec, starts, seed, COST_TICKS, on_tick=timed)
    # plan() runs between two on_tick calls, with the kinematic step; the median is robust
    return float(np.median(np.diff(times)))


def _cost(name: str, options: dict[str, Any], seed: int) -> Check:
    spec = MissionSpec(city=preset_city("tall-dense", 0), limits=_shipped_limits())
    starts = sample_start_positions(spec, WorldConfig(n_agents=25, seed=seed), np.random.default_rng(seed))
    own = _plan_cost(name, options, seed, spec, starts)
    builtin = [_plan_cost(b, {}, seed, spec, starts) for b in planner_names()]
    physics = _physics_tick(spec)
    return Check("cost per tick at n = 25", own < physics,
                 f"{1e6 * own:.0f} us (built-ins {1e6 * min(builtin):.0f}-{1e6 * max(builtin):.0f} us; "
                 f"the tick's physics {1e6 * physics:.0f} us)")


def _physics_tick(spec: MissionSpec) -> float:
    import mujoco

    from urbansim.world import build_world

    world = build_world(spec, WorldConfig(n_agents=25, seed=0), keep_spec=False)
    world.rotors.apply(np.full((25, 4), world.vehicle.hover_rotor_thrust))
    steps = spec.steps_per_tick
    for _ in range(steps):
        mujoco.mj_step(world.model, world.data)
    rounds = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(steps * 4):
            mujoco.mj_step(world.model, world.data)
        rounds.append((time.perf_counter() - start) / 4)
    return float(min(rounds))


def _flights(name: str, options: dict[str, Any], seed: int) -> list[Check]:
    out = []
    for preset in FLIGHT_PRESETS:
        config = MissionConfig(city=preset, planner=name, agents=4, steps=FLIGHT_TICKS, seed=seed, points=500,
                               planner_options=tuple(sorted(options.items())))
        mission = build_mission(config)
        mission.simulation.reset()
        mission.simulation.run(FLIGHT_TICKS)
        m = mission.metrics.final()
        contacts = m["building_contacts"] + m["agent_contacts"] + m["ground_contacts"]
        failed = len(m["failed_agents"])
        out.append(Check(f"closed loop on {preset}", contacts == 0 and failed == 0,
                         f"{FLIGHT_TICKS * config.tick:.0f} s, 4 drones: {m['building_contacts']} building, "
                         f"{m['agent_contacts']} drone, {m['ground_contacts']} ground contacts, {failed} failed, "
                         f"{m['coverage_percent']:.1f} % covered"))
    return out


def table(name: str, checks: list[Check]) -> str:
    width = max(len(c.name) for c in checks)
    lines = [f"planner contract: {name}", "", f"{'contract':<{width}}  result  detail", f"{'-' * width}  ------  ------"]
    lines += [f"{c.name:<{width}}  {'PASS' if c.passed else 'FAIL':<6}  {c.detail}" for c in checks]
    failed = [c.name for c in checks if not c.passed]
    lines += ["", "every contract holds" if not failed else f"broken: {', '.join(failed)}"]
    return "\n".join(lines)


def add_parser(subparsers: Any, formatter: Any) -> None:
    """Register `urbansim check-planner`."""
    p = subparsers.add_parser(
        "check-planner", formatter_class=formatter, help="check any planner against the Planner contract",
        description="Run the Planner contract on a planner: target shapes and dtypes, finite values, targets "
                    "inside the map and out of buildings, the same seed giving the same targets, no global "
                    "randomness, the cost of a tick at n = 25 against the built-ins', and short closed-loop "
                    "flights on two presets. NAME is a built-in, package.module:ClassOrFactory, or a name an "
                    "installed package registers. Exit 0: every contract holds; 1: one is broken; 2: bad input.")
    p.add_argument("name", metavar="NAME", help="the planner to check")
    p.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                   help="an option of the planner's config (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="trial seed of the checks (>= 0)")
    p.add_argument("--no-flight", action="store_true", help="skip the closed-loop flights (off by default)")
    p.set_defaults(func=cmd_check_planner)


def cmd_check_planner(args: Any) -> int:
    from eval.mission import parse_planner_options

    if args.seed < 0:
        raise ConfigError("--seed", f"must be a whole number >= 0, got {args.seed}")
    checks = check_planner(args.name, dict(parse_planner_options(args.planner_option)), seed=args.seed,
                           flight=not args.no_flight)
    print(table(args.name, checks))
    return 0 if all(c.passed for c in checks) else 1
