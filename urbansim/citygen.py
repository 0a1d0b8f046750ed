"""Procedural cities: street grid -> blocks -> lots -> one building per lot.

A city is drawn from `CityParams` and an integer seed; the same pair always gives the same
city (all randomness comes from one `numpy.random.Generator` built from the seed and passed
down). Map frame: ENU, origin at the map's south-west corner, metres.

Layout rules (they are what makes every generated city valid by construction):

* Street centrelines cut the map into a grid of cells; the map edge is itself a street
  centreline, so every building keeps `street_width / 2` (>= 2 m) from the map edge and at
  least `street_width` from every other building.
* A lot is one cell (or two neighbouring cells merged) shrunk by `street_width / 2` on each
  side; its building is an axis-aligned rectangle inside it, at least `MIN_BUILDING_SIDE`
  on a side, placed at random in the lot.
* Cells left over when the grid has more cells than buildings become open squares or are
  merged into a larger lot.
* A courtyard takes a 2 x 2 block of cells: four rectangular wings (one building each,
  sharing one `complex_id`) close a ring around free ground that no street reaches. The
  wings touch along their walls; the courtyard inside is at least `street_width` wide.
* Heights follow the `height_profile`, rounded to 1 cm; one building stands exactly at the
  tallest height. "uniform" (the default): uniform in `height_range`. "skewed": most
  buildings low and few near the tallest, as in real cities: a log-normal of spread
  `SKEW_SIGMA` fitted to the tallest (the tallest is its n/(n+1) quantile, the expected
  largest of the n buildings), truncated to [`SKEW_FLOOR`, tallest]; the lowest of
  `height_range` is not used. Both draw one number per building from the same stream, so
  a seed gives the same streets, lots and footprints under either profile, only the
  heights differ. Coordinates are rounded to 1 mm, always towards the inside of a lot,
  so rounding never narrows a street.

Layout "mixed" cuts the map along its longer side into four equal districts, one of each
class tall/short x dense/sparse, in an order drawn from the seed. Dense districts get three
times the buildings of sparse ones; tall districts draw heights from `height_range`, short
ones from `short_height_range` (default: 0.3..1.0 x the lowest tall height); courtyards go
to the dense districts.

Public API: `generate_city`, `preset_city`, `PRESETS`, `preset_names`, `city_params`,
`custom_city`, `max_buildings`, `height_range_for`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from statistics import NormalDist
from typing import Any

import numpy as np

from urbansim import defaults
from urbansim.city import MAX_CITY_BUILDINGS, MAX_CITY_EXTENT, Building, City, CityParams
from urbansim.errors import ConfigError
from urbansim.registry import Registry

MIN_BUILDING_SIDE = 2.0        # m, the narrowest building (or courtyard wing) generated
MAX_EXTENT = MAX_CITY_EXTENT   # m, largest map side accepted
MAX_STREET_WIDTH = 100.0       # m
MAX_HEIGHT = 1000.0            # m, tallest building accepted
EXTENT_TEXT = f"[L1, L2] in metres, each in (0, {MAX_EXTENT:g}] m"
LAYOUTS = ("grid", "mixed")
HEIGHT_CLASSES = {"short": (0.3, 1.0), "tall": (0.4, 1.0)}  # height range as fractions of the tallest
DENSE_WEIGHT = 3               # buildings in a dense district per building in a sparse one (mixed)
HEIGHT_PROFILES = ("uniform", "skewed")
SKEW_SIGMA = 0.6               # spread of ln(height) of the skewed profile (not from the paper)
SKEW_FLOOR = 1.0               # m, lowest building of the skewed profile (a wall, a kiosk)

# grid shapes with at most this many spare cells per building are preferred, so lots stay
# as large as the building count allows; spare cells become squares or merged lots
_SPARE_CELLS = 0.35
_MM = 1000.0                   # coordinates are rounded to 1 / _MM m
_SEED_TAG = 0xC17F             # separates the generator's stream from other users of the seed


# -- parameter checks --------------------------------------------------------------------
def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _finite_pair(value: Any, field: str, what: str) -> tuple[float, float]:
    try:
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(field, f"needs two numbers {what}, got {value!r}") from None
    if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
        raise ConfigError(field, f"needs two finite numbers {what}, got {value!r}")
    return pair  # type: ignore[return-value]


def _check_street_width(street_width: Any) -> float:
    ok = isinstance(street_width, (int, float, np.integer, np.floating)) and not isinstance(street_width, bool)
    if not ok or not (defaults.MIN_STREET_WIDTH <= float(street_width) <= MAX_STREET_WIDTH):
        raise ConfigError("street_width", f"must be in [{defaults.MIN_STREET_WIDTH}, {MAX_STREET_WIDTH}] m "
                                          f"(a 1 m drone must pass between buildings), got {street_width!r}")
    return float(street_width)


def _check_extent(extent: Any, street_width: float) -> tuple[float, float]:
    l1, l2 = _finite_pair(extent, "extent", EXTENT_TEXT)
    smallest = MIN_BUILDING_SIDE + street_width
    for v in (l1, l2):
        if not (0 < v <= MAX_EXTENT):
            raise ConfigError("extent", f"each side must be in (0, {MAX_EXTENT}] m, got {[l1, l2]}")
        if v < smallest:
            raise ConfigError("extent", f"each side must be at least {smallest} m to hold one "
                                        f"building with street width {street_width} m, got {[l1, l2]}")
    return l1, l2


def _check_heights(height_range: Any, field: str, top: float | None = None) -> tuple[float, float]:
    low, high = _finite_pair(height_range, field, "(lowest, tallest) in metres")
    limit = MAX_HEIGHT if top is None else top
    if not (0 < low <= high <= limit):
        raise ConfigError(field, f"needs 0 < lowest <= tallest <= {limit} m, got {[low, high]}")
    if top is None and high <= defaults.SENSING_ALTITUDE:
        # the paper's premise: the sensing altitude is below the tallest roof, else every
        # drone would simply fly above the whole city
        raise ConfigError(field, f"tallest must be in ({defaults.SENSING_ALTITUDE}, {MAX_HEIGHT}] m "
                                 f"(above the sensing altitude), got {high}")
    return low, high


def _grid_capacity(width: float, height: float, street_width: float) -> tuple[int, int]:
    cell = MIN_BUILDING_SIDE + street_width
    return int(math.floor(width / cell + 1e-9)), int(math.floor(height / cell + 1e-9))


def _courtyard_slots(nx: int, ny: int) -> int:
    return (nx // 2) * (ny // 2)


@dataclass(frozen=True)
class _District:
    """A rectangle of the map filled by one grid: (x0, y0, x1, y1) m, counts, heights."""

    bounds: tuple[float, float, float, float]
    n_buildings: int
    courtyards: int
    height_range: tuple[float, float]
    tall: bool


def _mixed_split(n: int, courtyards: int, order: list[tuple[bool, bool]]) -> list[tuple[int, int]]:
    """(buildings, courtyards) per district for `order` = [(tall, dense), ...]."""
    weights = [DENSE_WEIGHT if dense else 1 for _, dense in order]
    quota = [n * wt / sum(weights) for wt in weights]
    counts = [math.floor(q) for q in quota]
    # largest remainder; ties go by class (dense, then tall) so that each class gets the same
    # share whatever order the districts come in
    rank = sorted(range(4), key=lambda i: (not order[i][1], not order[i][0]))
    for i in sorted(range(4), key=lambda i: (-(quota[i] - counts[i]), rank.index(i)))[: n - sum(counts)]:
        counts[i] += 1
    while min(counts) == 0:  # every district keeps at least one building
        counts[max(rank, key=lambda i: counts[i])] -= 1
        counts[counts.index(0)] += 1
    dense = [i for i in rank if order[i][1]]
    yards = [0, 0, 0, 0]
    for k in range(courtyards):
        yards[dense[k % len(dense)]] += 1
    return [(int(c), y) for c, y in zip(counts, yards)]


def _mixed_bounds(extent: tuple[float, float]) -> list[tuple[float, float, float, float]]:
    l1, l2 = extent
    along_x = l1 >= l2
    length = l1 if along_x else l2
    cuts = [0.0] + [round(length * k / 4 * _MM) / _MM for k in (1, 2, 3)] + [length]
    if along_x:
        return [(cuts[k], 0.0, cuts[k + 1], l2) for k in range(4)]
    return [(0.0, cuts[k], l1, cuts[k + 1]) for k in range(4)]


def _fits(width: float, height: float, n: int, courtyards: int, street_width: float) -> bool:
    nx, ny = _grid_capacity(width, height, street_width)
    if n > nx * ny or 4 * courtyards > n:
        return False
    return courtyards == 0 or _courtyard_slots(nx, ny) >= courtyards


_ANY_ORDER = [(True, True), (True, False), (False, True), (False, False)]


def _layout_fits(extent: tuple[float, float], street_width: float, layout: str, n: int, courtyards: int) -> bool:
    """Whether `n` buildings with `courtyards` courtyards fit the layout."""
    if layout == "grid":
        return _fits(extent[0], extent[1], n, courtyards, street_width)
    if n < 4:
        return False
    x0, y0, x1, y1 = _narrowest_district(extent)
    # the split depends on class only, and any district may draw any class, so the
    # narrowest district must hold every part of one order
    return all(_fits(x1 - x0, y1 - y0, c, y, street_width)
               for c, y in _mixed_split(n, courtyards, _ANY_ORDER))


def _narrowest_district(extent: tuple[float, float]) -> tuple[float, float, float, float]:
    """The mixed map's smallest district: the cuts are rounded to 1 mm, so the four may
    differ by that much, enough to lose a column of cells."""
    return min(_mixed_bounds(extent), key=lambda b: (b[2] - b[0]) * (b[3] - b[1]))


def max_buildings(extent: tuple[float, float], street_width: float = 6.0, layout: str = "grid",
                  courtyards: int = 0) -> int:
    """Most buildings the generator fits in `extent` (m) with streets `street_width` (m) wide.

    0 when the courtyards do not fit. For "mixed" the count is split 3:1 between dense and
    sparse districts, so a dense district sets the limit.
    """
    if layout == "grid":
        nx, ny = _grid_capacity(extent[0], extent[1], street_width)
        return nx * ny if _fits(extent[0], extent[1], nx * ny, courtyards, street_width) else 0
    x0, y0, x1, y1 = _narrowest_district(extent)
    nx, ny = _grid_capacity(x1 - x0, y1 - y0, street_width)
    # a dense district takes 3/8 of the buildings, so no more than 8/3 of a district fits
    for n in range(min(4 * nx * ny, (8 * nx * ny) // 3 + 8), 3, -1):
        if _layout_fits(extent, street_width, layout, n, courtyards):
            return n
    return 0


def check_params(params: CityParams) -> None:
    """Raise `ConfigError` naming the field unless `generate_city` can honour `params`."""
    if not isinstance(params, CityParams):
        raise ConfigError("params", f"must be a CityParams, got {type(params).__name__}")
    if params.layout not in LAYOUTS:
        raise ConfigError("layout", f"must be one of {list(LAYOUTS)}, got {params.layout!r}")
    w = _check_street_width(params.street_width)
    extent = _check_extent(params.extent, w)
    n = params.n_buildings
    minimum = 4 if params.layout == "mixed" else 1
    if not _is_int(n) or n < minimum:
        raise ConfigError("n_buildings", f"must be a whole number >= {minimum}"
                                         f"{' (one per district)' if minimum > 1 else ''}, got {n!r}")
    if n > MAX_CITY_BUILDINGS:
        raise ConfigError("n_buildings", f"must be a whole number in [{minimum}, {MAX_CITY_BUILDINGS}] "
                                         f"(the most one city holds), got {n}")
    low, high = _check_heights(params.height_range, "height_range")
    if params.height_profile not in HEIGHT_PROFILES:
        raise ConfigError("height_profile", f"must be one of {list(HEIGHT_PROFILES)}, got {params.height_profile!r}")
    k = params.courtyards
    if not _is_int(k) or k < 0 or 4 * k > n:
        raise ConfigError("courtyards", f"must be a whole number in [0, {n // 4}] (each courtyard is "
                                        f"4 of the {n} buildings), got {k!r}")
    if params.short_height_range is not None:
        if params.layout != "mixed":
            raise ConfigError("short_height_range", "is only used by layout 'mixed'; leave it None")
        _check_heights(params.short_height_range, "short_height_range", top=high)
    if not _layout_fits(extent, w, params.layout, n, k):
        cap = max_buildings(extent, w, params.layout)
        if cap < minimum:
            raise ConfigError("extent", f"{list(extent)} m holds no {params.layout} city with street width {w} m: "
                                        f"each of its four districts needs room for a building "
                                        f"({MIN_BUILDING_SIDE + w:g} m plus the rounding of the cuts)")
        if n > cap:
            raise ConfigError("n_buildings", f"at most {cap} fit in this extent {list(extent)} m with street "
                                             f"width {w} m; allowed range [{minimum}, {cap}], got {n}")
        most = 0
        while most < n // 4 and _layout_fits(extent, w, params.layout, n, most + 1):
            most += 1
        raise ConfigError("courtyards", f"{k} courtyards do not fit with {n} buildings in this extent "
                                        f"with street width {w} m; allowed range [0, {most}]")


# -- generation --------------------------------------------------------------------------
def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), _SEED_TAG]))


def _mm_up(v: float) -> float:
    """`v` (m) rounded up to 1 mm; a whole-mm `v` may move up 1 mm, which only widens streets."""
    return math.ceil(v * _MM) / _MM


def _mm_down(v: float) -> float:
    """`v` (m) rounded down to 1 mm."""
    return math.floor(v * _MM) / _MM


def _box(x0: float, y0: float, x1: float, y1: float) -> tuple[tuple[float, float], ...]:
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))  # counter-clockwise


def _street_edges(start: float, stop: float, cells: int, street_width: float,
                  rng: np.random.Generator) -> list[float]:
    """Street centrelines from `start` to `stop` (m) cutting `cells` cells of uneven width."""
    length = stop - start
    # cells vary by up to ~25 % around the mean, never below one building plus a street
    lower = max(MIN_BUILDING_SIDE + street_width, 0.75 * length / cells)
    slack = max(length - cells * lower, 0.0)
    widths = lower + slack * rng.dirichlet(np.full(cells, 3.0))
    edges = [start]
    for wd in widths[:-1]:
        edges.append(edges[-1] + float(wd))
    # rounding the inner centrelines to 1 mm could shave a cell below its minimum only by
    # less than 1 mm, which the lot rounding below absorbs
    return [start] + [round(e * _MM) / _MM for e in edges[1:]] + [stop]


def _choose_grid(width: float, height: float, n: int, courtyards: int, street_width: float,
                 rng: np.random.Generator) -> tuple[int, int]:
    nx_max, ny_max = _grid_capacity(width, height, street_width)
    options = [(nx, ny) for nx in range(1, nx_max + 1) for ny in range(1, ny_max + 1)
               if nx * ny >= n and _courtyard_slots(nx, ny) >= courtyards]
    assert options, "check_params admitted a district that cannot hold its buildings"

    def aspect(o: tuple[int, int]) -> float:
        return abs(math.log((width / o[0]) / (height / o[1])))

    preferred = [o for o in options
                 if o[0] * o[1] <= max(math.ceil((1 + _SPARE_CELLS) * n), n + 3) and aspect(o) <= math.log(2)]
    if not preferred:
        options.sort(key=lambda o: (o[0] * o[1], aspect(o)))
        preferred = options[:3]
    return preferred[int(rng.integers(len(preferred)))]


def _place_courtyards(nx: int, ny: int, k: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Lower-left cells of `k` disjoint 2 x 2 blocks in an nx x ny grid."""
    if k == 0:
        return []
    anchors = [(i, j) for i in range(nx - 1) for j in range(ny - 1)]
    for _ in range(8):
        rng.shuffle(anchors)
        taken: set[tuple[int, int]] = set()
        chosen: list[tuple[int, int]] = []
        for i, j in anchors:
            block = {(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)}
            if not block & taken:
                taken |= block
                chosen.append((i, j))
                if len(chosen) == k:
                    return chosen
    # random packing can strand blocks; the aligned tiling always holds nx//2 * ny//2
    aligned = [(i, j) for i in range(0, nx - 1, 2) for j in range(0, ny - 1, 2)]
    rng.shuffle(aligned)
    return aligned[:k]


def _lot_building(lot: tuple[float, float, float, float], rng: np.random.Generator
                  ) -> tuple[float, float, float, float]:
    """A rectangle inside `lot` (x0, y0, x1, y1), at least MIN_BUILDING_SIDE on a side."""
    out = []
    for lo, hi in ((lot[0], lot[2]), (lot[1], lot[3])):
        room = hi - lo
        side = MIN_BUILDING_SIDE + (room - MIN_BUILDING_SIDE) * rng.uniform(0.6, 1.0)
        start = lo + (room - side) * rng.uniform()
        out.append((max(_mm_up(start), _mm_up(lo)), min(_mm_down(start + side), _mm_down(hi))))
    (x0, x1), (y0, y1) = out
    return x0, y0, x1, y1


def _courtyard_wings(outer: tuple[float, float, float, float], street_width: float,
                     rng: np.random.Generator) -> list[tuple[float, float, float, float]]:
    """Four rectangles that close a ring inside `outer`; the hole is >= street_width wide."""
    ox0, oy0, ox1, oy1 = outer
    inner = []
    for lo, hi in ((ox0, ox1), (oy0, oy1)):
        span = hi - lo
        t_hi = max(MIN_BUILDING_SIDE, min((span - street_width) / 2, 0.3 * span))
        t_lo, t_hi2 = rng.uniform(MIN_BUILDING_SIDE, t_hi, size=2)
        # round the courtyard outwards, so it never gets narrower than promised
        inner.append((_mm_down(lo + t_lo), _mm_up(hi - t_hi2)))
    (ix0, ix1), (iy0, iy1) = inner
    return [(ox0, oy0, ox1, iy0),   # south wing, full width
            (ox0, iy1, ox1, oy1),   # north wing, full width
            (ox0, iy0, ix0, iy1),   # west wing, between them
            (ix1, iy0, ox1, iy1)]   # east wing


def _fill_district(d: _District, street_width: float, rng: np.random.Generator,
                   next_complex: int) -> list[tuple[tuple[float, float, float, float], int | None]]:
    """Rectangles (x0, y0, x1, y1) m and complex ids for one district's grid."""
    x0, y0, x1, y1 = d.bounds
    nx, ny = _choose_grid(x1 - x0, y1 - y0, d.n_buildings, d.courtyards, street_width, rng)
    xs = _street_edges(x0, x1, nx, street_width, rng)
    ys = _street_edges(y0, y1, ny, street_width, rng)
    half = street_width / 2

    def lot(i0: int, j0: int, i1: int, j1: int) -> tuple[float, float, float, float]:
        """Cells i0..i1 x j0..j1 (inclusive) shrunk by half a street."""
        return (_mm_up(xs[i0] + half), _mm_up(ys[j0] + half), _mm_down(xs[i1 + 1] - half),
                _mm_down(ys[j1 + 1] - half))

    out: list[tuple[tuple[float, float, float, float], int | None]] = []
    free = {(i, j) for i in range(nx) for j in range(ny)}
    for i, j in _place_courtyards(nx, ny, d.courtyards, rng):
        free -= {(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)}
        for wing in _courtyard_wings(lot(i, j, i + 1, j + 1), street_width, rng):
            out.append((wing, next_complex))
        next_complex += 1

    lots: list[tuple[int, int, int, int]] = []
    needed = d.n_buildings - 4 * d.courtyards  # buildings still to place, one per lot
    spare = len(free) - needed
    while spare > 0:
        cells = sorted(free)
        if needed > 0 and rng.uniform() < 0.5:
            # merge a cell with its east or north neighbour into one larger lot
            pairs = [((i, j), n) for i, j in cells for n in ((i + 1, j), (i, j + 1)) if n in free]
            if pairs:
                a, b = pairs[int(rng.integers(len(pairs)))]
                free -= {a, b}
                lots.append((a[0], a[1], b[0], b[1]))
                needed -= 1
                spare -= 1
                continue
        free.discard(cells[int(rng.integers(len(cells)))])  # an open square
        spare -= 1
    lots.extend((i, j, i, j) for i, j in sorted(free))
    lots.sort(key=lambda c: (c[1], c[0]))
    for i0, j0, i1, j1 in lots:
        out.append((_lot_building(lot(i0, j0, i1, j1), rng), None))
    return out


def _districts(params: CityParams, rng: np.random.Generator) -> list[_District]:
    l1, l2 = params.extent
    hr = (float(params.height_range[0]), float(params.height_range[1]))
    if params.layout == "grid":
        return [_District((0.0, 0.0, l1, l2), params.n_buildings, params.courtyards, hr, True)]
    if params.short_height_range is not None:
        short = (float(params.short_height_range[0]), float(params.short_height_range[1]))
    else:
        top = hr[0]
        short = (HEIGHT_CLASSES["short"][0] * top, top)
    classes = [(True, True), (True, False), (False, True), (False, False)]
    order = [classes[i] for i in rng.permutation(4)]
    split = _mixed_split(params.n_buildings, params.courtyards, order)
    return [_District(b, c, y, hr if tall else short, tall)
            for b, (tall, _), (c, y) in zip(_mixed_bounds((l1, l2)), order, split)]


def _skewed_height(u: float, low: float, high: float, n: int) -> float:
    """The skewed profile's height (m) at uniform draw `u` in [0, 1): a log-normal whose
    n/(n+1) quantile is `high`, truncated to [min(SKEW_FLOOR, low), high] by inverting its
    distribution function between the two bounds."""
    normal = NormalDist()
    floor = min(SKEW_FLOOR, low)
    mu = math.log(high) - SKEW_SIGMA * normal.inv_cdf(n / (n + 1))
    lo_p, hi_p = (normal.cdf((math.log(h) - mu) / SKEW_SIGMA) for h in (floor, high))
    p = min(max(lo_p + u * (hi_p - lo_p), 1e-12), 1.0 - 1e-12)
    return min(max(round(math.exp(mu + SKEW_SIGMA * normal.inv_cdf(p)), 2), floor), high)


def _canonical(params: CityParams) -> CityParams:
    """`params` with plain float tuples and ints, so the city equals its JSON round trip."""
    short = params.short_height_range
    return replace(params, extent=tuple(float(v) for v in params.extent),
                   n_buildings=int(params.n_buildings),
                   height_range=tuple(float(v) for v in params.height_range),
                   street_width=float(params.street_width), layout=str(params.layout),
                   courtyards=int(params.courtyards),
                   short_height_range=None if short is None else tuple(float(v) for v in short),
                   height_profile=str(params.height_profile))


def generate_city(params: CityParams, seed: int, name: str = "custom") -> City:
    """A city drawn from `params` (see the module docstring for the rules), reproducible in `seed`.

    Raises `ConfigError` naming the field when `params` or `seed` is out of range.
    """
    check_params(params)
    if not _is_int(seed) or seed < 0:
        raise ConfigError("seed", f"must be a whole number >= 0, got {seed!r}")
    params = _canonical(params)
    rng = _rng(int(seed))
    rects: list[tuple[tuple[float, float, float, float], int | None]] = []
    heights: list[float] = []
    tall_pool: list[int] = []
    complexes = 0
    for d in _districts(params, rng):
        made = _fill_district(d, params.street_width, rng, next_complex=complexes)
        complexes += d.courtyards
        low, high = d.height_range
        for rect, cid in made:
            if d.tall:
                tall_pool.append(len(rects))
            rects.append((rect, cid))
            if params.height_profile == "skewed":
                heights.append(_skewed_height(float(rng.uniform()), low, high, len(made)))
            else:
                heights.append(min(max(round(float(rng.uniform(low, high)), 2), low), high))
    # the tallest height is part of the spec (Table III), so one building stands exactly there
    heights[tall_pool[int(rng.integers(len(tall_pool)))]] = float(params.height_range[1])
    buildings = tuple(Building(footprint=_box(*rect), height=h, complex_id=cid)
                      for (rect, cid), h in zip(rects, heights))
    city = City(name=name, extent=(float(params.extent[0]), float(params.extent[1])),
                buildings=buildings, params=params, seed=int(seed))
    assert len(city.buildings) == params.n_buildings
    city.validate(name, min_street_width=params.street_width)
    return city


# -- explicit parameters -----------------------------------------------------------------
def height_range_for(tallest: float, height_class: str = "short") -> tuple[float, float]:
    """(lowest, tallest) heights in m of a height class: short 0.3..1.0, tall 0.4..1.0 x tallest."""
    if height_class not in HEIGHT_CLASSES:
        raise ConfigError("height_class", f"must be one of {sorted(HEIGHT_CLASSES)}, got {height_class!r}")
    lo, hi = HEIGHT_CLASSES[height_class]
    return (round(lo * tallest, 6), round(hi * tallest, 6))


def city_params(extent: tuple[float, float], *, n_buildings: int | None = None,
                density: float | None = None, tallest: float | None = None,
                height_class: str = "short", height_range: tuple[float, float] | None = None,
                street_width: float = 6.0, layout: str = "grid", courtyards: int = 0,
                short_height_range: tuple[float, float] | None = None,
                height_profile: str = "uniform") -> CityParams:
    """Checked `CityParams` from explicit numbers.

    Give the count either as `n_buildings` or as `density` (buildings per hectare of map),
    and heights either as `height_range` (lowest, tallest) m or as `tallest` m plus a
    `height_class` ("short": 0.3..1.0 x tallest, "tall": 0.4..1.0 x tallest).
    """
    if (n_buildings is None) == (density is None):
        raise ConfigError("n_buildings", "give exactly one of n_buildings or density (buildings per hectare)")
    l1, l2 = _finite_pair(extent, "extent", EXTENT_TEXT)
    if density is not None:
        if not (isinstance(density, (int, float)) and math.isfinite(density) and density > 0):
            raise ConfigError("density", f"must be a finite number > 0 buildings per hectare, got {density!r}")
        n_buildings = max(1, round(density * l1 * l2 / 1e4))
    if (tallest is None) == (height_range is None):
        raise ConfigError("height_range", "give exactly one of height_range (lowest, tallest) or tallest (m)")
    if tallest is not None:
        if not (isinstance(tallest, (int, float)) and math.isfinite(tallest)):
            raise ConfigError("tallest", f"must be a finite height in m, got {tallest!r}")
        height_range = height_range_for(float(tallest), height_class)
    assert height_range is not None
    params = CityParams(extent=(l1, l2), n_buildings=n_buildings,  # type: ignore[arg-type]
                        height_range=_finite_pair(height_range, "height_range", "(lowest, tallest) in metres"),
                        street_width=street_width, layout=layout, courtyards=courtyards,
                        short_height_range=None if short_height_range is None else
                        _finite_pair(short_height_range, "short_height_range", "(lowest, tallest) in metres"),
                        height_profile=height_profile)
    try:
        check_params(params)
    except ConfigError as exc:
        if density is None or exc.field != "n_buildings":
            raise
        # the count came from the density: say so, in the density's terms
        raise ConfigError("density", f"{density:g} buildings per hectare gives {n_buildings} buildings: "
                                     f"{exc.detail}") from None
    return params


def custom_city(extent: tuple[float, float], seed: int = 0, name: str = "custom", **kwargs: Any) -> City:
    """Any other city: `city_params(extent, **kwargs)` generated with `seed`."""
    return generate_city(city_params(extent, **kwargs), seed, name)


# -- presets (Table III of the paper) ----------------------------------------------------
PRESETS: Registry[CityParams] = Registry(kind="city preset", field="preset")

PRESETS.register("tall-dense", CityParams(
    extent=(50.96, 39.33), n_buildings=27, height_range=height_range_for(29.50, "tall"),
    street_width=4.0, courtyards=1))
PRESETS.register("tall-sparse", CityParams(
    extent=(56.25, 53.03), n_buildings=16, height_range=height_range_for(14.25, "tall"),
    street_width=6.0))
# 79 buildings 4 m apart need nearly every one of the 10 x 8 cells of 6+ m this map holds
PRESETS.register("short-dense", CityParams(
    extent=(64.26, 53.80), n_buildings=79, height_range=height_range_for(12.50, "short"),
    street_width=4.0, courtyards=2))
PRESETS.register("short-sparse", CityParams(
    extent=(96.67, 62.92), n_buildings=23, height_range=height_range_for(7.20, "short"),
    street_width=6.0))
# The paper gives no count or height for its mixed map. Four 36.75 m districts side by side:
# tall ones like tall-dense (11.8..29.5 m), short ones like short-dense (3.75..12.5 m);
# 64 buildings split 24 / 8 between dense and sparse districts, a courtyard in each dense one.
PRESETS.register("mixed", CityParams(
    extent=(147.0, 59.0), n_buildings=64, height_range=height_range_for(29.50, "tall"),
    street_width=5.0, layout="mixed", courtyards=2,
    short_height_range=height_range_for(12.50, "short")))


def preset_names() -> list[str]:
    """Names of the city presets, in Table III order."""
    return PRESETS.names()


def preset_city(name: str, seed: int = 0, height_profile: str | None = None) -> City:
    """The preset `name` (see `preset_names()`) drawn with `seed`; a new valid city per seed.

    `height_profile` ("uniform" or "skewed") replaces the preset's own (uniform).
    """
    params = PRESETS.get(name)
    if height_profile is not None:
        params = replace(params, height_profile=height_profile)
    return generate_city(params, seed, name=name)
