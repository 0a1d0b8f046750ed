"""A city out to files people can look at: a GLB scene, a top-down PNG map, a text summary.

Every write goes to a temporary file in the target's folder first and is renamed into place,
so an interrupted export never leaves a truncated file behind.
"""

from __future__ import annotations

import io
from pathlib import Path


import numpy as np

from urbansim.atomic import write_atomic
from urbansim.city import Building, City

GROUND_RGBA = (107, 115, 102, 255)
COURTYARD_RGBA = (0.55, 0.78, 0.45, 1.0)
COLORMAP = "viridis"

# glTF is y-up; the city is ENU (z-up). East stays +x, up becomes +y, north becomes -z.
ENU_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _height_colors(city: City) -> np.ndarray:
    """(n_buildings, 4) RGBA in [0, 1]: the colormap over 0..tallest m."""
    from matplotlib import colormaps

    heights = np.array([b.height for b in city.buildings], dtype=float)
    top = city.tallest if city.tallest > 0 else 1.0
    return colormaps[COLORMAP](heights / top)


def _prism(building: Building) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (2k, 3) in ENU m and outward-facing triangles of a convex footprint's prism."""
    xy = np.asarray(building.footprint, dtype=float)
    k = len(xy)
    vertices = np.vstack([np.column_stack([xy, np.zeros(k)]), np.column_stack([xy, np.full(k, building.height)])])
    faces = []
    for i in range(1, k - 1):
        faces.append((0, i + 1, i))            # floor, seen from below
        faces.append((k, k + i, k + i + 1))    # roof, seen from above
    for i in range(k):
        j = (i + 1) % k
        faces.append((i, j, k + j))            # counter-clockwise footprint: outward walls
        faces.append((i, k + j, k + i))
    return vertices, np.asarray(faces, dtype=np.int64)


def city_scene(city: City):  # -> trimesh.Scene
    """A trimesh scene: node "ground" (the map rectangle at z = 0) and "building{i}" per building.

    Node names match the MuJoCo geom names of `urbansim.world`. Coordinates are glTF's y-up
    frame (see ENU_TO_GLTF), metres.
    """
    import trimesh

    scene = trimesh.Scene()
    l1, l2 = city.extent
    ground_v = np.array([[0.0, 0.0, 0.0], [l1, 0.0, 0.0], [l1, l2, 0.0], [0.0, l2, 0.0]])
    ground = trimesh.Trimesh(vertices=ground_v @ ENU_TO_GLTF.T, faces=[[0, 1, 2], [0, 2, 3]], process=False)
    ground.visual.face_colors = GROUND_RGBA
    scene.add_geometry(ground, node_name="ground", geom_name="ground")
    colors = (np.round(_height_colors(city) * 255)).astype(np.uint8)
    for i, (b, rgba) in enumerate(zip(city.buildings, colors)):
        vertices, faces = _prism(b)
        mesh = trimesh.Trimesh(vertices=vertices @ ENU_TO_GLTF.T, faces=faces, process=False)
        mesh.visual.face_colors = rgba
        scene.add_geometry(mesh, node_name=f"building{i}", geom_name=f"building{i}")
    return scene


def export_glb(city: City, path: str | Path) -> Path:
    """Write `city` as a binary glTF (ground plane plus one coloured prism per building)."""
    data = city_scene(city).export(file_type="glb")
    write_atomic(path, data)
    return Path(path)


def export_map_png(city: City, path: str | Path, dpi: int = 150) -> Path:
    """Write a top-down map: footprints coloured by height (m), courtyards marked, axes in m."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    l1, l2 = city.extent
    width_in = 8.0
    fig = Figure(figsize=(width_in, max(2.5, width_in * 0.82 * l2 / l1 + 0.9)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set_facecolor((0.92, 0.92, 0.90))  # streets and squares
    norm = Normalize(0.0, city.tallest if city.tallest > 0 else 1.0)
    # an imported city's convex parts are drawn without edges, its true outlines over them
    polys = PolyCollection([b.footprint for b in city.buildings], cmap=COLORMAP, norm=norm,
                           edgecolors="face" if city.outlines else "black", linewidths=0.4)
    polys.set_array(np.array([b.height for b in city.buildings], dtype=float))
    ax.add_collection(polys)
    for outline in city.outlines:
        for ring in (outline.exterior, *outline.holes):
            ax.fill(*np.asarray(ring + ring[:1]).T, facecolor="none", edgecolor="black", linewidth=0.4)
    yards = city.courtyards
    for yard in yards:
        ax.fill(*yard.exterior.xy, color=COURTYARD_RGBA, hatch="///", edgecolor="darkgreen", linewidth=0)
    if yards:
        ax.legend(handles=[Patch(facecolor=COURTYARD_RGBA, hatch="///", edgecolor="darkgreen",
                                 label="enclosed courtyard")], loc="upper right", fontsize=8)
    ax.set_xlim(0, l1)
    ax.set_ylim(0, l2)
    ax.set_aspect("equal")
    ax.set_xlabel("x, east (m)")
    ax.set_ylabel("y, north (m)")
    seed = "" if city.seed is None else f", seed {city.seed}"
    count = (f"{len(city.outlines)} buildings ({len(city.buildings)} convex parts)" if city.outlines
             else f"{len(city.buildings)} buildings")
    ax.set_title(f"{city.name}{seed}: {l1:.2f} x {l2:.2f} m, {count}")
    fig.colorbar(polys, ax=ax, label="building height (m)", shrink=0.9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    write_atomic(path, buffer.getvalue())
    return Path(path)


def city_summary(city: City) -> str:
    """A one-screen text summary of `city` (areas in m^2, heights in m)."""
    l1, l2 = city.extent
    n = len(city.buildings)
    complexes = len({b.complex_id for b in city.buildings if b.complex_id is not None})
    yards = city.courtyards
    lines = [
        f"city        {city.name}" + ("" if city.seed is None else f" (seed {city.seed})"),
        f"extent      {l1:.2f} x {l2:.2f} m = {city.map_area:.1f} m^2",
        f"buildings   {n}" + (f" ({complexes} complexes)" if complexes else ""),
        f"free area   {city.free_area:.1f} m^2 ({100 * city.free_area / city.map_area:.1f} % of map)",
        f"tallest     {city.tallest:.2f} m",
        f"lowest      {city.lowest:.2f} m",
        f"courtyards  {len(yards)}" + (f" ({sum(y.area for y in yards):.1f} m^2)" if yards else ""),
    ]
    if city.params is not None:
        lines.append(f"streets     >= {city.params.street_width:g} m wide, layout {city.params.layout}")
    if city.outlines:
        lines[2] = (f"buildings   {len(city.outlines)} as {n} convex parts"
                    + (f" ({complexes} complexes)" if complexes else ""))
    if city.source is not None:
        src = city.source
        lines.append(f"source      {src.file} ({src.format}), bbox {', '.join(f'{v:.6f}' for v in src.bbox)} lon/lat")
        lines.append(f"data        {src.attribution}")
    return "\n".join(lines)
