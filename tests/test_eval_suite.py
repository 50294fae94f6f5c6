"""The fixed suites: which runs they hold, the config each run gets, and the bars every run must meet."""

from __future__ import annotations

import pytest
import yaml

from msotq.app.eval_suite import SUITES, Bars, SuiteCase, bar_failures, case_config, get_suite, suite_jobs, suite_markdown
from msotq.config import MsotqConfig, load_config
from msotq.errors import InputError

GOOD = {"tracked_fraction": 0.97, "identity_switches": 0, "collisions": 0, "people_collisions": 0, "falls": 0}


def test_eval_suite_is_held_out_from_the_tuning_seeds() -> None:
    """The evaluation suite shares no seed with the tuning set, and runs the issue's five scenarios."""
    tuning, ev = SUITES["tuning"], SUITES["eval"]
    assert not set(tuning.seeds) & set(ev.seeds)
    assert [c.scenario for c in ev.cases] == ["default", "corridor", "blocks", "open", "crowd"]
    assert ev.seeds == (101, 102, 103) and ev.duration_s == 180.0
    with pytest.raises(InputError, match="--suite"):
        get_suite("nope")


def test_suite_jobs_carry_each_case_config(tmp_path) -> None:
    """Every job's config is the user's with the case's scenario and overrides on top."""
    base = load_config(overrides={"sim": {"lidar": {"range_noise_m": 0.03}}})
    suite = SUITES["tuning"]
    case = SuiteCase("corridor", {"sim": {"world": {"n_blocks": 3}}})
    jobs = suite_jobs(type(suite)("t", "test", (case,), (5, 6), 12.0), base, str(tmp_path))
    assert [(j.scenario, j.seed, j.duration_s) for j in jobs] == [("corridor", 5, 12.0), ("corridor", 6, 12.0)]
    cfg = MsotqConfig.model_validate(yaml.safe_load(jobs[0].config_yaml))
    assert cfg.sim.world.scenario == "corridor" and cfg.sim.world.n_blocks == 3
    assert cfg.sim.lidar.range_noise_m == 0.03
    assert case_config(base, SuiteCase("open")).sim.world.n_blocks == base.sim.world.n_blocks


def test_bars_are_checked_on_every_run() -> None:
    """A run misses its bars on any one figure; a figure the report lacks is a miss, not a pass."""
    bars = Bars()
    assert bar_failures(GOOD, bars) == []
    assert bar_failures({**GOOD, "tracked_fraction": 0.94}, bars) == ["tracked 94.0 % < 95 %"]
    assert bar_failures({**GOOD, "identity_switches": 2}, bars) == ["identity switches 2 > 0"]
    assert bar_failures({**GOOD, "falls": 1, "collisions": 1}, bars) == ["collisions 1 > 0", "falls 1 > 0"]
    missing = dict(GOOD)
    del missing["people_collisions"]
    assert bar_failures(missing, bars) == ["people collisions not reported"]
    assert bar_failures({"error": "boom"}, bars) == ["failed: boom"]
    assert bar_failures({**GOOD, "tracked_fraction": 0.91}, Bars(min_tracked_fraction=0.9)) == []


def test_suite_table_has_one_section_per_case() -> None:
    suite = SUITES["eval"]
    rows = [{"scenario": c.scenario, "seed": s, **GOOD} for c in suite.cases for s in suite.seeds]
    rows[0] = {**rows[0], "tracked_fraction": 0.5}
    text = suite_markdown(suite, rows)
    for case in suite.cases:
        assert f"### {case.scenario}" in text
    assert text.count("| met |") == len(rows) - 1
    assert "tracked 50.0 % < 95 %" in text


def test_crowd_case_runs_people_a_look_alike_and_the_fast_target() -> None:
    """The crowd case's config holds what the issue names: four pedestrians, the look-alike, the fast target."""
    crowd = next(c for c in SUITES["eval"].cases if c.scenario == "crowd")
    cfg = case_config(load_config(), crowd)
    assert cfg.sim.actors.n_pedestrians == 4 and cfg.sim.actors.distractor
    assert cfg.sim.target.profile == "fast"
    assert crowd.bars.min_tracked_fraction == 0.90
