"""World build time against swarm size: it must grow linearly (ratios from one run)."""

from __future__ import annotations

import time

from urbansim.citygen import preset_city
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world


def best_of(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    spec = MissionSpec(city=preset_city("mixed", 0))
    build_world(spec, WorldConfig(n_agents=5))  # warm caches and compiled kernels
    rows = []
    for n in (10, 25, 100, 250):
        seconds = best_of(lambda: build_world(spec, WorldConfig(n_agents=n)))
        rows.append((n, seconds))
    base = rows[0][1] / rows[0][0]
    print(f"{'drones':>7}{'build s':>10}{'ms/drone':>10}{'vs n=10':>9}")
    for n, seconds in rows:
        print(f"{n:>7}{seconds:>10.3f}{1e3 * seconds / n:>10.2f}{seconds / n / base:>9.2f}")


if __name__ == "__main__":
    main()
