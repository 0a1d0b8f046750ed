"""The report's adversarial section: how often each planner catches intruders.

The paper argues for ergodic coverage because a patrol on a fixed schedule "can be
exploited by the adversary" (Sections I-II, Discussion), and never measures it. Runs flown
with `intruders = true` carry capture probabilities per strategy and dwell
(`eval/intruders.py`); this section tables them against team size and tests the claim:
in every paired cell (city, team size), each ergodic planner catches the informed and the
timing intruder at least as often as Lawnmower. The verdict uses the findings' rule
(at least 3/4 of the comparisons agree: holds; at most 1/4: does not hold).
"""

from __future__ import annotations

from typing import Any, Sequence

from eval.experiments.findings import ERGODIC, Cells, Finding

STRONG = ("informed", "timing")


def capture_columns(runs: Sequence[dict[str, Any]]) -> list[str]:
    """capture_STRATEGY_DWELLs columns present in the table, in a stable order."""
    return sorted({k for r in runs for k in r if k.startswith("capture_")},
                  key=lambda c: (float(c.rsplit("_", 1)[1][:-1]), c))


def adversarial_finding(cells: Cells, columns: Sequence[str]) -> Finding:
    f = Finding(number=9, claim="Ergodic planners are harder to exploit than Lawnmower (their revisits are not "
                                "on a schedule an adversary can learn)",
                comparison="capture probability of the informed and timing intruders, each ergodic planner "
                           "against lawnmower, per city, team size and dwell (cell means over trials)")
    wins = 0
    for column in columns:
        if not column.split("_")[1] in STRONG:
            continue
        for city, n, axis in cells.conditions():
            base = cells.mean(column, city, "lawnmower", n, axis)
            for planner in ERGODIC:
                value = cells.mean(column, city, planner, n, axis)
                if base is None or value is None:
                    f.tally(None)
                    continue
                agrees = value >= base
                wins += int(agrees)
                f.tally(agrees, f"{column} {city} n={n}: {planner} {value:.2f} vs lawnmower {base:.2f}")
    return f.close(f"ergodic caught at least as often in {wins} comparisons")


def section(runs: Sequence[dict[str, Any]], planners: Sequence[str], axis: str | None) -> list[str]:
    """Markdown lines of the adversarial section; empty when no run sampled intruders."""
    columns = capture_columns(runs)
    if not columns:
        return []
    cells = Cells(runs, axis)
    finding = adversarial_finding(cells, columns)
    lines = ["## Adversarial: intruders slipping past", "",
             "Intruders sampled against each run's visit history (`eval/intruders.py`): a random one, an "
             "informed one that picks the points with the longest gaps learned in the first half, and a timing "
             "one that starts right after a drone leaves. Capture probability (mean over trials) per team size.",
             "", f"- **claim:** {finding.claim}", f"- **comparison:** {finding.comparison}",
             f"- **measured:** {finding.measured}", f"- **verdict:** {finding.verdict}", ""]
    for city in cells.cities:
        lines += [f"### {city}", "", "| planner | n | " + " | ".join(c.removeprefix("capture_") for c in columns)
                  + " | gap CoV |", "|---|---|" + "---|" * (len(columns) + 1)]
        for planner in planners:
            for n in cells.teams:
                values = [cells.mean(c, city, planner, n, None if axis is None else cells.axis_values[0])
                          for c in columns]
                if all(v is None for v in values):
                    continue
                cov = cells.mean("gap_cov_mean", city, planner, n, None if axis is None else cells.axis_values[0])
                lines.append(f"| {planner} | {n} | " + " | ".join("-" if v is None else f"{v:.2f}" for v in values)
                             + f" | {'-' if cov is None else f'{cov:.2f}'} |")
        lines.append("")
    return lines
