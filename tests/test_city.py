"""City as data: JSON round trip, validation, building complexes and courtyards."""

from __future__ import annotations

import json

import pytest

from urbansim.city import Building, City, CityParams
from urbansim.errors import ConfigError


def rect(x0: float, y0: float, x1: float, y1: float, h: float = 10.0, complex_id: int | None = None) -> Building:
    return Building(((x0, y0), (x1, y0), (x1, y1), (x0, y1)), h, complex_id)


def ring(x0: float, y0: float, x1: float, y1: float, t: float, complex_id: int | None = 0) -> list[Building]:
    """Four wings closing a courtyard of (x1 - x0 - 2t) x (y1 - y0 - 2t) m."""
    return [rect(x0, y0, x1, y0 + t, 8.0, complex_id), rect(x0, y1 - t, x1, y1, 9.0, complex_id),
            rect(x0, y0 + t, x0 + t, y1 - t, 10.0, complex_id), rect(x1 - t, y0 + t, x1, y1 - t, 11.0, complex_id)]


def test_round_trip_keeps_complex_ids_and_params() -> None:
    params = CityParams(extent=(40.0, 30.0), n_buildings=5, height_range=(4.5, 11.0), street_width=4.0,
                        layout="mixed", courtyards=1, short_height_range=(1.5, 5.0))
    city = City("t", (40.0, 30.0), tuple(ring(5, 5, 20, 20, 3)) + (rect(25, 5, 30, 10),), params, seed=3)
    city.validate(min_street_width=4.0)
    back = City.from_json(city.to_json())
    assert back == city
    assert [b.complex_id for b in back.buildings] == [0, 0, 0, 0, None]
    assert back.params.short_height_range == (1.5, 5.0)


def test_building_without_complex_keeps_old_json_form() -> None:
    data = rect(1, 1, 3, 3).to_dict()
    assert "complex_id" not in data
    assert Building.from_dict(data).complex_id is None


@pytest.mark.parametrize("bad", [True, 1.5, "a"])
def test_bad_complex_id_is_rejected(bad: object) -> None:
    data = rect(1, 1, 3, 3).to_dict() | {"complex_id": bad}
    with pytest.raises(ConfigError) as err:
        Building.from_dict(data, "b")
    assert err.value.field == "b.complex_id"


def test_complex_members_may_touch_but_strangers_may_not() -> None:
    touching = (rect(2, 2, 6, 6, complex_id=1), rect(6, 2, 9, 6, complex_id=1))
    City("t", (20.0, 20.0), touching).validate(min_street_width=4.0)
    for ids in ((None, None), (1, 2), (1, None)):
        city = City("t", (20.0, 20.0), (rect(2, 2, 6, 6, complex_id=ids[0]), rect(6, 2, 9, 6, complex_id=ids[1])))
        with pytest.raises(ConfigError) as err:
            city.validate(min_street_width=4.0)
        assert err.value.field == "city.buildings[1]"


def test_complex_members_must_not_overlap() -> None:
    city = City("t", (20.0, 20.0), (rect(2, 2, 6, 6, complex_id=1), rect(5, 2, 9, 6, complex_id=1)))
    with pytest.raises(ConfigError, match="same complex"):
        city.validate()


def test_street_width_is_enforced_between_complexes() -> None:
    near = City("t", (40.0, 30.0), tuple(ring(2, 2, 14, 14, 3, 0)) + tuple(ring(17, 2, 29, 14, 3, 1)))
    near.validate(min_street_width=3.0)
    with pytest.raises(ConfigError, match="at least 4"):
        near.validate(min_street_width=4.0)


def test_ring_encloses_one_courtyard() -> None:
    city = City("t", (30.0, 30.0), tuple(ring(5, 5, 20, 22, 3)) + (rect(24, 5, 28, 9),))
    assert len(city.courtyards) == 1
    yard = city.courtyards[0]
    assert yard.bounds == pytest.approx((8, 8, 17, 19))
    assert yard.area == pytest.approx(9 * 11)
    # the courtyard is the one hole in the footprint union
    assert sum(len(p.interiors) for p in getattr(city.footprints, "geoms", [city.footprints])) == 1
    assert city.lowest == 8.0 and city.tallest == 11.0


def test_open_ring_has_no_courtyard() -> None:
    wings = ring(5, 5, 20, 22, 3)
    city = City("t", (30.0, 30.0), tuple(wings[:3]) + (rect(17, 8, 20, 18, 5.0, 0),))  # 1 m gap under the north wing
    assert city.courtyards == ()


def test_params_reject_unknown_keys() -> None:
    data = CityParams(extent=(10.0, 10.0), n_buildings=1, height_range=(5.0, 6.0)).to_dict()
    assert CityParams.from_dict(json.loads(json.dumps(data))) == CityParams(
        extent=(10.0, 10.0), n_buildings=1, height_range=(5.0, 6.0))
    with pytest.raises(ConfigError) as err:
        CityParams.from_dict(data | {"bogus": 1})
    assert err.value.field == "params"


# -- outlines: true footprints of imported cities ----------------------------------------

def test_from_outlines_splits_non_convex_buildings_and_groups_touching_ones() -> None:
    from shapely.geometry import Polygon

    ell = Polygon([(2, 2), (12, 2), (12, 5), (5, 5), (5, 12), (2, 12)])       # an L, clockwise-agnostic
    yard = Polygon([(20, 2), (20, 14), (32, 14), (32, 2)], [[(24, 6), (28, 6), (28, 10), (24, 10)]])
    left, right = Polygon([(2, 20), (8, 20), (8, 26), (2, 26)]), Polygon([(8, 20), (14, 20), (14, 26), (8, 26)])
    lone = Polygon([(20, 20), (26, 20), (26, 26), (20, 26)])
    city = City.from_outlines("t", (40.0, 30.0), [(ell, 10.0, "height", "way/1"), (yard, 8.0, "levels", None),
                                                  (left, 6.0, "default", None), (right, 7.0, "default", None),
                                                  (lone, 5.0, "height", None)])
    o = city.outlines
    assert [len(x.parts) for x in o] == [2, 4, 1, 1, 1]
    assert all(x.polygon.exterior.is_ccw and not any(r.is_ccw for r in x.polygon.interiors) for x in o)
    cid = [{city.buildings[k].complex_id for k in x.parts} for x in o]
    assert cid[2] == cid[3] and len(cid[2]) == 1 and None not in cid[2]       # shared wall: one complex
    assert cid[0] != cid[1] and None not in cid[0] | cid[1]                   # parts of one building touch
    assert cid[4] == {None}
    assert len(city.courtyards) == 1 and city.courtyards[0].area == pytest.approx(16.0)
    assert city.footprints.area == pytest.approx(sum(x.polygon.area for x in o))
    back = City.from_json(city.to_json())
    assert back == city and back.outlines[0].source_id == "way/1"


def test_outline_consistency_is_validated() -> None:
    from shapely.geometry import Polygon

    ell = Polygon([(2, 2), (12, 2), (12, 5), (5, 5), (5, 12), (2, 12)])
    data = City.from_outlines("t", (20.0, 20.0), [(ell, 10.0, "height", None)]).to_dict()
    bad_height = json.loads(json.dumps(data))
    bad_height["buildings"][0]["height"] = 9.0
    uncovered = json.loads(json.dumps(data))
    uncovered["outlines"][0]["parts"] = [0]
    orphan = json.loads(json.dumps(data))
    orphan["buildings"].append(rect(15, 15, 18, 18).to_dict())
    twice = json.loads(json.dumps(data))
    twice["outlines"][0]["parts"] = [0, 0, 1]
    rule = json.loads(json.dumps(data))
    rule["outlines"][0]["height_rule"] = "guess"
    for broken, match in ((bad_height, "outline's height"), (uncovered, "cover the outline"), (orphan, "no outline"),
                          (twice, "already a part"), (rule, "height_rule")):
        with pytest.raises(ConfigError, match=match):
            City.from_dict(broken)
