"""The tuning tool: step-response metrics, requirements, cost, search and the `tune` CLI."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from controllers import ControllerGains, load_gains
from controllers.tuning import (Evaluation, ManoeuvreMetrics, Requirement, _step_numbers, cost, evaluate, fly,
                                measure, optimize, plot, requirements)
from eval import tune
from helpers import help_entries


def test_step_numbers_first_order():
    tau, dt = 0.5, 0.001
    t = np.arange(1, 6001) * dt
    y = 5.0 * (1 - np.exp(-t / tau))
    rise, overshoot, settle = _step_numbers(t, y, 5.0)
    assert rise == pytest.approx(tau * math.log(9), abs=2 * dt)
    assert overshoot == 0.0
    assert settle == pytest.approx(tau * math.log(50), abs=2 * dt)


def test_step_numbers_second_order_overshoot():
    zeta, wn, dt = 0.5, 4.0, 0.0005
    t = np.arange(1, 20001) * dt
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    _, overshoot, settle = _step_numbers(t, y, 1.0)
    assert overshoot == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)), rel=1e-3)
    assert 0 < settle < 4 / (zeta * wn) * 1.2
    _, _, never = _step_numbers(t, 0.5 * y, 1.0)
    assert never == math.inf


def test_fly_and_measure_hover():
    tr = fly("hover", load_gains())
    assert tr.pos.shape == (2500, 3) and tr.command.shape == (2500, 4) and tr.t[-1] == pytest.approx(10.0)
    m = measure(tr)
    assert m.position_std <= 0.02 and m.peak_tilt_deg < 1.0 and not m.ground_contact
    assert 0.45 < m.peak_command_ratio < 0.55  # hover is half the rotor limit at thrust/weight 2


def test_requirements_lines_and_cost_penalty():
    common = dict(peak_speed=3.0, command_roughness=0.0, saturation_fraction=0.0)
    good = ManoeuvreMetrics("lateral_step", overshoot_pct=2.0, inside_0p1_time=3.0, **common)
    bad = ManoeuvreMetrics("lateral_step", overshoot_pct=15.0, inside_0p1_time=math.inf, **common)
    req_good = requirements({"lateral_step": good})
    req_bad = requirements({"lateral_step": bad})
    assert [r.passed for r in req_good] == [True, True]
    assert [r.passed for r in req_bad] == [False, False]
    assert req_good[0].line().startswith("PASS  5 m lateral step overshoot: 2 %")
    assert req_bad[1].line().startswith("FAIL  ")
    g = ControllerGains()
    j_good = cost(Evaluation(g, {}, {"lateral_step": good}, req_good))
    j_bad = cost(Evaluation(g, {}, {"lateral_step": bad}, req_bad))
    assert j_bad - j_good >= 20.0  # 10 per failed requirement at least
    assert isinstance(req_good[0], Requirement)


def test_optimize_small_budget_improves_or_keeps(tmp_path):
    lines: list[str] = []
    start = ControllerGains(xy_vel_p=1.0)
    result = optimize(start, iterations=4, progress=lines.append)
    assert len(lines) == 4 and all(line.startswith("eval ") for line in lines)
    assert result.evaluations == 4
    assert result.cost <= result.start_cost
    result.gains.validate()


def test_plot_writes_pngs(tmp_path):
    ev = evaluate(load_gains(), ["climb", "circle"])
    paths = plot(ev, tmp_path)
    assert sorted(p.name for p in paths) == ["circle.png", "climb.png"]
    assert all(p.stat().st_size > 10_000 and p.read_bytes()[:4] == b"\x89PNG" for p in paths)


# -- the command line -------------------------------------------------------------------------

def _parser():
    parser = argparse.ArgumentParser(prog="urbansim")
    sub = parser.add_subparsers(dest="command")
    p = tune.add_parser(sub)
    return parser, p


def _args(*argv):
    parser, _ = _parser()
    return parser.parse_args(["tune", *argv])


def test_every_flag_states_its_default(capsys):
    from eval.cli import main

    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    entries = help_entries(capsys.readouterr().out)
    flags = [f for f in entries if f.startswith("--") and f != "--help"]
    assert {"--manoeuvres", "--optimize", "--gains", "--out", "--iterations", "--save", "--no-plots"} <= set(flags)
    for flag in flags:
        assert "default" in entries[flag], flag
    assert "count" in entries["--iterations"] and "PNG" in entries["--out"]


def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "tune"
    assert tune.run(_args("--manoeuvres", "hover,loop", "--out", str(out))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("urbansim: error: --manoeuvres: unknown manoeuvre 'loop'")
    bad = tmp_path / "bad.toml"
    bad.write_text("[velocity]\nxy_vel_p = -3.0\n")
    assert tune.run(_args("--gains", str(bad), "--out", str(out))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("urbansim: error: velocity.xy_vel_p: must be")
    assert tune.run(_args("--optimize", "--iterations", "0", "--out", str(out))) == 2
    assert "--iterations" in capsys.readouterr().err
    assert not out.exists()


def test_cli_flies_and_reports(tmp_path, capsys):
    out = tmp_path / "tune"
    assert tune.run(_args("--manoeuvres", "lateral_step,hover", "--out", str(out))) == 0
    text = capsys.readouterr().out
    assert "PASS  5 m lateral step overshoot" in text and "FAIL" not in text
    assert sorted(p.name for p in out.iterdir()) == ["hover.png", "lateral_step.png"]


def test_cli_failing_requirement_exits_1(tmp_path, capsys):
    from controllers.gains import save_gains

    slow = tmp_path / "slow.toml"
    save_gains(load_gains().replace(u_max=0.8), slow)
    assert tune.run(_args("--manoeuvres", "lateral_step", "--gains", str(slow), "--no-plots",
                          "--out", str(tmp_path / "o"))) == 1
    assert "FAIL  5 m lateral step inside 0.1 m" in capsys.readouterr().out


def test_cli_optimize_writes_gains_with_header(tmp_path, capsys):
    save = tmp_path / "g.toml"
    rc = tune.run(_args("--optimize", "--iterations", "2", "--manoeuvres", "hover", "--no-plots",
                        "--out", str(tmp_path / "o"), "--save", str(save)))
    assert rc == 0
    text = save.read_text()
    assert "# Produced by: urbansim tune --optimize --iterations 2" in text
    load_gains(save)
    assert capsys.readouterr().out.count("eval ") == 2
