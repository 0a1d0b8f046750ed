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
