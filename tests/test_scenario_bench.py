"""The scenario sweep's plumbing: seed parsing, aggregation, and the same jobs through the
local process pool and a local Ray instance."""

from __future__ import annotations

import pytest

from msotq.errors import InputError
from msotq.eval.scenario_bench import aggregate, parse_seeds, run_sweep, success


def square_job(x: int) -> dict:
    """A cheap stand-in for run_job: the pool and Ray paths must return rows in job order."""
    return {"scenario": "default", "seed": x, "value": x * x}


def test_parse_seeds() -> None:
    assert parse_seeds("1-3,7,9-10") == [1, 2, 3, 7, 9, 10]
    for bad in ("", "3-1", "a", "1-b"):
        with pytest.raises(InputError, match="--seeds"):
            parse_seeds(bad)


def test_success_needs_no_fall_no_collision_and_tracking() -> None:
    good = {"falls": 0, "collisions": 0, "tracked_fraction": 0.95}
    assert success(good)
    assert not success({**good, "collisions": 1})
    assert not success({**good, "falls": 1})
    assert not success({**good, "tracked_fraction": 0.5})
    assert not success({"error": "boom"})


def test_aggregate_counts_and_medians() -> None:
    rows = [{"falls": 0, "collisions": 0, "tracked_fraction": f, "longest_tracked_s": 10.0,
             "median_reacquire_s": 2.0, "mean_following_distance_m": 1.6, "ape_rmse_m": 0.05,
             "stack_compute_s_per_sim_s": 0.4} for f in (0.8, 0.92, 0.97)] + [{"error": "x"}]
    agg = aggregate(rows)
    assert agg["runs"] == 4 and agg["failed_runs"] == 1
    assert agg["success_rate"] == pytest.approx(0.5)
    assert agg["median_tracked_fraction"] == pytest.approx(0.92)


def test_local_pool_keeps_job_order() -> None:
    rows = run_sweep([3, 1, 2], workers=2, fn=square_job)
    assert [r["value"] for r in rows] == [9, 1, 4]


def test_ray_local_instance_matches_pool() -> None:
    pytest.importorskip("ray")
    jobs = [4, 2, 5]
    assert run_sweep(jobs, ray_address="local", fn=square_job) == run_sweep(jobs, workers=1, fn=square_job)
