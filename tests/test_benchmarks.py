"""The benchmark scripts: their command lines refuse bad values without a traceback, and
bench_breakdown.py's arithmetic on hand-made totals and its timings of a real run."""

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_breakdown as bd  # noqa: E402
from bench_args import completed, count, seconds  # noqa: E402


@pytest.mark.parametrize("parse, text, value", [
    (count(), "3", 3), (count(0), "0", 0), (seconds, "0.5", 0.5), (seconds, "200", 200.0),
])
def test_argument_types_take_good_values(parse, text, value):
    assert parse(text) == value


@pytest.mark.parametrize("parse, text, message", [
    (count(), "0", "must be at least 1, got 0"), (count(), "-2", "must be at least 1"),
    (count(), "2.5", "expected a whole number, got '2.5'"), (seconds, "0", "positive, finite"),
    (seconds, "-1", "positive, finite"), (seconds, "nan", "positive, finite"), (seconds, "inf", "positive, finite"),
    (seconds, "ten", "expected a time in s, got 'ten'"),
])
def test_argument_types_name_what_they_take(parse, text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        parse(text)


def test_a_run_that_failed_stops_the_benchmark_with_its_error_and_folder(tmp_path):
    """A failing plant (a pitch limit of 0.11 deg, reached in the transient): the benchmark stops naming the
    run, the FMU's error and a copy of the run's folder that stays."""
    case = bd.scenario("adaptive", 5.0, None)
    case.plant_parameters["theta_limit"] = 0.002
    result = bd.run_scenario(case, tmp_path / "failing")
    assert not result.complete
    with pytest.raises(SystemExit) as stopped:
        completed(result, "the adaptive run")
    message = str(stopped.value.code)
    assert "the adaptive run did not complete:" in message and result.summary["error"] in message
    kept = Path(message.rsplit("(what it computed is kept in ", 1)[1].rstrip(")"))
    try:  # a copy outside the benchmark's temporary folder, which goes when the benchmark stops
        assert kept.name == result.run_dir.name and kept.parent != result.run_dir.parent
        assert (kept / "results.csv").read_bytes() == (result.run_dir / "results.csv").read_bytes()
    finally:
        shutil.rmtree(kept.parent)
    assert completed(bd.run_scenario(bd.scenario("adaptive", 0.05, None), tmp_path / "fine"), "a run").complete


@pytest.mark.parametrize("script, args, option", [
    ("bench_paper.py", ["--repeat", "0"], "--repeat"),
    ("bench_event_exchange.py", ["--stop-time", "0"], "--stop-time"),
    ("bench_peers.py", ["--formation-stop-time", "-1"], "--formation-stop-time"),
    ("bench_campaign.py", ["--cases", "0"], "--cases"),
    ("bench_network.py", ["--calls", "0"], "--calls"),
    ("bench_weight_ports.py", ["--repeat", "x"], "--repeat"),
    ("bench_breakdown.py", ["--stop-time", "nan"], "--stop-time"),
    ("bench_scale.py", ["--repeat", "0"], "--repeat"),
    ("bench_step.py", ["--agents", "1"], "--agents"),
])
def test_a_bad_value_is_a_usage_error_naming_the_option(script, args, option):
    """Before any run: exit code 2, argparse's message naming the option, no traceback."""
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2, done.stderr
    assert f"argument {option}:" in done.stderr and "Traceback" not in done.stderr


def test_split_leaves_the_rest_of_the_wall_time_to_the_loop():
    """Over 10 steps: the doSteps lie inside step 2 (its remainder is the transfers), the maths inside the
    doSteps; ``loop`` is the wall time less the top-level pieces."""
    totals = {"controllers": 4e-3, "plants": 2e-3, "leader": 1e-3, "controller_maths": 3e-3, "plant_maths": 1.5e-3,
              "step_simulators": 8e-3, "exchange": 1e-3, "recorder": 0.5e-3, "tracking_monitor": 0.2e-3}
    us = bd.split(totals, wall=11e-3, steps=10, pieces=bd.COSIM)
    assert list(us) == list(bd.COSIM)
    assert_allclose(us["transfers"], 100.0)  # (8 - 4 - 2 - 1) ms / 10
    assert_allclose(us["communication_monitor"], 0.0)  # not timed in this run
    assert_allclose(us["loop"], 1100.0 - 800.0 - 100.0 - 50.0 - 20.0)
    direct = bd.split({"controller_maths": 3e-3, "plant_maths": 1e-3, "exchange": 0.5e-3}, 5e-3, 10, bd.DIRECT)
    assert_allclose([direct[k] for k in bd.DIRECT], [300.0, 100.0, 50.0, 50.0])


@pytest.mark.parametrize("cosim_wall, direct_wall", [(11e-3, 5e-3), (6e-3, 7e-3)])
def test_the_extra_cost_adds_up_to_the_difference_of_the_totals(cosim_wall, direct_wall):
    totals = {"controllers": 4e-3, "plants": 2e-3, "leader": 1e-3, "controller_maths": 3e-3, "plant_maths": 1.5e-3,
              "step_simulators": 8e-3, "exchange": 1e-3, "recorder": 0.5e-3, "tracking_monitor": 0.2e-3,
              "communication_monitor": 0.1e-3}
    cosim = bd.split(totals, cosim_wall, 10, bd.COSIM)
    direct = bd.split({"controller_maths": 2.5e-3, "plant_maths": 1e-3, "exchange": 0.5e-3}, direct_wall, 10, bd.DIRECT)
    extra = bd.extra_cost(cosim, direct)
    assert_allclose(sum(extra.values()), (cosim_wall - direct_wall) / 10 * 1e6)
    assert_allclose([extra["fmus"], extra["maths"], extra["observers"]], [250.0, 100.0, 80.0])


def test_timed_counts_by_key_once_per_outermost_call_and_restores_the_method():
    class Base:
        def __init__(self, name):
            self.name = name

        def work(self, x):
            return 2 * x

    class Thing(Base):
        def outer(self, x):
            return self.work(x) + 1  # the same key inside: counted once

    totals = {}
    timing = bd.Timing(totals)
    with bd.timed(Thing, "work", timing, lambda thing: thing.name), \
            bd.timed(Thing, "outer", timing, lambda thing: thing.name):
        assert [Thing("a").work(1), Thing("b").outer(2), Thing("a").work(3)] == [2, 5, 6]
        timing.counting = False
        assert Thing("c").work(4) == 8  # not counting: not timed
    assert "work" not in vars(Thing) and "outer" in vars(Thing) and Thing.work is Base.work
    assert sorted(totals) == ["a", "b"] and all(v >= 0 for v in totals.values())


def test_a_timing_counts_only_while_the_call_it_follows_runs():
    class Run:
        def run(self, inner):
            return inner()

    timing = bd.Timing({}, counting=False)
    seen = []
    with bd.counting_while(Run, "run", timing):
        seen.append(timing.counting)
        assert Run().run(lambda: timing.counting) is True
        seen.append(timing.counting)
    assert seen == [False, False] and "run" in vars(Run)


def test_a_real_run_is_timed_piece_by_piece(tmp_path):
    """A 0.3-s paper run in this process: every piece is timed (the maths inside the FMUs too, through
    their own copies of the package), the pieces sit inside one another as :func:`bench_breakdown.split`
    assumes, and they add up to the stepping loop's time."""
    case = bd.scenario("adaptive", 0.3, None)
    bd.run_scenario(case, tmp_path / "first")  # loads the FMUs' copies of the maths
    totals: dict = {}
    with bd.instrumented(totals, direct=False):
        result = bd.run_scenario(case, tmp_path / "timed")
    assert result.complete
    assert set(totals) == {*bd.ROLES, *bd.MATHS, "step_simulators", "exchange", *bd.OBSERVERS}
    assert totals["controller_maths"] < totals["controllers"] and totals["plant_maths"] < totals["plants"]
    assert sum(totals[r] for r in bd.ROLES) < totals["step_simulators"]
    us = bd.split(totals, result.outcome.wall_time, result.outcome.steps, bd.COSIM)
    assert min(us.values()) > 0, us
    assert_allclose(sum(us[k] for k in bd.COSIM if k not in bd.MATHS),
                    result.outcome.wall_time / result.outcome.steps * 1e6)
    direct_totals: dict = {}
    with bd.instrumented(direct_totals, direct=True):
        direct = bd.run_direct(case)
    assert set(direct_totals) == {*bd.MATHS, "exchange"}
    assert min(bd.split(direct_totals, direct.wall_time, direct.steps, bd.DIRECT).values()) > 0


def test_the_summary_takes_its_pieces_from_the_median_repeat():
    """Three repeats of different speeds: the step times are medians, the pieces those of the repeat whose
    timed step is the median, and its extra cost adds up to that repeat's timed less direct step."""
    def repeat(scale):
        totals = {"controllers": 4e-3, "plants": 2e-3, "leader": 1e-3, "controller_maths": 3e-3,
                  "plant_maths": 1.5e-3, "step_simulators": 8e-3, "exchange": 1e-3, "recorder": 0.5e-3,
                  "tracking_monitor": 0.2e-3, "communication_monitor": 0.1e-3}
        direct = {"controller_maths": 2.5e-3, "plant_maths": 1e-3, "exchange": 0.5e-3}
        return {"steps": 10, "cosim_step_us": 1000.0 * scale, "instrumented_step_us": 1100.0 * scale,
                "direct_step_us": 400.0 * scale, "instrumented_direct_step_us": 500.0 * scale,
                "cosim_us": bd.split({k: v * scale for k, v in totals.items()}, 11e-3 * scale, 10, bd.COSIM),
                "direct_us": bd.split({k: v * scale for k, v in direct.items()}, 5e-3 * scale, 10, bd.DIRECT)}

    out = bd.summarize([repeat(1.0), repeat(3.0), repeat(2.0)], "adaptive")
    assert_allclose([out["cosim_step_us"], out["instrumented_step_us"], out["overhead"]], [2000.0, 2200.0, 2.5])
    assert out["pieces_of"] == {"instrumented_step_us": 2200.0, "instrumented_direct_step_us": 1000.0}
    assert_allclose(out["cosim_us"]["controllers"], 800.0)
    assert_allclose(sum(out["extra_us"].values()), 2200.0 - 1000.0)
    even = bd.summarize([repeat(1.0), repeat(4.0), repeat(3.0), repeat(2.0)], "adaptive")
    assert even["pieces_of"]["instrumented_step_us"] == 2200.0  # the lower middle of an even count
    assert_allclose(even["cosim_step_us"], 2500.0)


@pytest.mark.parametrize("script, args", [
    ("bench_breakdown.py", ["--stop-time", "0.015"]),
    ("bench_event_exchange.py", ["--stop-time", "1e9"]),
    ("bench_campaign.py", ["--stop-time", "0.015"]),
])
def test_options_that_make_an_invalid_scenario_are_a_usage_error(script, args):
    """A stop time the scenario refuses (not a whole number of steps, or too many): the scenario's own
    message, before any run, exit code 2."""
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2, done.stderr
    assert "the scenario these options make is not valid" in done.stderr and "simulation.stop_time" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("drift", [0.0, 0.02, -0.03])
def test_a_ratio_against_the_runs_around_it_cancels_a_linear_drift(drift):
    """Rounds of a one-process run then a 2-process run taking 0.55 of it, on a machine whose speed drifts
    linearly (``drift`` per run): the ratio against the runs before and after is 0.55 for every run but the
    last, while the one against the run before carries the drift of one run."""
    import bench_scale

    speed = [1.0 + drift * j for j in range(12)]  # the VM's slowness at each of 12 runs, one after the other
    ones, twos = [2.0 * speed[2 * i] for i in range(6)], [0.55 * 2.0 * speed[2 * i + 1] for i in range(6)]
    ratios = bench_scale.sandwiched(ones, twos)
    assert_allclose(ratios[:-1], 0.55, rtol=1e-12)
    assert_allclose(ratios[-1], twos[-1] / ones[-1])
    assert_allclose([b / a for a, b in zip(ones, twos)], [0.55 * speed[2 * i + 1] / speed[2 * i] for i in range(6)])


def test_bench_step_times_each_stepping_of_the_simulators(tmp_path):
    """bench_step.timed_stepping: one duration per macro step of a one-process run (each within the run's
    stepping time), and the algorithm's function restored."""
    import bench_step
    from orchestrator.master import algorithm

    original = algorithm.step_simulators
    with bench_step.timed_stepping() as durations:
        result = bd.run_scenario(bench_step.ring_scenario(2, 0.05), tmp_path / "ring")
    assert result.complete and algorithm.step_simulators is original
    assert len(durations) == result.outcome.steps == 5
    assert 0 < sum(durations) < result.outcome.wall_time
