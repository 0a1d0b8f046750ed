"""Exports: the GLB scene reloads with the city's geometry; the PNG is a real image; writes are atomic."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from urbansim import export
from urbansim.city import Building, City
from urbansim.citygen import preset_city
from urbansim.export import ENU_TO_GLTF, city_summary, export_glb, export_map_png

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def city() -> City:
    return preset_city("tall-dense", seed=5)


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_glb_reloads_with_one_mesh_per_building(city: City, tmp_path: Path) -> None:
    path = export_glb(city, tmp_path / "city.glb")
    scene = trimesh.load(path)
    assert isinstance(scene, trimesh.Scene)
    names = set(scene.geometry)
    assert names == {"ground"} | {f"building{i}" for i in range(len(city.buildings))}
    l1, l2 = city.extent
    # glTF is y-up: east -> x, up -> y, north -> -z
    assert np.allclose(scene.bounds, [[0, 0, -l2], [l1, city.tallest, 0]], atol=1e-4)
    for i, b in enumerate(city.buildings):
        mesh = scene.geometry[f"building{i}"]
        enu = mesh.vertices @ ENU_TO_GLTF  # row vectors; the inverse of an orthonormal map is its transpose
        x0, y0, x1, y1 = b.bounds
        assert np.allclose(enu.min(axis=0), [x0, y0, 0], atol=1e-4)
        assert np.allclose(enu.max(axis=0), [x1, y1, b.height], atol=1e-4)
        assert mesh.is_watertight
        assert mesh.volume == pytest.approx(b.polygon.area * b.height, rel=1e-5)
    assert scene.geometry["ground"].area == pytest.approx(l1 * l2, rel=1e-6)


def test_glb_colours_follow_height(city: City, tmp_path: Path) -> None:
    scene = trimesh.load(export_glb(city, tmp_path / "c.glb"))
    tallest = max(range(len(city.buildings)), key=lambda i: city.buildings[i].height)
    lowest = min(range(len(city.buildings)), key=lambda i: city.buildings[i].height)

    def rgb(i: int) -> np.ndarray:
        colors = np.asarray(scene.geometry[f"building{i}"].visual.vertex_colors)[:, :3].astype(int)
        assert (colors == colors[0]).all(), "one colour per building"
        return colors[0]

    from matplotlib import colormaps

    for i in (tallest, lowest):
        expected = np.round(np.asarray(colormaps[export.COLORMAP](city.buildings[i].height / city.tallest))[:3] * 255)
        assert np.abs(rgb(i) - expected).max() <= 1
    assert not np.array_equal(rgb(tallest), rgb(lowest))


def test_png_is_a_real_image(city: City, tmp_path: Path) -> None:
    small = export_map_png(city, tmp_path / "small.png", dpi=40)
    large = export_map_png(city, tmp_path / "large.png", dpi=80)
    w_small, h_small = png_size(small)
    w_large, h_large = png_size(large)
    assert w_small > 0 and h_small > 0
    assert w_large == pytest.approx(2 * w_small, rel=0.05)
    import matplotlib.image

    pixels = matplotlib.image.imread(large)
    assert pixels.shape[:2] == (h_large, w_large)
    assert pixels[..., :3].std() > 0.05  # not a blank canvas


def test_writes_are_atomic(city: City, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "map.png"
    target.write_bytes(b"old")

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr("matplotlib.figure.Figure.savefig", broken)
    with pytest.raises(RuntimeError):
        export_map_png(city, target)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png"]
    monkeypatch.undo()
    export_glb(city, tmp_path / "map.glb")
    export_map_png(city, target, dpi=30)
    assert target.read_bytes()[:8] == PNG_SIGNATURE
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.glb", "map.png"]


def test_non_box_footprints_export(tmp_path: Path) -> None:
    hexagon = tuple((10 + 3 * np.cos(a), 10 + 3 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 7)[:-1])
    city = City("hex", (20.0, 20.0), (Building(tuple((float(x), float(y)) for x, y in hexagon), 7.0),))
    city.validate()
    mesh = trimesh.load(export_glb(city, tmp_path / "hex.glb")).geometry["building0"]
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(city.buildings[0].polygon.area * 7.0, rel=1e-5)
    assert png_size(export_map_png(city, tmp_path / "hex.png", dpi=30))[0] > 0


def test_summary_reports_the_geometry() -> None:
    city = preset_city("short-dense", seed=2)
    text = city_summary(city)
    assert len(text.splitlines()) <= 24
    free = city.map_polygon.area - sum(b.polygon.area for b in city.buildings)  # disjoint footprints
    assert f"{free:.1f} m^2" in text
    assert f"{100 * free / city.map_area:.1f} %" in text
    assert f"{max(b.height for b in city.buildings):.2f} m" in text
    assert f"{min(b.height for b in city.buildings):.2f} m" in text
    assert f"courtyards  {len(city.courtyards)}" in text and len(city.courtyards) >= 1
    assert "64.26 x 53.80 m" in text and "buildings   79" in text
    assert export.city_summary is city_summary
