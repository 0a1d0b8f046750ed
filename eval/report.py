"""Human-readable summaries of mission results."""

from __future__ import annotations

from typing import Any

from eval.mission import MissionResult, city_label

_ROWS = [
    ("coverage_percent", "coverage", "%", "{:.1f}"),
    ("visits_mean", "visits per point", "", "{:.2f}"),
    ("revisit_time_mean_paper", "revisit time (paper mean)", "s", "{:.1f}"),
    ("revisit_time_mean", "revisit time (real gaps)", "s", "{:.1f}"),
    ("revisit_time_std", "  spread of real gaps", "s", "{:.1f}"),
    ("time_spent_mean", "time in view per point", "s", "{:.2f}"),
    ("building_contacts", "building contacts", "", "{}"),
    ("agent_contacts", "drone-drone contacts", "", "{}"),
    ("time_above_band_mean", "time above sensing band", "s", "{:.1f}"),
    ("distance_flown_mean", "distance flown per drone", "m", "{:.0f}"),
    ("energy_proxy_total", "thrust impulse (energy proxy)", "N s", "{:.0f}"),
    ("target_clips", "targets moved by the guard", "", "{}"),
]


def _fmt(template: str, value: Any) -> str:
    if value is None:
        return "-"
    try:
        return template.format(value)
    except (ValueError, TypeError):
        return str(value)


def summary_table(result: MissionResult) -> str:
    c = result.config
    m = result.metrics
    lines = [
        f"mission: {c.planner} x {c.agents} drones on {city_label(c)}, trial seed {c.seed}",
        f"flown:   {result.simulated_time:.1f} s simulated in {result.wall_time:.1f} s wall "
        f"({result.real_time_factor:.0f}x real time)",
        "",
        f"{'metric':<32}{'value':>12}  unit",
        f"{'-' * 32}{'-' * 12}  ----",
    ]
    for key, label, unit, template in _ROWS:
        if key in m:
            lines.append(f"{label:<32}{_fmt(template, m[key]):>12}  {unit}")
    failed = m.get("failures") or []
    lines.append(f"{'failed drones':<32}{len(failed):>12}")
    for f in failed:
        lines.append(f"  drone {f['agent']} at {f['time']:.1f} s: {f['reason']}")
    return "\n".join(lines)
