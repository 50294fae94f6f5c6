"""The scenario sweep's plumbing: seed parsing, aggregation, and the same jobs through the
local process pool and a local Ray instance."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.errors import InputError
from msotq.errors import DataError
from msotq.app.scenario_sweep import (Job, aggregate, job_config, merge_sweeps, parse_seeds, run_job, run_sweep,
                                     success, write_sweep)
from msotq.config import config_to_yaml, load_config


def square_job(x: int) -> dict:
    """A cheap stand-in for run_job: the pool and Ray paths must return rows in job order."""
    return {"scenario": "default", "seed": x, "value": x * x}


def test_parse_seeds() -> None:
    assert parse_seeds("1-3,7,9-10") == [1, 2, 3, 7, 9, 10]
    for bad in ("", "3-1", "a", "1-b"):
        with pytest.raises(InputError, match="--seeds"):
            parse_seeds(bad)


def test_success_needs_no_fall_no_collision_no_identity_switch_and_tracking() -> None:
    good = {"falls": 0, "collisions": 0, "tracked_fraction": 0.95}
    assert success(good)
    assert not success({**good, "collisions": 1})
    assert not success({**good, "falls": 1})
    assert not success({**good, "tracked_fraction": 0.5})
    assert not success({**good, "people_collisions": 1})
    assert not success({**good, "identity_switches": 1})
    assert not success({"error": "boom"})


def test_a_failed_run_keeps_its_traceback_in_its_folder(tmp_path) -> None:
    """A run that raises is a failed row naming the error; its folder keeps the whole traceback."""
    job = Job(scenario="default", seed=1, duration_s=1.0, out_dir=str(tmp_path / "run"),
              config_yaml="sim:\n  no_such_section: 1\n")
    row = run_job(job)
    assert row["error"].startswith("ValidationError")
    text = (tmp_path / "run" / "error.txt").read_text()
    assert text.startswith("Traceback") and "no_such_section" in text
    assert row["traceback_file"] == str(tmp_path / "run" / "error.txt")


def test_aggregate_counts_and_medians() -> None:
    rows = [{"falls": 0, "collisions": 0, "tracked_fraction": f, "longest_tracked_s": 10.0,
             "median_reacquire_s": 2.0, "mean_following_distance_m": 1.6, "ape_rmse_m": 0.05,
             "stack_compute_s_per_sim_s": 0.4} for f in (0.8, 0.92, 0.97)] + [{"error": "x"}]
    agg = aggregate(rows)
    assert agg["runs"] == 4 and agg["failed_runs"] == 1
    assert agg["success_rate"] == pytest.approx(0.5)
    assert agg["median_tracked_fraction"] == pytest.approx(0.92)


def test_aggregate_pools_every_reacquisition() -> None:
    """The pooled median is over the reacquisitions, not the runs' medians: runs with 1, 3 and
    0 reacquisitions give a pooled median (3.0) unlike the median of medians (5.5). A row from a
    report without the list makes the pooled figure unknown rather than partial."""
    base = {"falls": 0, "collisions": 0, "tracked_fraction": 0.95}
    rows = [{**base, "median_reacquire_s": 9.0, "reacquire_s": [9.0]},
            {**base, "median_reacquire_s": 2.0, "reacquire_s": [1.0, 2.0, 4.0]},
            {**base, "median_reacquire_s": float("nan"), "reacquire_s": []}]
    agg = aggregate(rows)
    assert agg["median_median_reacquire_s"] == pytest.approx(5.5)
    assert agg["reacquisitions"] == 4
    assert agg["pooled_median_reacquire_s"] == pytest.approx(3.0)
    old = aggregate(rows + [{**base, "median_reacquire_s": 1.0, "reacquire_s": None}])
    assert old["reacquisitions"] is None and np.isnan(old["pooled_median_reacquire_s"])


def test_local_pool_keeps_job_order() -> None:
    rows = run_sweep([3, 1, 2], workers=2, fn=square_job)
    assert [r["value"] for r in rows] == [9, 1, 4]


def test_ray_local_instance_matches_pool() -> None:
    pytest.importorskip("ray")
    jobs = [4, 2, 5]
    assert run_sweep(jobs, ray_address="local", fn=square_job) == run_sweep(jobs, workers=1, fn=square_job)


def test_merge_sweeps_tabulates_halves_as_one(tmp_path) -> None:
    """Two halves of a sweep (seeds 1-2 and 3) give the rows and aggregate of the whole; the
    same seed in both halves, or a folder without sweep.json, is an error naming it."""
    row = {"falls": 0, "collisions": 0, "losses": 0, "longest_tracked_s": 10.0, "median_reacquire_s": 2.0,
           "mean_following_distance_m": 1.6, "ape_rmse_m": 0.05, "stack_cpu_s_per_sim_s": 0.4}
    halves = {"a": [(2, 0.5), (1, 0.95)], "b": [(3, 0.97)]}
    for name, runs in halves.items():
        (tmp_path / name).mkdir()
        rows = [{"scenario": "default", "seed": sd, "tracked_fraction": f, **row} for sd, f in runs]
        write_sweep(tmp_path / name, rows, aggregate(rows))
    merged = merge_sweeps([tmp_path / "b", tmp_path / "a"])
    assert [r["seed"] for r in merged] == [1, 2, 3]
    agg = aggregate(merged)
    assert agg["runs"] == 3 and agg["success_rate"] == pytest.approx(2 / 3)
    assert agg["median_tracked_fraction"] == pytest.approx(0.95)
    with pytest.raises(DataError, match="seed 3: in more than one"):
        merge_sweeps([tmp_path / "b", tmp_path / "b"])
    with pytest.raises(DataError, match="sweep.json"):
        merge_sweeps([tmp_path / "a", tmp_path / "missing"])
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "sweep.json").write_text('{"aggregate": {}}')
    with pytest.raises(DataError, match="field 'runs'"):
        merge_sweeps([tmp_path / "c"])


def test_a_sweeps_scenario_brings_its_presets() -> None:
    """`--scenarios crowd` runs the crowd: its people, look-alike and fast target, not only its walls."""
    cfg = job_config(Job("crowd", 1, 1.0, "unused", config_to_yaml(load_config())))
    assert cfg.sim.world.scenario == "crowd"
    assert cfg.sim.actors.n_pedestrians == 4 and cfg.sim.actors.distractor
    assert cfg.sim.target.profile == "fast"
    plain = job_config(Job("corridor", 1, 1.0, "unused", config_to_yaml(load_config())))
    assert plain.sim.actors.n_pedestrians == 0 and not plain.sim.actors.distractor
