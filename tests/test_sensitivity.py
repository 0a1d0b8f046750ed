"""The sensitivity study's machinery: axes through the one owner, one-at-a-time experiment
files, and the verdict per axis value on tables whose answers are known.

Flights are short (2 drones, tens of ticks); what is checked is that every value reaches
every part that uses it, and that the report's statements follow from the verdicts.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from eval.cli import main
from eval.experiments import findings as F
from eval.experiments.spec import load_experiment
from eval.mission import MissionConfig, build_mission
from planners.flyover import FlyOver
from urbansim.citygen import PRESETS, preset_city
from urbansim.errors import ConfigError
from urbansim.protocols import Targets

ROOT = Path(__file__).resolve().parent.parent
CAMERA_BELOW_BODY = 0.16  # m, the camera site of assets/quadrotor.xml
SHIPPED_CLIMB, SHIPPED_DESCENT = 2.5, 1.5  # m/s, assets/gains.toml [limits]


# -- every axis value reaches every consumer ---------------------------------------------------
class _Climb:
    """Holds each drone over its start point, `dz` above where it started."""

    def __init__(self, dz: float) -> None:
        self.dz = dz

    def reset(self, spec, start, rng) -> None:  # noqa: ANN001 - the Planner protocol
        self.goal = start.copy()
        self.goal[:, 2] += self.dz

    def plan(self, t, positions, velocities) -> Targets:  # noqa: ANN001
        return Targets(self.goal.copy())


def _fly(ticks: int = 20, **config):
    mission = build_mission(MissionConfig(**{"city": "short-sparse", "planner": "biased-ergodic", "agents": 2,
                                             "points": 400, "steps": ticks, **config}))
    mission.simulation.reset()
    mission.simulation.run(ticks)
    return mission


def _parts_share_the_spec(mission) -> None:
    sim, spec = mission.simulation, mission.spec
    assert sim.planner.spec is spec and sim.planner.core.spec is spec and sim.planner.layer(FlyOver).spec is spec
    assert sim.sensor.spec is spec and mission.world.spec is spec and sim.sensor.city is spec.city
    assert mission.guard.city is spec.city and mission.world.city is spec.city


def _open_ground(city) -> np.ndarray:
    """A point of the map at least 8 m from every building (none of their roofs is near)."""
    free = city.free_space.buffer(-8.0)
    p = free.representative_point()
    return np.array([p.x, p.y])


@pytest.mark.parametrize("altitude", [4.0, 6.0, 8.0])
def test_the_sensing_altitude_reaches_every_part(altitude):
    mission = _fly(altitude=altitude)
    _parts_share_the_spec(mission)
    spec, world, sim = mission.spec, mission.world, mission.simulation
    assert spec.altitude == altitude
    assert np.allclose(world.start_positions[:, 2], altitude)               # start poses
    # the camera observes in the band around this altitude and not above it
    level = np.array([[1.0, 0.0, 0.0, 0.0]])
    xy = _open_ground(spec.city)
    for z, sees in ((altitude, True), (altitude + 0.4, True), (altitude + 0.6, False), (altitude - 0.6, False)):
        _, _, obs = sim.sensor.camera_state(np.array([[xy[0], xy[1], z]]), level)
        assert bool(obs[0]) is sees, z
    # the footprint the planners space lanes by is the disc of the camera's real height
    assert spec.footprint_radius == pytest.approx((altitude - CAMERA_BELOW_BODY) * math.tan(math.radians(45)))
    assert mission.metrics.above_band_altitude == pytest.approx(altitude + 0.5)   # metrics
    # the planner's required altitude in the open is this altitude, and over a roof it is the
    # sensing altitude or roof + clearance, whichever is higher
    flyover = sim.planner.layer(FlyOver)
    assert flyover.required_altitude(xy[None])[0] == pytest.approx(altitude)
    for b in spec.city.buildings[:6]:
        centre = np.array(b.polygon.centroid.coords[0])[None]
        assert flyover.required_altitude(centre)[0] == pytest.approx(max(altitude, b.height + 2.0), abs=1e-6)
    # the drones the ergodic law flies aim at this altitude
    targets = sim.planner.plan(sim.time, world.positions.copy(), world.velocities.copy())
    free = targets.mode == 0 if targets.mode is not None else np.ones(2, bool)
    assert np.allclose(targets.position[free, 2], altitude)


@pytest.mark.filterwarnings("ignore:drone . target")
@pytest.mark.parametrize("clearance", [1.0, 2.0])
def test_the_roof_clearance_reaches_the_planner_the_guard_and_the_world(clearance):
    mission = _fly(clearance=clearance)
    _parts_share_the_spec(mission)
    city = mission.spec.city
    tallest = max(city.buildings, key=lambda b: b.height)
    centre = np.array(tallest.polygon.centroid.coords[0])
    flyover = mission.simulation.planner.layer(FlyOver)
    assert flyover.required_altitude(centre[None])[0] == pytest.approx(tallest.height + clearance)
    moved, clipped = mission.guard.apply(np.array([[centre[0], centre[1], 3.0]]))
    assert clipped[0] and moved[0, 2] == pytest.approx(tallest.height + clearance)
    assert mission.world.ceiling == pytest.approx(tallest.height + clearance + mission.world.config.ceiling_margin)
    # avoiding-ergodic's obstacles are the buildings a drone at the altitude cannot pass over
    avoiding = build_mission(MissionConfig(city="short-sparse", planner="avoiding-ergodic", agents=2, points=100,
                                           clearance=clearance))
    avoiding.simulation.reset()
    blocking = [i for i, b in enumerate(city.buildings) if b.height + clearance > 4.0]
    assert avoiding.simulation.planner.core.obstacles.index.tolist() == blocking


@pytest.mark.filterwarnings("ignore:drone . target")
@pytest.mark.parametrize("profile", ["uniform", "skewed"])
def test_the_height_profile_reaches_the_city_the_world_the_guard_and_the_planner(profile):
    mission = _fly(height_profile=profile, city_seed=3)
    _parts_share_the_spec(mission)
    expected = preset_city("short-sparse", 3, profile)
    city = mission.spec.city
    assert city == expected and city.params.height_profile == profile
    assert city.tallest == PRESETS.get("short-sparse").height_range[1]
    # the world's building geoms stand as high as the city's buildings (a box's half height)
    import mujoco

    model = mission.world.model
    for i, b in enumerate(city.buildings):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"building{i}")
        assert 2 * model.geom_size[g][2] == pytest.approx(b.height)
    # the guard lifts targets over each roof, the planner plans crossings over each
    flyover = mission.simulation.planner.layer(FlyOver)
    for b in city.buildings:
        c = np.array(b.polygon.centroid.coords[0])
        assert mission.guard.apply(np.array([[c[0], c[1], 0.6]]))[0][0, 2] == pytest.approx(b.height + 2.0)
        assert flyover.required_altitude(c[None])[0] == pytest.approx(max(4.0, b.height + 2.0), abs=1e-6)
    # the ground points lie on free ground of this city
    import shapely

    points = mission.metrics.points
    assert not shapely.contains_xy(city.footprints, points[:, 0], points[:, 1]).any()


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_the_climb_scale_reaches_the_controller_and_the_planner_and_is_flown(scale):
    mission = _fly(ticks=5, climb_scale=scale)
    _parts_share_the_spec(mission)
    gains = mission.simulation.controller.gains
    assert gains.climb_rate == pytest.approx(scale * SHIPPED_CLIMB)
    assert gains.descent_rate == pytest.approx(scale * SHIPPED_DESCENT)
    assert mission.spec.limits == gains.flight_limits()            # what the planners plan with
    assert mission.spec.climb_rate == pytest.approx(scale * SHIPPED_CLIMB)
    # and the drones really climb and descend that fast: 12 m up, then 12 m down
    sim = mission.simulation
    sim.planner = _Climb(12.0)
    sim.reset()
    up = []
    for _ in range(60):
        sim.step()
        up.append(mission.world.velocities[:, 2].max())
    sim.planner.goal[:, 2] -= 12.0
    down = []
    for _ in range(60):
        sim.step()
        down.append(mission.world.velocities[:, 2].min())
    if scale == 1.0:
        assert max(up) <= 1.05 * SHIPPED_CLIMB and min(down) >= -1.05 * SHIPPED_DESCENT
    else:  # well past the shipped limits (the approach shaping caps a 12 m climb below 2x)
        assert max(up) > 1.4 * SHIPPED_CLIMB and min(down) < -1.5 * SHIPPED_DESCENT


def test_a_city_file_takes_no_height_profile(tmp_path):
    path = tmp_path / "city.json"
    path.write_text(preset_city("tall-sparse", 0).to_json())
    with pytest.raises(ConfigError) as err:
        MissionConfig(city=str(path), height_profile="skewed").validate()
    assert err.value.field == "height_profile"
    with pytest.raises(ConfigError) as err:
        MissionConfig(climb_scale=0.0).validate()
    assert err.value.field == "climb_scale"


# -- one-at-a-time experiment files ------------------------------------------------------------
OTHER_AXES = """
[[axes]]
field = "clearance"
values = [2.0, 1.0]
[[axes]]
field = "height_profile"
values = ["uniform", "skewed"]
[[axes]]
field = "climb_scale"
values = [1.0, 2.0]
"""
AXES = """
name = "axes"
cities = ["short-sparse", "tall-sparse"]
planners = ["lawnmower", "voronoi"]
agents = [2, 3]
trials = 2
steps = 20
[set]
points = 300
[[axes]]
field = "altitude"
values = [4.0, 6.0, 8.0]
""" + OTHER_AXES


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "axes.toml"
    path.write_text(text)
    return path


def test_axes_vary_one_at_a_time_and_share_the_baseline(tmp_path):
    experiment = load_experiment(_write(tmp_path, AXES))
    cells = 2 * 2 * 2 * 2
    points = 1 + 2 + 1 + 1 + 1   # the baseline, then each other value of each axis
    assert len(experiment.runs) == cells * points
    assert len({r.run_id for r in experiment.runs}) == len(experiment.runs)
    baseline = {"altitude": 4.0, "clearance": 2.0, "height_profile": "uniform", "climb_scale": 1.0}
    seen = set()
    for run in experiment.runs:
        labels = run.labels(None)
        moved = {f for f, b in baseline.items() if labels[f] != b}
        assert len(moved) <= 1
        for f in baseline:   # the labels are what the run flies
            assert getattr(run.config, f) == labels[f]
        seen.add(next(iter(moved)) + f"={labels[next(iter(moved))]}" if moved else "baseline")
    assert seen == {"baseline", "altitude=6.0", "altitude=8.0", "clearance=1.0", "height_profile=skewed",
                    "climb_scale=2.0"}


def test_the_shipped_sensitivity_file_plans_the_runs_its_header_says():
    path = ROOT / "experiments" / "sensitivity.toml"
    header = path.read_text().split("\n\n")[0]
    said = int(re.search(r"(\d+) runs", header).group(1))
    experiment = load_experiment(path)
    assert len(experiment.runs) == said
    assert set(experiment.planners) == {"lawnmower", "ergodic", "biased-ergodic", "avoiding-ergodic", "voronoi",
                                        "rectangular"}
    assert set(experiment.cities) == {"tall-dense", "tall-sparse", "short-dense", "short-sparse"}
    assert {r.agents for r in experiment.runs} == {4, 10, 20}
    assert {r.config.steps for r in experiment.runs} == {15000}
    assert dict(experiment.axes) == {"altitude": (4.0, 6.0, 8.0), "clearance": (2.0, 1.0),
                                     "height_profile": ("uniform", "skewed"), "climb_scale": (1.0, 2.0),
                                     "turbulence": ("none", "light")}


BAD_AXES = [
    ("axes", AXES + '[axis]\nfield = "band"\nvalues = [0.5, 0.6]\n'),
    ("axes[0].values", AXES.replace("values = [4.0, 6.0, 8.0]", "values = [4.0]")),
    ("axes[0].values", AXES.replace("values = [4.0, 6.0, 8.0]", "values = [4.0, 6.0, 4.0]")),
    ("axes[0].values[1]", AXES.replace("values = [4.0, 6.0, 8.0]", 'values = [4.0, "high"]')),
    ("axes[0].values[1]", AXES.replace("values = [4.0, 6.0, 8.0]", "values = [4.0, 500.0]")),
    ("axes[2].values[1]", AXES.replace('values = ["uniform", "skewed"]', 'values = ["uniform", "lognormal"]')),
    ("axes[1].field", AXES.replace('field = "clearance"', 'field = "altitude"')),
    ("axes[0].field", AXES.replace('field = "altitude"', 'field = "hover_height"')),
    ("axes[0].field", AXES.replace('field = "altitude"', 'field = "agents"')),
    ("axes[0].colour", AXES.replace('field = "altitude"', 'field = "altitude"\ncolour = 1')),
    ("set.altitude", AXES.replace("points = 300", "points = 300\naltitude = 5.0")),
    ("override[0].set.clearance", AXES + '[[override]]\nwhere = { planner = "voronoi" }\nset = { clearance = 3.0 }\n'),
    ("axes", AXES.replace("[[axes]]", "[axes]", 1).split("[[axes]]")[0]),
]


@pytest.mark.parametrize("field,text", BAD_AXES, ids=[f"{b[0]}-{i}" for i, b in enumerate(BAD_AXES)])
def test_bad_axes_exit_2_and_write_nothing(tmp_path, capsys, field, text):
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"urbansim: error: {field}"), err
    assert not out.exists()


# -- verdicts per axis value on synthetic tables -------------------------------------------------
SYN_AXES = [("altitude", [4.0, 8.0]), ("clearance", [2.0, 1.0])]
SYN_POINTS = [{"altitude": 4.0, "clearance": 2.0}, {"altitude": 8.0, "clearance": 2.0},
              {"altitude": 4.0, "clearance": 1.0}]


def _synthetic() -> list[dict]:
    """Short cities, three team sizes, three trials, at each axis point. Finding 2 (biased beats
    avoiding) holds except at altitude 8, where avoiding wins; finding 4 (ergodic visits fewer)
    holds everywhere; the rest lack the planners they need."""
    rows = []
    for point in SYN_POINTS:
        flips = point["altitude"] == 8.0
        for city in ("short-dense", "short-sparse"):
            for n in (4, 10, 20):
                for t in range(3):
                    noise = 0.1 * t
                    cover = {"biased-ergodic": 60.0 + (-6 if flips else 6), "avoiding-ergodic": 60.0,
                             "lawnmower": 50.0, "ergodic": 55.0}
                    visits = {"biased-ergodic": 2.0, "avoiding-ergodic": 2.2, "lawnmower": 4.0, "ergodic": 2.5}
                    for p in cover:
                        rows.append({"city": city, "planner": p, "agents": n, "trial": t, "steps": 100,
                                     "city_seed": 0, "height_profile": None, **point,
                                     "coverage_percent": cover[p] + noise, "visits_mean": visits[p] + noise / 10,
                                     "observing_share": 0.5, "above_band_share": 0.1})
    return rows


def test_verdicts_per_axis_value_find_the_flip_and_the_robust_finding():
    points = F.sensitivity(_synthetic(), [], SYN_AXES)
    assert [(p.field, p.value, p.baseline, p.runs) for p in points] == [
        ("altitude", 4.0, True, 72), ("altitude", 8.0, False, 72),
        ("clearance", 2.0, True, 72), ("clearance", 1.0, False, 72)]
    by = {(p.field, p.value): {f.number: f for f in p.findings} for p in points}
    assert by[("altitude", 4.0)][2].verdict == F.HOLDS and by[("altitude", 4.0)][2].value == pytest.approx(6.0)
    assert by[("altitude", 8.0)][2].verdict == F.FAILS and by[("altitude", 8.0)][2].value == pytest.approx(-6.0)
    assert by[("clearance", 1.0)][2].verdict == F.HOLDS
    assert by[("clearance", 1.0)][4].value == pytest.approx(np.median([2.0 / 4.0, 2.2 / 4.0, 2.5 / 4.0]), rel=0.02)
    verdicts = {v.number: v for v in F.robustness(points)}
    two, four = verdicts[2], verdicts[4]
    assert two.status == F.FLIPS and two.hinges == ["altitude"] and two.changes == [("altitude", 8.0, F.FAILS)]
    assert "hinges on altitude" in two.statement and "clearance" not in two.hinges
    assert four.status == F.ROBUST and four.baseline_verdict == F.HOLDS and "robust" in four.statement
    assert verdicts[1].status == F.UNTESTED    # no tall city flew


def test_a_verdict_that_only_moves_between_mixed_and_failing_shifts():
    rows = _synthetic()
    # at clearance 1 biased wins in one short city only: mixed; at the baseline it loses in both
    for r in rows:
        if r["planner"] == "biased-ergodic":
            wins = r["clearance"] == 1.0 and r["city"] == "short-dense"
            r["coverage_percent"] = 66.0 if wins else 54.0
    verdicts = {v.number: v for v in F.robustness(F.sensitivity(rows, [], SYN_AXES))}
    assert verdicts[2].baseline_verdict == F.FAILS
    assert verdicts[2].status == F.SHIFTS and verdicts[2].hinges == ["clearance"]


def test_the_report_section_says_where_an_axis_contradicts_the_paper(tmp_path):
    from eval.experiments.figures import sensitivity_figure
    from eval.experiments.report import write_report

    rows = _synthetic()
    info = {"axes": [{"field": f, "values": v, "baseline": v[0]} for f, v in SYN_AXES], "planned_runs": len(rows)}
    path, findings = write_report(tmp_path, rows, [], info, name="syn")
    text = path.read_text()
    section = text.split("## Sensitivity")[1].split("## Verdicts at the baseline")[0]
    line_8m = next(line for line in section.splitlines() if line.startswith("| altitude | 8.0 |"))
    # short-sparse's tallest is 7.2 m: 8 m contradicts the paper; short-dense's 12.5 m does not
    assert "not below the tallest building of short-sparse (7.2 m)" in line_8m and "short-dense" not in line_8m
    assert "does not hold (-6)" in line_8m
    line_4m = next(line for line in section.splitlines() if line.startswith("| altitude | 4.0 (baseline) |"))
    assert "contradicts" not in line_4m and "holds (6)" in line_4m
    assert "Finding 2 holds at the baseline but does not hold at altitude = 8: it hinges on altitude." in section
    assert "Flipping: 2 (on altitude)" in section
    # buildings passed at the altitude, counted here from the city itself
    city = preset_city("short-sparse", 0)
    passed = sum(b.height <= 8.0 - 2.0 for b in city.buildings)
    assert f"short-sparse: tallest 7.2 m, {passed} of 23 buildings passed at 8 m" in section
    # the verdicts table below is the baseline's
    assert findings[1].verdict == F.HOLDS
    written = sensitivity_figure("altitude", [4.0, 8.0], rows, [], SYN_AXES, tmp_path / "sens")
    assert [p.suffix for p in written] == [".png", ".pdf"] and written[0].read_bytes()[:4] == b"\x89PNG"


# -- the pipeline end to end ---------------------------------------------------------------------
TINY = """
name = "tiny-sensitivity"
cities = ["short-sparse"]
planners = ["lawnmower", "biased-ergodic"]
agents = [2]
trials = 1
steps = 200
[set]
points = 400
log_every = 50
[[axes]]
field = "altitude"
values = [4.0, 8.0]
""" + OTHER_AXES


def test_a_tiny_sensitivity_sweep_runs_gathers_plots_and_reports(tmp_path, capsys):
    from eval.experiments.gather import read_table

    path = _write(tmp_path, TINY)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    runs = read_table(out / "runs.csv")
    assert len(runs) == 2 * 5    # 2 planners x (baseline + 4 other values)
    manifest = json.loads((out / "sweep.json").read_text())
    assert [a["field"] for a in manifest["axes"]] == ["altitude", "clearance", "height_profile", "climb_scale"]
    for r in runs:  # the columns the report reads are what each run flew
        doc = json.loads((out / "runs" / r["run_id"] / "metrics.json").read_text())
        assert doc["config"]["altitude"] == r["altitude"] and doc["config"]["climb_scale"] == r["climb_scale"]
    skewed = [r for r in runs if r["height_profile"] == "skewed"]
    assert len(skewed) == 2 and all(r["altitude"] == 4.0 for r in skewed)
    assert main(["plot", str(out)]) == 0
    for field in ("altitude", "clearance", "height_profile", "climb_scale"):
        assert (out / "figures" / f"sensitivity_{field}.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["report", str(out)]) == 0
    report = (out / "REPORT.md").read_text()
    assert "## Sensitivity: one assumption at a time" in report and "10 of 10 planned" in report
    assert "not below the tallest building of short-sparse (7.2 m)" in report
    assert "### Which findings survive which assumptions" in report


def test_urbansim_city_writes_a_skewed_preset(tmp_path, capsys):
    from urbansim.city import City

    assert main(["city", "--preset", "short-sparse", "--height-profile", "skewed", "--seed", "2",
                 "--out", str(tmp_path)]) == 0
    assert City.load(tmp_path / "city.json") == preset_city("short-sparse", 2, "skewed")


def test_a_figure_legend_names_every_line_of_every_panel_once():
    # finding 1 is about tall cities only: its panel lacks the short ones, which the other
    # panels draw, and the legend must still name them
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.experiments.figures import _legend_entries

    fig, axs = plt.subplots(1, 3, squeeze=False)
    axs[0][0].plot([0, 1], label="tall-dense")
    axs[0][0].plot([0, 1], label="all cities")
    axs[0][1].plot([0, 1], label="short-sparse")
    axs[0][1].plot([0, 1], label="tall-dense")
    axs[0][2].plot([0, 1], label="short-dense")
    handles, labels = _legend_entries(axs, last=("all cities",))
    assert labels == ["tall-dense", "short-sparse", "short-dense", "all cities"]
    assert [h.get_label() for h in handles] == labels
    plt.close(fig)
