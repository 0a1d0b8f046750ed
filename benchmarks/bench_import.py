"""Real-city import speed, and a mission's per-tick cost on an imported city.

1. Import: a synthetic OpenStreetMap export of BUILDINGS footprints (rectangles, Ls, Us,
   courtyard blocks, terraces sharing walls, some turned off the grid) is written to a
   temporary file and imported (`urbansim.realcity.import_city`: parse, project, clean,
   decompose, validate). Target: under 10 s for 2000 buildings.
2. Per tick: the same kind of footprints on a small map, imported into a city of N convex
   parts, against a generated city (the presets' generator) of N buildings on the same map;
   one mission each (10 drones, ergodic planner, 10000 points), wall time per tick after a
   warm-up, best of three stretches. The ratio imported / generated is what counts (one run, one machine).

Run: PYTHONPATH=. python benchmarks/bench_import.py [--buildings 2000] [--ticks 100]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

LON0, LAT0 = 13.40, 52.52
M = 111_320.0  # m per degree of latitude, the synthetic file's plain step
CELL = 40.0    # m, one lot


def _shape(kind: int, x: float, y: float, rng: np.random.Generator) -> list[list[tuple[float, float]]]:
    """Rings (exterior, holes...) of one building in a CELL x CELL lot at (x, y), metres."""
    w, d = rng.uniform(18, 30), rng.uniform(18, 30)
    x0, y0 = x + (CELL - w) / 2, y + (CELL - d) / 2
    t = rng.uniform(6, 9)
    if kind == 0:
        return [[(x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0, y0 + d)]]
    if kind == 1:
        return [[(x0, y0), (x0 + w, y0), (x0 + w, y0 + t), (x0 + t, y0 + t), (x0 + t, y0 + d), (x0, y0 + d)]]
    if kind == 2:
        return [[(x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0 + w - t, y0 + d), (x0 + w - t, y0 + t),
                 (x0 + t, y0 + t), (x0 + t, y0 + d), (x0, y0 + d)]]
    return [[(x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0, y0 + d)],
            [(x0 + t, y0 + t), (x0 + t, y0 + d - t), (x0 + w - t, y0 + d - t), (x0 + w - t, y0 + t)]]


def _turn(rings, x: float, y: float, angle: float):
    cx, cy = x + CELL / 2, y + CELL / 2
    c, s = math.cos(angle), math.sin(angle)
    return [[(cx + c * (px - cx) - s * (py - cy), cy + s * (px - cx) + c * (py - cy)) for px, py in r] for r in rings]


def synthetic_osm(n: int, seed: int = 0) -> str:
    """An OSM XML export of `n` buildings on a square grid of lots, metres placed near 52.5 N."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    nodes: dict[tuple[float, float], int] = {}
    ways: list[str] = []
    relations: list[str] = []

    def node(p) -> int:
        key = (round(LON0 + p[0] / (M * math.cos(math.radians(LAT0))), 9), round(LAT0 + p[1] / M, 9))
        return nodes.setdefault(key, len(nodes) + 1)

    def way(ring, tags: dict[str, str]) -> int:
        wid = len(ways) + 1
        refs = "".join(f'<nd ref="{node(p)}"/>' for p in ring + ring[:1])
        ways.append(f'<way id="{wid}">{refs}' + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items()) + "</way>")
        return wid

    made = 0
    for k in range(side * side):
        if made >= n:
            break
        x, y = (k % side) * CELL, (k // side) * CELL
        roll = rng.random()
        tags = ({"building": "yes", "height": f"{rng.uniform(6, 40):.1f} m"} if roll < 0.4 else
                {"building": "yes", "building:levels": str(int(rng.integers(1, 10)))} if roll < 0.8 else
                {"building": "yes"})
        kind = int(rng.integers(0, 5))
        if kind == 4 and made + 2 <= n:   # a terrace: two houses sharing a wall (and its nodes)
            x0, y0, w, d = x + 5, y + 8, 15.0, 20.0
            way([(x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0, y0 + d)], tags)
            way([(x0 + w, y0), (x0 + 2 * w, y0), (x0 + 2 * w, y0 + d), (x0 + w, y0 + d)], {"building": "house"})
            made += 2
            continue
        rings = _shape(min(kind, 3), x, y, rng)
        if rng.random() < 0.3:
            rings = _turn(rings, x, y, rng.uniform(-0.6, 0.6))
        if len(rings) == 1:
            way(rings[0], tags)
        else:
            members = f'<member type="way" ref="{way(rings[0], {})}" role="outer"/>' + "".join(
                f'<member type="way" ref="{way(r, {})}" role="inner"/>' for r in rings[1:])
            relations.append(f'<relation id="{len(relations) + 1}">{members}<tag k="type" v="multipolygon"/>'
                             + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items()) + "</relation>")
        made += 1
    out = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="bench_import">']
    out += [f'<node id="{i}" lat="{lat}" lon="{lon}"/>' for (lon, lat), i in nodes.items()]
    return "\n".join(out + ways + relations + ["</osm>"]) + "\n"


def bench_import(n: int, folder: Path) -> None:
    from urbansim.realcity import import_city

    path = folder / f"synthetic{n}.osm"
    path.write_text(synthetic_osm(n))
    import_city(folder / _small(folder))   # warm imports and GEOS
    start = time.perf_counter()
    result = import_city(path)
    seconds = time.perf_counter() - start
    city = result.city
    print(f"import: {n} buildings ({path.stat().st_size / 2 ** 20:.1f} MiB OSM XML), map "
          f"{city.extent[0]:.0f} x {city.extent[1]:.0f} m -> {len(city.outlines)} outlines, "
          f"{len(city.buildings)} convex parts in {seconds:.2f} s (target < 10 s: "
          f"{'met' if seconds < 10 else 'MISSED'})")
    print("  " + result.summary_line())


def _small(folder: Path, n: int = 12) -> str:
    name = f"synthetic{n}.osm"
    if not (folder / name).exists():
        (folder / name).write_text(synthetic_osm(n, seed=1))
    return name


def tick_cost(city_file: Path, ticks: int) -> float:
    from eval.mission import MissionConfig, build_mission

    mission = build_mission(MissionConfig(city=str(city_file), planner="ergodic", agents=10, points=10000, seed=0))
    sim = mission.simulation
    sim.reset()
    for _ in range(10):   # warm-up: compiled kernels, caches
        sim.step()
    best = math.inf
    for _ in range(3):    # best of three stretches: other processes only ever add time
        start = time.perf_counter()
        for _ in range(ticks):
            sim.step()
        best = min(best, (time.perf_counter() - start) / ticks)
    return best


def bench_ticks(folder: Path, n_real: int, ticks: int) -> None:
    from urbansim.citygen import custom_city
    from urbansim.realcity import import_city

    path = folder / f"tick{n_real}.osm"
    path.write_text(synthetic_osm(n_real, seed=2))
    imported = import_city(path).city
    parts = len(imported.buildings)
    generated = custom_city(imported.extent, seed=0, n_buildings=parts, street_width=4.0,
                            height_range=(6.0, max(b.height for b in imported.buildings)))
    files = {}
    for label, city in (("imported", imported), ("generated", generated)):
        files[label] = folder / f"{label}.json"
        files[label].write_text(city.to_json())
    rows = {label: tick_cost(f, ticks) for label, f in files.items()}
    for label, city in (("imported", imported), ("generated", generated)):
        boxes = sum(b.is_axis_aligned_box for b in city.buildings)
        print(f"per tick, {label:>9}: {len(city.buildings)} convex buildings ({boxes} boxes, the rest meshes) "
              f"on {city.extent[0]:.0f} x {city.extent[1]:.0f} m: {1e3 * rows[label]:.2f} ms")
    print(f"per-tick ratio imported / generated: {rows['imported'] / rows['generated']:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--buildings", type=int, default=2000, help="buildings in the import benchmark")
    parser.add_argument("--tick-buildings", type=int, default=64, help="real buildings in the per-tick city")
    parser.add_argument("--ticks", type=int, default=100, help="ticks timed per mission")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bench_import(args.buildings, folder)
        bench_ticks(folder, args.tick_buildings, args.ticks)


if __name__ == "__main__":
    main()
