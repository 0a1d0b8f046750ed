"""The city generator: Table III presets over many seeds, random parameters, bad input.

Geometry is checked here independently of `City.validate`: all generated footprints are
axis-aligned rectangles, so gaps and overlaps are computed directly from their bounds.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from urbansim import citygen
from urbansim.city import City, CityParams
from urbansim.citygen import (PRESETS, check_params, city_params, custom_city, generate_city, max_buildings, preset_city,
                              preset_names)
from urbansim.defaults import MIN_STREET_WIDTH, ROOF_CLEARANCE, SENSING_ALTITUDE
from urbansim.errors import ConfigError
from urbansim.world import WorldConfig, build_world
from urbansim.spec import MissionSpec

SEEDS = range(50)

# Table III of the paper: extent L1 x L2 (m), tallest (m), buildings, height class
TABLE_III = {
    "tall-dense": ((50.96, 39.33), 29.50, 27, "tall"),
    "tall-sparse": ((56.25, 53.03), 14.25, 16, "tall"),
    "short-dense": ((64.26, 53.80), 12.50, 79, "short"),
    "short-sparse": ((96.67, 62.92), 7.20, 23, "short"),
}
LOWEST_FRACTION = {"short": 0.3, "tall": 0.4}
WITH_COURTYARDS = ("tall-dense", "short-dense", "mixed")


@functools.cache
def cities(name: str) -> tuple[City, ...]:
    return tuple(preset_city(name, seed) for seed in SEEDS)


def rect_bounds(city: City) -> np.ndarray:
    """(n, 4) x0, y0, x1, y1 of footprints, after checking each is a CCW axis-aligned box."""
    out = []
    for b in city.buildings:
        (ax, ay), (bx, by), (cx, cy), (dx, dy) = b.footprint
        assert ay == by and bx == cx and cy == dy and dx == ax, b.footprint
        assert ax < bx and by < cy, "footprint must run counter-clockwise from the SW corner"
        out.append((ax, ay, cx, cy))
    return np.asarray(out, dtype=float)


def check_geometry(city: City, street_width: float) -> None:
    """Inside the map (half a street from its edge), disjoint, a street apart unless one complex."""
    r = rect_bounds(city)
    l1, l2 = city.extent
    margin = street_width / 2
    assert margin >= 2.0
    assert (r[:, 0] >= margin - 1e-9).all() and (r[:, 1] >= margin - 1e-9).all()
    assert (r[:, 2] <= l1 - margin + 1e-9).all() and (r[:, 3] <= l2 - margin + 1e-9).all()
    assert (r[:, 2] - r[:, 0] >= citygen.MIN_BUILDING_SIDE - 2e-3).all()
    assert (r[:, 3] - r[:, 1] >= citygen.MIN_BUILDING_SIDE - 2e-3).all()
    gx = np.maximum(0, np.maximum(r[None, :, 0] - r[:, None, 2], r[:, None, 0] - r[None, :, 2]))
    gy = np.maximum(0, np.maximum(r[None, :, 1] - r[:, None, 3], r[:, None, 1] - r[None, :, 3]))
    gap = np.hypot(gx, gy)
    ox = np.minimum(r[:, None, 2], r[None, :, 2]) - np.maximum(r[:, None, 0], r[None, :, 0])
    oy = np.minimum(r[:, None, 3], r[None, :, 3]) - np.maximum(r[:, None, 1], r[None, :, 1])
    overlap = np.clip(ox, 0, None) * np.clip(oy, 0, None)
    ids = np.array([-1 - i if b.complex_id is None else b.complex_id for i, b in enumerate(city.buildings)])
    same = ids[:, None] == ids[None, :]
    off_diagonal = ~np.eye(len(ids), dtype=bool)
    assert (gap[~same] >= street_width - 1e-9).all(), f"min gap {gap[~same].min()} < {street_width}"
    assert (overlap[same & off_diagonal] <= 1e-9).all(), "complex members overlap"


def courtyard_count(city: City) -> int:
    """Holes in the union of footprints, computed without `City.courtyards`."""
    union = city.footprints
    return sum(len(p.interiors) for p in getattr(union, "geoms", [union]))


# -- presets -----------------------------------------------------------------------------
def test_preset_names_are_the_table() -> None:
    assert preset_names() == [*TABLE_III, "mixed"]


@pytest.mark.parametrize("name", list(TABLE_III))
def test_presets_match_table_iii(name: str) -> None:
    extent, tallest, count, height_class = TABLE_III[name]
    for city in cities(name):
        assert city.extent == extent
        assert len(city.buildings) == count
        assert max(b.height for b in city.buildings) == tallest
        assert min(b.height for b in city.buildings) >= LOWEST_FRACTION[height_class] * tallest - 1e-9


@pytest.mark.parametrize("name", preset_names())
def test_presets_are_sound_on_every_seed(name: str) -> None:
    w = PRESETS.get(name).street_width
    assert w >= MIN_STREET_WIDTH
    for city in cities(name):
        check_geometry(city, w)
        city.validate(min_street_width=w)
        assert city.seed is not None and city.name == name
        assert 0 < city.free_area < city.map_area
        assert any(b.height > SENSING_ALTITUDE + ROOF_CLEARANCE for b in city.buildings)


@pytest.mark.parametrize("name", preset_names())
def test_seeds_give_different_cities_and_the_same_seed_the_same(name: str) -> None:
    assert len({c.buildings for c in cities(name)}) == len(SEEDS)
    assert preset_city(name, 7) == cities(name)[7]
    assert generate_city(PRESETS.get(name), 7, name=name) == cities(name)[7]


@pytest.mark.parametrize("name", WITH_COURTYARDS)
def test_dense_presets_have_enclosed_courtyards(name: str) -> None:
    w = PRESETS.get(name).street_width
    for city in cities(name):
        assert courtyard_count(city) >= 1
        assert len(city.courtyards) == courtyard_count(city)
        edge = city.map_polygon.exterior
        for yard in city.courtyards:
            # unreachable from the street network, which touches the map edge everywhere
            assert yard.distance(edge) > w / 2
            x0, y0, x1, y1 = yard.bounds
            assert min(x1 - x0, y1 - y0) >= w - 1e-9
            assert yard.area == pytest.approx((x1 - x0) * (y1 - y0))


def test_mixed_has_all_four_districts() -> None:
    params = PRESETS.get("mixed")
    assert params.extent == (147.0, 59.0)
    tall_low, tallest = params.height_range
    short_low, short_top = params.short_height_range
    width = params.extent[0] / 4
    classes_seen = set()
    for city in cities("mixed"):
        assert len(city.buildings) == params.n_buildings
        assert city.tallest == tallest
        heights = np.array([b.height for b in city.buildings])
        centres = np.array([np.mean(b.footprint, axis=0) for b in city.buildings])
        district = np.floor(centres[:, 0] / width).astype(int)
        classes = []
        for k in range(4):
            h = heights[district == k]
            tall = bool(h.min() >= tall_low)
            assert tall or (h.min() >= short_low and h.max() <= short_top)
            classes.append((tall, len(h)))
        assert sorted(classes) == [(False, 8), (False, 24), (True, 8), (True, 24)]
        # the courtyards are the dense districts' (24 buildings), one in each
        yard_districts = [int(yard.centroid.x // width) for yard in city.courtyards]
        assert sorted(yard_districts) == sorted(k for k in range(4) if classes[k][1] == 24)
        classes_seen.add(tuple(classes))
    assert len(classes_seen) > 1, "the district order should vary with the seed"


@pytest.mark.parametrize("name", preset_names())
def test_25_drones_fit_every_preset_and_seed(name: str) -> None:
    for seed, city in enumerate(cities(name)):
        world = build_world(MissionSpec(city=city), WorldConfig(n_agents=25, seed=seed))
        starts = world.start_positions
        assert starts.shape == (25, 3)
        clearance = shapely.distance(city.footprints, shapely.points(starts[:, :2]))
        assert (clearance > 1.0).all()


@pytest.mark.parametrize("n_agents, seeds", [(100, range(6)), (250, range(3))])
def test_mixed_takes_large_swarms(n_agents: int, seeds: range) -> None:
    for seed in seeds:
        world = build_world(MissionSpec(city=cities("mixed")[seed]), WorldConfig(n_agents=n_agents, seed=seed))
        assert world.n_agents == n_agents


# -- any other city ----------------------------------------------------------------------
def _fits(extent, n, w, layout, courtyards) -> bool:
    try:
        check_params(CityParams(extent=extent, n_buildings=n, height_range=(1.0, 10.0), street_width=w,
                                layout=layout, courtyards=courtyards))
    except ConfigError:
        return False
    return True


@st.composite
def random_params(draw: st.DrawFn) -> CityParams:
    w = draw(st.floats(MIN_STREET_WIDTH, 9.0))
    layout = draw(st.sampled_from(["grid", "grid", "mixed"]))
    low_side = 20.0 if layout == "grid" else 4 * (citygen.MIN_BUILDING_SIDE + w) + 8
    extent = (draw(st.floats(low_side, 130.0)), draw(st.floats(20.0, 90.0)))
    tallest = draw(st.floats(SENSING_ALTITUDE + 0.01, 60.0))
    lowest = draw(st.floats(0.5, tallest))
    most = max_buildings(extent, w, layout)
    assert most >= (4 if layout == "mixed" else 1)
    n = draw(st.integers(4 if layout == "mixed" else 1, most))
    # courtyards that fit: the generator's own check decides (capacity is not monotone in n
    # for "mixed", whose courtyards must all fall in its dense district)
    k_max = 0
    while k_max < 3 and 4 * (k_max + 1) <= n and _fits(extent, n, w, layout, k_max + 1):
        k_max += 1
    k = draw(st.integers(0, k_max))
    short = None
    if layout == "mixed" and draw(st.booleans()):
        s_top = draw(st.floats(0.5, tallest))
        short = (draw(st.floats(0.1, s_top)), s_top)
    return CityParams(extent=extent, n_buildings=n, height_range=(lowest, tallest), street_width=w,
                      layout=layout, courtyards=k, short_height_range=short)


@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(params=random_params(), seed=st.integers(0, 2**32 - 1), n_agents=st.integers(1, 4))
def test_random_parameters_give_valid_cities(params: CityParams, seed: int, n_agents: int) -> None:
    city = generate_city(params, seed)
    assert len(city.buildings) == params.n_buildings
    assert city.tallest == params.height_range[1]
    assert min(b.height for b in city.buildings) >= min(params.height_range[0], (params.short_height_range or
                                                        (0.3 * params.height_range[0],))[0]) - 1e-9
    check_geometry(city, params.street_width)
    city.validate(min_street_width=params.street_width)
    assert courtyard_count(city) == params.courtyards
    assert City.from_json(city.to_json()) == city
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=n_agents, seed=seed % 1000))
    assert len(world.building_geom_ids) == params.n_buildings


def test_density_gives_the_count() -> None:
    city = custom_city((100.0, 50.0), seed=4, density=40.0, tallest=20.0, height_class="tall")
    assert len(city.buildings) == 20  # 40 per hectare on half a hectare
    assert city.params.height_range == (8.0, 20.0)
    assert min(b.height for b in city.buildings) >= 8.0 and city.tallest == 20.0


def test_capacity_is_tight() -> None:
    # 10 x 8 cells of >= 6 m (2 m building + 4 m street) fit 64.26 x 53.80 m
    assert max_buildings((64.26, 53.80), 4.0) == 80
    generate_city(CityParams((64.26, 53.80), 80, (3.0, 9.0), street_width=4.0), 0)
    with pytest.raises(ConfigError) as err:
        generate_city(CityParams((64.26, 53.80), 81, (3.0, 9.0), street_width=4.0), 0)
    assert err.value.field == "n_buildings" and "at most 80" in err.value.detail
    with pytest.raises(ConfigError, match="at most 72 fit"):
        generate_city(CityParams((64.26, 53.80), 79, (3.0, 9.0), street_width=4.5), 0)


# -- bad input ---------------------------------------------------------------------------
GOOD = CityParams(extent=(60.0, 40.0), n_buildings=10, height_range=(5.0, 15.0), street_width=6.0)


@pytest.mark.parametrize("change, field, says", [
    ({"extent": (0.0, 40.0)}, "extent", "(0, 2000.0]"),
    ({"extent": (-5.0, 40.0)}, "extent", "(0, 2000.0]"),
    ({"extent": (math.nan, 40.0)}, "extent", "finite"),
    ({"extent": (60.0,)}, "extent", "two"),
    ({"extent": (7.0, 40.0)}, "extent", "at least 8.0 m"),
    ({"extent": (0.5, 40.0)}, "extent", "at least 8.0 m"),      # positive: too small, not out of range
    ({"n_buildings": 0}, "n_buildings", ">= 1"),
    ({"n_buildings": 2.5}, "n_buildings", ">= 1"),
    ({"n_buildings": True}, "n_buildings", ">= 1"),
    ({"n_buildings": 10_000}, "n_buildings", "at most 35 fit"),
    ({"height_range": (3.0, 3.5)}, "height_range", "(4.0, 1000.0]"),
    ({"height_range": (3.0, SENSING_ALTITUDE)}, "height_range", "above the sensing altitude"),
    ({"height_range": (12.0, 8.0)}, "height_range", "lowest <= tallest"),
    ({"height_range": (0.0, 8.0)}, "height_range", "0 < lowest"),
    ({"height_range": (5.0, 2000.0)}, "height_range", "1000.0"),
    ({"street_width": 3.9}, "street_width", "[4.0, 100.0]"),
    ({"street_width": math.inf}, "street_width", "[4.0, 100.0]"),
    ({"street_width": "6"}, "street_width", "[4.0, 100.0]"),
    ({"layout": "ring"}, "layout", "['grid', 'mixed']"),
    ({"courtyards": -1}, "courtyards", "[0, 2]"),
    ({"courtyards": 3}, "courtyards", "[0, 2]"),
    ({"n_buildings": 14, "courtyards": 4}, "courtyards", "[0, 3]"),
    ({"n_buildings": 14, "courtyards": 4}, "courtyards", "each courtyard is 4 of the 14 buildings"),
    ({"extent": (8.0, 8.0), "n_buildings": 2}, "n_buildings", "at most 1 fit"),   # room for one: not none
    ({"extent": (15.0, 40.0), "n_buildings": 5, "courtyards": 1}, "courtyards", "[0, 0]"),
    # 6 x 7 cells hold 40 buildings and 3 x 3 blocks nine courtyards: the tenth does not fit
    ({"extent": (50.0, 60.0), "n_buildings": 40, "courtyards": 10}, "courtyards", "[0, 9]"),
    ({"short_height_range": (1.0, 4.0)}, "short_height_range", "only used"),
    ({"layout": "mixed", "short_height_range": (1.0, 20.0)}, "short_height_range", "15.0"),
    ({"layout": "mixed", "n_buildings": 3}, "n_buildings", ">= 4"),
    # 5 m districts: a building and a street need 2 + 6 m
    ({"layout": "mixed", "extent": (20.0, 20.0), "n_buildings": 4}, "extent", "room for a building (8 m"),
])
def test_bad_parameters_name_the_field(change: dict, field: str, says: str) -> None:
    params = CityParams(**(GOOD.to_dict() | change))
    with pytest.raises(ConfigError) as err:
        generate_city(params, 0)
    assert err.value.field == field
    assert says in err.value.detail


def test_a_side_of_the_largest_extent_is_accepted() -> None:
    check_params(CityParams(extent=(citygen.MAX_EXTENT, 40.0), n_buildings=10, height_range=(5.0, 15.0),
                            street_width=6.0))


@pytest.mark.parametrize("width", [MIN_STREET_WIDTH, citygen.MAX_STREET_WIDTH])
def test_a_street_width_at_either_limit_is_accepted(width: float) -> None:
    side = 2 * (citygen.MIN_BUILDING_SIDE + width)
    city = generate_city(CityParams(extent=(side, side), n_buildings=1, height_range=(5.0, 15.0),
                                    street_width=width), 0)
    assert len(city.buildings) == 1
    check_geometry(city, width)


@pytest.mark.parametrize("seed", [-1, 1.5, "3", None])
def test_bad_seed(seed: object) -> None:
    with pytest.raises(ConfigError) as err:
        generate_city(GOOD, seed)  # type: ignore[arg-type]
    assert err.value.field == "seed"


def test_unknown_preset_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError) as err:
        preset_city("downtown")
    assert err.value.field == "preset"
    assert all(name in err.value.detail for name in preset_names())


@pytest.mark.parametrize("kwargs, field", [
    ({"n_buildings": 5, "density": 10.0, "tallest": 10.0}, "n_buildings"),
    ({"tallest": 10.0}, "n_buildings"),
    ({"density": -1.0, "tallest": 10.0}, "density"),
    ({"density": 0.0, "tallest": 10.0}, "density"),
    ({"n_buildings": 5}, "height_range"),
    ({"n_buildings": 5, "tallest": 10.0, "height_range": (3.0, 10.0)}, "height_range"),
    ({"n_buildings": 5, "tallest": 10.0, "height_class": "huge"}, "height_class"),
    ({"n_buildings": 5, "tallest": 3.0}, "height_range"),
    ({"density": 5000.0, "tallest": 10.0}, "density"),  # the count came from the density
    ({"n_buildings": 5, "tallest": math.nan}, "tallest"),
    ({"n_buildings": 5, "tallest": math.inf}, "tallest"),
    ({"n_buildings": 5, "tallest": "20 m"}, "tallest"),
    ({"density": math.nan, "tallest": 10.0}, "density"),
    ({"density": "dense", "tallest": 10.0}, "density"),
    ({"n_buildings": 5, "tallest": 10.0, "courtyards": 3}, "courtyards"),
    ({"density": 10.0, "tallest": 10.0, "courtyards": 9}, "courtyards"),   # not the density's fault
])
def test_city_params_checks(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        city_params((60.0, 40.0), **kwargs)
    assert err.value.field == field


def test_loose_parameter_types_still_round_trip() -> None:
    loose = CityParams(extent=[60, 40], n_buildings=np.int64(10), height_range=[5, np.float64(15.0)],  # type: ignore[arg-type]
                       street_width=6)
    city = generate_city(loose, np.int64(3))  # type: ignore[arg-type]
    assert City.from_json(city.to_json()) == city
    assert city.params == CityParams((60.0, 40.0), 10, (5.0, 15.0), 6.0)
    assert city == generate_city(city.params, 3)


# -- height profiles -------------------------------------------------------------------------
@pytest.mark.parametrize("name", preset_names())
def test_skewed_heights_keep_the_layout_the_count_and_the_tallest(name: str) -> None:
    steps_of_10_cm = []
    for seed in range(10):
        uniform, skewed = preset_city(name, seed), preset_city(name, seed, "skewed")
        # one draw per building from the same stream: the same streets and lots, other heights
        assert [b.footprint for b in skewed.buildings] == [b.footprint for b in uniform.buildings]
        assert [b.complex_id for b in skewed.buildings] == [b.complex_id for b in uniform.buildings]
        assert len(skewed.buildings) == PRESETS.get(name).n_buildings
        tallest = PRESETS.get(name).height_range[1]
        heights = np.array([b.height for b in skewed.buildings])
        assert skewed.tallest == tallest and (heights >= citygen.SKEW_FLOOR).all()
        assert np.allclose(np.round(heights * 100), heights * 100, atol=1e-6)  # 1 cm steps
        steps_of_10_cm.append(np.isclose(np.round(heights * 10), heights * 10, atol=1e-6))
        # the same building stands at the tallest under either profile
        assert int(np.argmax(heights)) == int(np.argmax([b.height for b in uniform.buildings]))
    # and not coarser: about one height in ten falls on a whole 10 cm
    assert np.mean(np.concatenate(steps_of_10_cm)) < 0.5


def test_skewed_heights_follow_the_truncated_log_normal_fitted_to_the_tallest() -> None:
    from scipy import stats

    name = "short-dense"
    params = PRESETS.get(name)
    n, tallest = params.n_buildings, params.height_range[1]
    # the fit, computed here with scipy: the tallest is the n/(n+1) quantile of the log-normal
    sigma = citygen.SKEW_SIGMA
    mu = math.log(tallest) - sigma * stats.norm.ppf(n / (n + 1))
    a, b = (math.log(citygen.SKEW_FLOOR) - mu) / sigma, (math.log(tallest) - mu) / sigma
    pooled = []
    for seed in range(40):
        city = preset_city(name, seed, "skewed")
        heights = sorted(b.height for b in city.buildings)
        pooled += heights[:-1]  # the tallest is set, not drawn
    result = stats.kstest(np.log(pooled), stats.truncnorm(a, b, loc=mu, scale=sigma).cdf)
    assert result.pvalue > 1e-3, result
    # most buildings low: the median is below half the tallest, under uniform it is above
    assert np.median(pooled) < 0.5 * tallest
    uniform = [b.height for s in range(40) for b in preset_city(name, s).buildings]
    assert np.median(uniform) > 0.5 * tallest


def test_the_profile_is_part_of_the_params_and_the_json() -> None:
    skewed = preset_city("short-sparse", 4, "skewed")
    assert skewed.params.height_profile == "skewed"
    text = skewed.to_json()
    assert '"height_profile": "skewed"' in text
    back = City.from_json(text)
    assert back == skewed and back.params.height_profile == "skewed"
    assert generate_city(back.params, 4, name="short-sparse") == skewed
    # uniform cities keep the form their files had before profiles existed
    uniform = preset_city("short-sparse", 4)
    assert "height_profile" not in uniform.to_json() and City.from_json(uniform.to_json()) == uniform
    assert preset_city("short-sparse", 4, "uniform") == uniform
    assert city_params((60.0, 40.0), n_buildings=10, tallest=15.0, height_profile="skewed").height_profile == "skewed"


def test_the_mixed_map_skews_each_district_to_its_own_tallest() -> None:
    city = preset_city("mixed", 2, "skewed")
    heights = np.array([b.height for b in city.buildings])
    assert city.tallest == 29.5 and len(heights) == 64
    assert np.median(heights) < np.median([b.height for b in preset_city("mixed", 2).buildings])


@pytest.mark.parametrize("profile", ["lognormal", "", None, 3])
def test_an_unknown_height_profile_is_refused(profile: object) -> None:
    with pytest.raises(ConfigError) as err:
        generate_city(CityParams(**(GOOD.to_dict() | {"height_profile": profile})), 0)
    assert err.value.field == "height_profile" and "uniform" in err.value.detail


# -- grid shapes, courtyard blocks, defaults (from the mutation run) ---------------------
def test_a_2_by_2_block_of_cells_holds_one_courtyard() -> None:
    # 4 m streets make 6 m cells: 24 x 18 m is a 4 x 3 grid, with room for two 2 x 2 blocks
    # side by side and no third
    params = CityParams((24.0, 18.0), 12, (5.0, 10.0), street_width=4.0, courtyards=2)
    city = generate_city(params, 0)
    assert courtyard_count(city) == 2 and len(city.buildings) == 12
    check_geometry(city, 4.0)
    with pytest.raises(ConfigError, match=r"allowed range \[0, 2\]"):
        generate_city(CityParams((24.0, 18.0), 12, (5.0, 10.0), street_width=4.0, courtyards=3), 0)
    square = generate_city(CityParams((12.0, 12.0), 4, (5.0, 10.0), street_width=4.0, courtyards=1), 0)
    assert courtyard_count(square) == 1


@pytest.mark.parametrize("seed", range(8))
def test_a_grid_packed_full_of_courtyards_holds_them_all(seed: int) -> None:
    # 4 x 4 cells hold four 2 x 2 blocks in one way only, which random packing rarely finds,
    # and 4 x 3 cells hold two; every seed still places them all
    for extent, n, k in (((24.0, 24.0), 16, 4), ((24.0, 18.0), 12, 2)):
        city = generate_city(CityParams(extent, n, (5.0, 10.0), street_width=4.0, courtyards=k), seed)
        assert courtyard_count(city) == k and len({b.complex_id for b in city.buildings} - {None}) == k
        check_geometry(city, 4.0)


@pytest.mark.parametrize("seed", range(5))
def test_a_strip_with_no_well_proportioned_grid_takes_the_fewest_cells(seed: int) -> None:
    # 300 x 8 m holds one row of cells; no row of 2-5 cells for 2 buildings has cells within
    # a factor 2 of square, so the generator falls back to the grids with the fewest cells
    # (2, 3 or 4): every lot is then at least 0.75 x 300 / 4 - 6 = 50.25 m long, and its
    # building at least 2 + 0.6 x (50.25 - 2) = 30.95 m
    city = custom_city((300.0, 8.0), seed=seed, n_buildings=2, height_range=(5.0, 10.0), street_width=6.0)
    lengths = rect_bounds(city)[:, 2] - rect_bounds(city)[:, 0]
    assert (lengths >= 30.95 - 2e-3).all(), lengths


def test_a_custom_city_defaults_to_seed_0() -> None:
    kwargs = dict(n_buildings=6, height_range=(5.0, 12.0))
    assert custom_city((40.0, 30.0), **kwargs) == custom_city((40.0, 30.0), seed=0, **kwargs)
    assert custom_city((40.0, 30.0), **kwargs).seed == 0
    assert courtyard_count(custom_city((40.0, 30.0), **kwargs)) == 0
    assert city_params((40.0, 30.0), **kwargs) == CityParams((40.0, 30.0), 6, (5.0, 12.0))   # 6 m streets, no yards


def test_the_capacity_defaults_to_the_cities_default_street_width() -> None:
    # 6 m streets: cells of at least 8 m, 7 x 5 of them in 60 x 40 m
    assert CityParams((60.0, 40.0), 1, (5.0, 10.0)).street_width == 6.0
    assert max_buildings((60.0, 40.0)) == 7 * 5 == max_buildings((60.0, 40.0), 6.0)


def test_the_tallest_limits_are_inclusive() -> None:
    check_params(CityParams((60.0, 40.0), 10, (5.0, citygen.MAX_HEIGHT)))
    check_params(CityParams((147.0, 59.0), 8, (5.0, 15.0), layout="mixed", short_height_range=(1.0, 15.0)))


def test_a_height_class_is_its_fractions_of_the_tallest_to_a_micrometre() -> None:
    for tallest in (12.345678, 29.5, 7.777777, 12.3456789):
        for height_class, (low, high) in citygen.HEIGHT_CLASSES.items():
            lowest, top = citygen.height_range_for(tallest, height_class)
            assert abs(lowest - low * tallest) <= 5e-7 and abs(top - high * tallest) <= 5e-7
            for h in (lowest, top):   # whole micrometres, so the JSON holds short decimals
                assert h == round(h, 6)


def test_a_courtyard_may_stand_on_every_2_by_2_block_of_a_grid() -> None:
    # 18 x 18 m with 4 m streets is exactly 3 x 3 cells: the yard's block has four places,
    # and over 40 seeds it takes each
    corners = set()
    for seed in range(40):
        city = generate_city(CityParams((18.0, 18.0), 9, (5.0, 10.0), street_width=4.0, courtyards=1), seed)
        (yard,) = city.courtyards
        corners.add((yard.centroid.x > 9.0, yard.centroid.y > 9.0))
    assert corners == {(False, False), (False, True), (True, False), (True, True)}


@pytest.mark.parametrize("extent, n", [((60.0, 60.0), 1), ((60.0, 60.0), 2), ((60.0, 60.0), 4),
                                       ((60.0, 60.0), 5), ((60.0, 60.0), 16), ((120.0, 40.0), 9),
                                       ((40.0, 90.0), 12), ((97.0, 31.0), 7)])
def test_the_grid_prefers_cells_within_a_factor_2_of_square(extent: tuple[float, float], n: int) -> None:
    # the rule of the grid shape, found by brute force over every shape that holds n: cells
    # within a factor 2 of square and few spare cells, where such a shape exists
    width, height = extent
    cell = citygen.MIN_BUILDING_SIDE + 6.0
    shapes = [(nx, ny) for nx in range(1, int(width // cell) + 1) for ny in range(1, int(height // cell) + 1)
              if nx * ny >= n]
    few_spare = max(math.ceil(1.35 * n), n + 3)
    good = {(nx, ny) for nx, ny in shapes
            if nx * ny <= few_spare and 0.5 <= (width / nx) / (height / ny) <= 2.0}
    assert good, "the case needs a well-proportioned shape"
    chosen = {citygen._choose_grid(width, height, n, 0, 6.0, np.random.default_rng(seed)) for seed in range(40)}
    assert chosen <= good and len(chosen) == len(good)


def test_courtyard_wings_are_drawn_between_the_narrowest_building_and_three_tenths_of_the_block() -> None:
    # a wing's thickness across a courtyard block of span S (its lot, m) is uniform between
    # 2 m and min((S - street) / 2, 0.3 S): the two full-width wings across the block's y
    # span, the two between them across its x span
    # a 60 x 60 m map (blocks of about 54 m: 0.3 S binds) and a 20 x 20 m one (its one block
    # spans 14 m: (S - street) / 2 binds)
    for side in (60.0, 20.0):
        _wing_fractions_are_uniform(side)


def _wing_fractions_are_uniform(side: float) -> None:
    fractions = []
    for seed in range(20):
        city = generate_city(CityParams((side, side), 4, (5.0, 10.0), street_width=6.0, courtyards=1), seed)
        r = rect_bounds(city)
        assert {b.complex_id for b in city.buildings} == {0}
        x_span, y_span = r[:, 2].max() - r[:, 0].min(), r[:, 3].max() - r[:, 1].min()
        for x0, y0, x1, y1 in r:
            full_width = x1 - x0 == pytest.approx(x_span, abs=1e-6)
            thickness, span = (y1 - y0, y_span) if full_width else (x1 - x0, x_span)
            top = max(citygen.MIN_BUILDING_SIDE, min((span - 6.0) / 2, 0.3 * span))
            assert citygen.MIN_BUILDING_SIDE - 2e-3 <= thickness <= top + 2e-3
            fractions.append((thickness - citygen.MIN_BUILDING_SIDE) / (top - citygen.MIN_BUILDING_SIDE))
    assert len(fractions) == 80
    assert np.mean(fractions) == pytest.approx(0.5, abs=0.12)   # uniform: sd of the mean 0.032


def _two_yard_arrangements(extent: tuple[float, float]) -> set[frozenset[tuple[bool, bool]]]:
    """The halves of the map (east?, north?) that two courtyards take, over 40 seeds."""
    arrangements = set()
    for seed in range(40):
        city = generate_city(CityParams(extent, 12, (5.0, 10.0), street_width=4.0, courtyards=2), seed)
        arrangements.add(frozenset((y.centroid.x > extent[0] / 2, y.centroid.y > extent[1] / 2)
                                   for y in city.courtyards))
    return arrangements


def test_two_courtyards_take_every_arrangement_a_grid_allows() -> None:
    # 18 x 24 m with 4 m streets is exactly 3 x 4 cells: two 2 x 2 blocks fit one above the
    # other (in the left or the right two columns) or diagonally (two ways), and over 40
    # seeds each of the four arrangements appears
    sw, se, nw, ne = (False, False), (True, False), (False, True), (True, True)
    assert _two_yard_arrangements((18.0, 24.0)) == {
        frozenset({sw, nw}), frozenset({se, ne}), frozenset({sw, ne}), frozenset({se, nw})}
    # and 24 x 18 m, 4 x 3 cells: side by side (in the lower or the upper two rows) or diagonally
    assert _two_yard_arrangements((24.0, 18.0)) == {
        frozenset({sw, se}), frozenset({nw, ne}), frozenset({sw, ne}), frozenset({nw, se})}


@pytest.mark.parametrize("extent", [(147.0, 59.0), (59.0, 147.0)])
def test_the_map_edge_is_a_street_centreline_on_all_four_sides(extent: tuple[float, float]) -> None:
    # lots start half a street from the map's edge as from any centreline, so on a dense map
    # some building on each side stands close to that margin (within 0.51 m on every one of
    # these seeds); the mixed map is cut along its longer side, either way round
    from dataclasses import replace

    params = replace(PRESETS.get("mixed"), extent=extent)
    half = params.street_width / 2
    gaps = []
    for seed in range(10):
        r = rect_bounds(generate_city(params, seed))
        gaps.append([r[:, 0].min() - half, r[:, 1].min() - half,
                     extent[0] - half - r[:, 2].max(), extent[1] - half - r[:, 3].max()])
    gaps = np.asarray(gaps)
    assert (gaps >= -1e-9).all()
    assert (np.median(gaps, axis=0) < 1.0).all(), np.median(gaps, axis=0)


def test_no_capacity_where_the_courtyards_do_not_fit() -> None:
    # 12 x 12 m with 4 m streets: 2 x 2 cells, room for one courtyard block and no second
    assert max_buildings((12.0, 12.0), 4.0, courtyards=1) == 4
    assert max_buildings((12.0, 12.0), 4.0, courtyards=2) == 0
    assert max_buildings((12.0, 11.0), 4.0, courtyards=1) == 0   # 2 x 1 cells: no 2 x 2 block


@pytest.mark.parametrize("layout, says_district", [("grid", False), ("mixed", True)])
def test_a_count_below_the_minimum_says_why(layout: str, says_district: bool) -> None:
    with pytest.raises(ConfigError) as err:
        check_params(CityParams((147.0, 59.0), 0, (5.0, 15.0), layout=layout))
    assert err.value.field == "n_buildings"
    assert ("one per district" in err.value.detail) == says_district


@pytest.mark.parametrize("along_x", [True, False])
def test_a_mixed_map_whose_cuts_round_unevenly_is_generated_or_refused_in_one_line(along_x: bool) -> None:
    # the district cuts are rounded to 1 mm, so near a whole number of cells one district can
    # be a column short of the others: the capacity is that of the narrowest district (the
    # map is cut along its longer side, either way round)
    for length in np.arange(31.990, 32.010, 0.00025):
        extent = (float(length), 20.0) if along_x else (20.0, float(length))
        params = CityParams(extent, 4, (5.0, 10.0), street_width=6.0, layout="mixed")
        try:
            city = generate_city(params, 0)
        except ConfigError as err:
            assert err.field == "extent" and "four districts" in err.detail
            assert max_buildings(params.extent, 6.0, "mixed") == 0
            continue
        assert len(city.buildings) == 4 and max_buildings(params.extent, 6.0, "mixed") >= 4
        check_geometry(city, 6.0)


@pytest.mark.parametrize("n, expected", [
    # 12 and 20 are quotas with remainders of 0.5 in every district: the two left over go to
    # the dense districts, the class that ranks first
    (12, [(False, 1), (False, 5), (True, 1), (True, 5)]),
    (20, [(False, 2), (False, 8), (True, 2), (True, 8)]),
    # 65 at 3:3:1:1 are quotas of 24.375 and 8.125: the one left over goes to the largest
    # remainder (a dense district), the tie between the two dense ones to the tall one
    (65, [(False, 8), (False, 24), (True, 8), (True, 25)]),
    # 67: quotas of 25.125 and 8.375, so the sparse districts have the larger remainder
    (67, [(False, 8), (False, 25), (True, 9), (True, 25)]),
])
def test_a_mixed_count_that_does_not_split_evenly_goes_by_largest_remainder_then_class(
        n: int, expected: list[tuple[bool, int]]) -> None:
    # whatever order the districts come in
    from dataclasses import replace

    # short heights well below the tall ones, so a district's class shows in one building
    params = replace(PRESETS.get("mixed"), n_buildings=n, short_height_range=(3.0, 8.0))
    tall_low = params.height_range[0]
    width = params.extent[0] / 4
    for seed in range(12):
        city = generate_city(params, seed)
        heights = np.array([b.height for b in city.buildings])
        district = (np.array([np.mean(b.footprint, axis=0)[0] for b in city.buildings]) // width).astype(int)
        counts = sorted((bool(heights[district == k].min() >= tall_low), int((district == k).sum())) for k in range(4))
        assert counts == expected, (seed, counts)


def test_the_mixed_presets_districts_are_the_dense_presets_heights() -> None:
    mixed = PRESETS.get("mixed")
    assert mixed.height_range == PRESETS.get("tall-dense").height_range == (11.8, 29.5)
    assert mixed.short_height_range == PRESETS.get("short-dense").height_range == (3.75, 12.5)


def test_a_preset_defaults_to_seed_0() -> None:
    for name in preset_names():
        assert preset_city(name) == cities(name)[0]


def test_a_mixed_map_too_small_for_a_building_per_district_has_no_capacity() -> None:
    assert max_buildings((30.0, 10.0), 6.0, "mixed") == 0   # districts of 7.5 m, cells of 8 m


def test_with_no_well_proportioned_grid_the_three_with_fewest_cells_are_drawn() -> None:
    # 300 x 16 m with 6 m streets: one or two rows of cells of at least 8 m, none of them
    # within a factor 2 of square for 4 buildings; found by brute force: the fewest cells,
    # ties to the better proportioned
    width, height, n = 300.0, 16.0, 4
    shapes = [(nx, ny) for nx in range(1, 38) for ny in range(1, 3) if nx * ny >= n]
    ratio = {s: abs(math.log((width / s[0]) / (height / s[1]))) for s in shapes}
    assert all(ratio[s] > math.log(2) for s in shapes if s[0] * s[1] <= n + 3)
    fewest = sorted(shapes, key=lambda s: (s[0] * s[1], ratio[s]))[:3]
    chosen = {citygen._choose_grid(width, height, n, 0, 6.0, np.random.default_rng(seed)) for seed in range(40)}
    assert chosen == set(fewest) == {(4, 1), (2, 2), (5, 1)}


def test_a_spare_cell_is_merged_into_a_lot_or_left_as_a_square() -> None:
    # 18 x 18 m with 4 m streets is exactly 3 x 3 cells of 6 m; 8 buildings leave one cell
    # spare. A one-cell lot is 2 m wide, so every building there is 2 x 2 m; a lot of two
    # cells is 8 m long. Over 12 seeds both happen.
    merged = squares = 0
    for seed in range(12):
        r = rect_bounds(generate_city(CityParams((18.0, 18.0), 8, (5.0, 10.0), street_width=4.0), seed))
        sides = np.sort(r[:, 2:] - r[:, :2], axis=1)
        assert (abs(sides[:, 0] - 2.0) <= 2e-3).all() and (sides[:, 1] <= 8.0 + 2e-3).all()
        long_ones = int((sides[:, 1] > 2.0 + 2e-3).sum())
        assert long_ones <= 1
        merged += long_ones
        squares += long_ones == 0
    assert merged > 0 and squares > 0


@pytest.mark.parametrize("extent", [(20.0, 20.0), (30.0, 30.0)])
def test_a_city_has_its_count_even_where_the_grid_has_spare_cells_to_merge(extent: tuple[float, float]) -> None:
    # one or two buildings on maps of 2 x 2 and 3 x 3 cells: more spare cells than buildings
    for n in (1, 2):
        for seed in range(30):
            city = generate_city(CityParams(extent, n, (5.0, 10.0)), seed)
            assert len(city.buildings) == n
            check_geometry(city, 6.0)


def test_the_mixed_short_districts_default_to_their_class_below_the_tall_ones() -> None:
    # no short_height_range: short districts draw from 0.3..1.0 x the tall range's lowest
    from dataclasses import replace

    params = replace(PRESETS.get("mixed"), short_height_range=None)
    tall_low = params.height_range[0]
    short_heights = []
    for seed in range(8):
        city = generate_city(params, seed)
        short_heights += [b.height for b in city.buildings if b.height < tall_low]
    assert len(short_heights) >= 8 * 30   # the two short districts hold 32 of the 64
    assert min(short_heights) >= 0.3 * tall_low - 0.01 and min(short_heights) < 0.4 * tall_low


def test_the_mixed_short_districts_span_a_given_short_range() -> None:
    from dataclasses import replace

    params = replace(PRESETS.get("mixed"), short_height_range=(3.0, 8.0))
    short_heights = [b.height for seed in range(4) for b in generate_city(params, seed).buildings
                     if b.height < params.height_range[0]]
    assert len(short_heights) >= 4 * 30
    assert min(short_heights) >= 3.0 and max(short_heights) <= 8.0
    assert min(short_heights) < 3.5 and max(short_heights) > 7.5     # uniform over the range


@pytest.mark.parametrize("profile", ["uniform", "skewed"])
@pytest.mark.parametrize("name", ["short-dense", "mixed"])
def test_heights_are_whole_centimetres(name: str, profile: str) -> None:
    from dataclasses import replace

    params = replace(PRESETS.get(name), height_profile=profile)
    for seed in range(3):
        cm = np.array([b.height for b in generate_city(params, seed).buildings]) * 100
        assert np.abs(cm - np.round(cm)).max() < 1e-6
        assert len(np.unique(cm)) > 10   # drawn, not one value


def test_city_params_takes_its_numbers_by_name_only() -> None:
    with pytest.raises(TypeError):
        city_params((60.0, 40.0), 5, None, 10.0)   # type: ignore[misc]


def test_a_density_too_low_for_one_building_still_gives_one() -> None:
    assert city_params((60.0, 40.0), density=0.5, tallest=10.0).n_buildings == 1   # 0.12 by the density


def test_a_mixed_map_refuses_more_courtyards_than_its_dense_districts_hold() -> None:
    # 16 buildings split 6 / 6 / 2 / 2: four courtyards would be two 4-wing yards in each
    # 6-building dense district, 8 wings for 6 buildings
    from dataclasses import replace

    params = replace(PRESETS.get("mixed"), n_buildings=16, courtyards=4)
    with pytest.raises(ConfigError) as err:
        generate_city(params, 0)
    assert err.value.field == "courtyards" and "allowed range [0, 2]" in err.value.detail
    assert courtyard_count(generate_city(replace(params, courtyards=2), 0)) == 2


def test_each_courtyard_of_a_mixed_map_is_one_complex_of_four_wings() -> None:
    # four courtyards are dealt two to each dense district: ids must not run into the next district's
    from collections import Counter
    from dataclasses import replace

    params = replace(PRESETS.get("mixed"), courtyards=4)
    for seed in range(3):
        ids = Counter(b.complex_id for b in generate_city(params, seed).buildings if b.complex_id is not None)
        assert len(ids) == 4 and set(ids.values()) == {4}, (seed, ids)


def test_a_square_mixed_map_is_cut_along_x() -> None:
    # the longer side is cut; on a square map the tie goes to x, so a seed's city stays the same
    city = generate_city(CityParams(extent=(80.0, 80.0), n_buildings=16, height_range=(10.0, 20.0),
                                    layout="mixed"), 0)
    column = np.array([np.mean(b.footprint, axis=0)[0] // 20.0 for b in city.buildings])
    # 16 buildings split 6 / 6 / 2 / 2 between dense and sparse districts, one per 20 m column
    assert sorted(int((column == k).sum()) for k in range(4)) == [2, 2, 6, 6]


def test_the_density_count_is_buildings_per_hectare_times_hectares_rounded() -> None:
    for density, count in ((40.999, 20), (41.002, 21), (10.0, 5)):   # 0.5 ha: 20.4995, 20.501, 5
        assert city_params((100.0, 50.0), density=density, tallest=20.0).n_buildings == count


@pytest.mark.parametrize("nx, ny, k", [(4, 4, 4), (6, 3, 3), (4, 3, 2), (5, 5, 4), (3, 6, 3)])
def test_courtyard_blocks_are_disjoint_and_inside_the_grid_on_every_seed(nx: int, ny: int, k: int) -> None:
    # a packing as tight as these fails its random tries on some seeds (4 x 4: about one in
    # five; 6 x 3: one in two hundred), and the aligned tiling stands in: 1000 seeds reach it
    for seed in range(1000):
        anchors = citygen._place_courtyards(nx, ny, k, np.random.default_rng(seed))
        cells = [(i + di, j + dj) for i, j in anchors for di in (0, 1) for dj in (0, 1)]
        assert len(anchors) == k and len(set(cells)) == 4 * k
        assert all(0 <= i < nx and 0 <= j < ny for i, j in cells), (seed, anchors)


def test_with_a_courtyard_in_a_3_by_3_grid_both_other_buildings_may_take_two_cells() -> None:
    # 18 x 18 m with 4 m streets, 6 buildings of which one courtyard's four: on the 3 x 3
    # grid the two others have five cells, and each may merge two (a lot 8 m long, so a
    # building over 5.6 m); the 2 x 3 and 3 x 2 grids leave one cell each (at most 5 m)
    both_merged = 0
    for seed in range(100):
        city = generate_city(CityParams((18.0, 18.0), 6, (5.0, 10.0), street_width=4.0, courtyards=1), seed)
        r = np.array([rect_bounds(city)[i] for i, b in enumerate(city.buildings) if b.complex_id is None])
        both_merged += int(((r[:, 2:] - r[:, :2]).max(axis=1) > 5.5).sum() == 2)
    assert both_merged >= 1   # 10 of these 100 seeds


@pytest.mark.parametrize("extent", [(320.0, 80.0), (330.0, 90.0), (200.0, 150.0), (96.0, 60.0), (33.0, 9.0)])
def test_the_mixed_capacity_is_the_most_buildings_the_checks_admit(extent: tuple[float, float]) -> None:
    # brute force over every count up to four full districts (each at most a quarter of the
    # long side by the whole short side, in 8 m cells)
    long_side, short_side = max(extent), min(extent)
    bound = 4 * int(long_side / 4 // 8) * int(short_side // 8)

    def admitted(n: int) -> bool:
        try:
            check_params(CityParams(extent=extent, n_buildings=n, height_range=(5.0, 15.0), layout="mixed"))
        except ConfigError:
            return False
        return True

    most = max((n for n in range(4, bound + 1) if admitted(n)), default=0)
    assert most > 0 and max_buildings(extent, 6.0, "mixed") == most


def test_a_mixed_map_of_one_cell_per_district_holds_four_buildings() -> None:
    # 32 x 8 m with 6 m streets: four districts of 8 x 8 m, one cell each
    assert max_buildings((32.0, 8.0), 6.0, "mixed") == 4
    assert len(generate_city(CityParams((32.0, 8.0), 4, (5.0, 10.0), layout="mixed"), 0).buildings) == 4
