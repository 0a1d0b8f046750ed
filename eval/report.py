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
    ("ground_contacts", "ground contacts", "", "{}"),
    ("time_above_band_mean", "time above sensing band", "s", "{:.1f}"),
    ("observing_share", "drone time observing", "", "{:.1%}"),
    ("distance_flown_mean", "distance flown per drone", "m", "{:.0f}"),
    ("energy_proxy_total", "thrust impulse (energy proxy)", "N s", "{:.0f}"),
    ("target_clips", "targets moved by the guard", "", "{}"),
]


OBSERVING_WARNING = 0.05   # share of drone time observing below which a run is flagged


def observing_warning(result: MissionResult, threshold: float = OBSERVING_WARNING) -> str | None:
    """A line flagging a planner whose drones hardly observe, or None.

    A method that spends its mission above the sensing band still reports revisit times
    (0 for points never revisited reads as ideal), so such a run must not pass unnoticed.
    """
    m = result.metrics
    share = m.get("observing_share")
    if share is None or share >= threshold:
        return None
    c = result.config
    flown = result.simulated_time
    return (f"urbansim: warning: {c.planner} drones observed {share:.1%} of their time (below {threshold:.0%}); "
            f"each spent {m.get('time_above_band_mean', 0.0):.1f} s of {flown:.1f} s above the sensing band")


def mode_line(result: MissionResult) -> str | None:
    """Where the team's time went, by flight mode (largest first), or None if not reported."""
    shares = result.metrics.get("mode_share") or {}
    parts = sorted(((v, k) for k, v in shares.items() if v), reverse=True)
    if not parts:
        return None
    return "drone time by mode: " + ", ".join(f"{k} {v:.1%}" for v, k in parts)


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
    cycle = (m.get("planner_report") or {}).get("cycle_observing_share")
    if cycle is not None:
        lines.append(f"{'cycle length in sensing band':<32}{_fmt('{:.1%}', cycle):>12}")
    modes = mode_line(result)
    if modes:
        lines.append(modes)
    failed = m.get("failures") or []
    warnings = (result.mujoco_warnings or {}).get("counts") or {}
    if warnings:
        lines.append("MuJoCo warnings: " + ", ".join(f"{k} {v}" for k, v in sorted(warnings.items())))
    lines.append(f"{'failed drones':<32}{len(failed):>12}")
    for f in failed:
        lines.append(f"  drone {f['agent']} at {f['time']:.1f} s: {f['reason']}")
    if m.get("intruders"):
        from eval.intruders import summary_lines

        lines += ["", *summary_lines(m["intruders"])]
    return "\n".join(lines)
