"""The target's profiles: `gentle` is the route and speeds as they were (against a stored trajectory),
`fast` cruises at 1.0-1.3 m/s on a smoothed route with its lateral acceleration and yaw rate capped."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from msotq.config import load_config
from msotq.config.sim import SimConfig
from msotq.sim.target_motion import target_path
from msotq.sim.world_spec import build_world_spec

GENTLE = Path(__file__).parent / "data" / "target_path_gentle.npz"


def _cfg(scenario: str, profile: str) -> SimConfig:
    return load_config(overrides={"sim": {"world": {"scenario": scenario}, "target": {"profile": profile}}}).sim


@pytest.mark.parametrize("scenario,seed", [("default", 1), ("default", 2), ("corridor", 1), ("corridor", 2)])
def test_gentle_path_is_the_stored_one(scenario: str, seed: int) -> None:
    """The stored trajectory (every 50th sample of 60 s) was made before the fast profile existed."""
    ref = np.load(GENTLE)
    cfg = _cfg(scenario, "gentle")
    p, _ = target_path(build_world_spec(cfg.world, seed), cfg.target, np.random.default_rng(seed), 60.0)
    k = f"{scenario}_{seed}"
    assert len(p.t_s) == int(ref[k + "_n"])
    assert np.array_equal(p.xy_m[::50], ref[k + "_xy"])
    assert np.array_equal(p.yaw_rad[::50], ref[k + "_yaw"])
    assert np.array_equal(p.t_s[::50], ref[k + "_t"])


@pytest.mark.parametrize("scenario,seed", [("default", 1), ("default", 3), ("blocks", 2), ("corridor", 4)])
def test_fast_path_cruises_and_turns_within_its_limits(scenario: str, seed: int) -> None:
    """Speed: half the time at or above 1.0 m/s, never above 1.3; |v * yaw rate| (the centripetal
    acceleration) within 5 % of its cap and the yaw rate within its limit (10 ms differences); rare
    stands, each at a sharp corner; and every sample clear of the world by the planner's inflation, less one cell."""
    cfg = _cfg(scenario, "fast")
    tc = cfg.target
    spec = build_world_spec(cfg.world, seed)
    p, _ = target_path(spec, tc, np.random.default_rng(seed), 120.0)
    dt = np.diff(p.t_s)
    v = np.diff(p.s_m) / dt
    yaw_rate = np.diff(p.yaw_rad) / dt
    driving = p.t_s[1:] < p.t_s[np.flatnonzero(np.diff(p.s_m) > 0)[-1]]  # before the route's end
    v, yaw_rate = v[driving], yaw_rate[driving]
    assert v.max() <= tc.fast_speed_mps[1] + 1e-6
    assert np.percentile(v, 50) >= tc.fast_speed_mps[0] - 1e-6
    assert np.mean(v > 0.8) >= 0.6
    moving = v > 0.05
    assert np.percentile(np.abs(v * yaw_rate)[moving], 99.9) <= 1.05 * tc.fast_lateral_accel_mps2
    assert np.abs(yaw_rate).max() <= 1.05 * tc.max_yaw_rate_radps
    # It stands only to turn a corner too sharp for an arc (the heading turns by 45 degrees or more within
    # 1 m of the stand: a reversal, or a tight gap between blocks), and for under 10 % of the time (2.6-5.9 %
    # on these cases, 1.3-11 % on other seeds: how many such corners a route has is the world's).
    slow = v < 0.05
    assert np.mean(slow) < 0.10
    t_s, s_m = p.t_s[1:][driving], p.s_m[1:][driving]
    heading = np.unwrap(np.asarray(p.yaw_rad[1:], float)[driving])
    for k in np.flatnonzero(np.diff(slow.astype(int)) == 1) + 1:
        near = np.abs(s_m - s_m[k]) <= 1.0
        assert np.degrees(heading[near].max() - heading[near].min()) >= 45.0, f"a stand at {t_s[k]:.2f} s"
    assert np.all(spec.is_free(p.xy_m, tc.inflation_m - 1.5 * tc.grid_resolution_m))


def test_fast_path_turns_while_driving_through_corners() -> None:
    """No stop-and-turn at corners: where the heading changes the Husky keeps moving."""
    cfg = _cfg("default", "fast")
    p, route = target_path(build_world_spec(cfg.world, 1), cfg.target, np.random.default_rng(1), 60.0)
    assert len(route) > 5
    dt = np.diff(p.t_s)
    v, w = np.diff(p.s_m) / dt, np.abs(np.diff(p.yaw_rad) / dt)
    turning = (w > 0.3) & (p.t_s[1:] > 2.0)
    assert turning.sum() > 100
    assert np.median(v[turning]) > 0.4
