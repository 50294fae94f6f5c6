"""APE against evo's own pipeline on the same files, and trajectory invariants."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msotq.errors import InputError
from msotq.eval.ape import ape, umeyama_se3
from msotq.types import Trajectory
from msotq.io.tum import read_tum, write_tum


def _random_walk(n: int, seed: int, dt_s: float = 0.1, t0_s: float = 100.0) -> Trajectory:
    rng = np.random.default_rng(seed)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, 3] = np.cumsum(rng.normal(0.0, 0.2, (n, 3)), axis=0)
    P[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0)).as_matrix()
    return Trajectory(t0_s + dt_s * np.arange(n), P)


def _noisy_copy(gt: Trajectory, seed: int, stamp_jitter_s: float) -> Trajectory:
    """The ground truth moved rigidly, with position noise, stamps jittered and some poses dropped."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.1, -0.3, 1.2]).as_matrix()
    T[:3, 3] = [5.0, -2.0, 0.5]
    P = T @ gt.poses
    P[:, :3, 3] += rng.normal(0.0, 0.05, (len(gt), 3))
    keep = rng.random(len(gt)) > 0.1
    t = gt.stamps_s + rng.uniform(-stamp_jitter_s, stamp_jitter_s, len(gt))
    return Trajectory(t[keep], P[keep])


def _evo_ape(gt_path, est_path, align: bool, max_diff_s: float = 0.01):
    """What `evo_ape tum gt est [-a]` computes, through evo's own library calls."""
    from evo.core import metrics, sync
    from evo.main_ape import ape as evo_ape
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(gt_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff_s)
    res = evo_ape(ref, est, metrics.PoseRelation.translation_part, align=align, correct_scale=False)
    return res.stats, len(res.np_arrays["error_array"])


@pytest.mark.parametrize("align", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ape_equals_evo_on_the_same_files(tmp_path, align, seed):
    gt = _random_walk(300, seed)
    est = _noisy_copy(gt, seed + 10, stamp_jitter_s=0.012)  # some stamps fall outside 0.01 s
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    ours = ape(read_tum(tmp_path / "gt.tum"), read_tum(tmp_path / "est.tum"), align=align)
    stats, n = _evo_ape(tmp_path / "gt.tum", tmp_path / "est.tum", align)
    assert ours.n == n and n > 100
    for key in ("mean", "median", "min", "rmse", "max", "std"):
        assert getattr(ours, key) == pytest.approx(stats[key], abs=1e-6), key


def test_alignment_recovers_a_rigid_motion_exactly():
    gt = _random_walk(50, 3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, 0.2, -2.0]).as_matrix()
    T[:3, 3] = [1.0, 2.0, 3.0]
    moved = gt.transformed(T_left=T)
    np.testing.assert_allclose(umeyama_se3(moved.positions, gt.positions) @ T, np.eye(4), atol=1e-9)
    res = ape(gt, moved, align=True)
    assert res.rmse < 1e-9 and res.n == 50
    assert ape(gt, moved, align=False).rmse > 1.0


def test_ape_bad_input():
    gt = _random_walk(20, 4)
    later = Trajectory(gt.stamps_s + 50.0, gt.poses)
    with pytest.raises(InputError, match="no stamps match"):
        ape(gt, later)
    with pytest.raises(InputError, match="at least 3"):
        ape(gt, Trajectory(gt.stamps_s[:2], gt.poses[:2]))
    with pytest.raises(InputError, match="need poses"):
        ape(gt, Trajectory.empty())


def test_trajectory_checks_shapes_and_measures_paths():
    with pytest.raises(ValueError, match="poses"):
        Trajectory(np.zeros(3), np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match="finite"):
        Trajectory(np.array([0.0, np.nan]), np.tile(np.eye(4), (2, 1, 1)))
    P = np.tile(np.eye(4), (3, 1, 1))
    P[1, :3, 3] = [3.0, 4.0, 0.0]
    P[2, :3, 3] = [3.0, 4.0, 2.0]
    tr = Trajectory(np.arange(3.0), P)
    assert len(tr) == 3 and tr.path_length_m() == pytest.approx(7.0)
    assert not tr.poses.flags.writeable


def test_lever_arm_and_clock_offset_of_a_position_tracker():
    """A prism 14 cm off the base, on a clock 0.145 s late: both undone, the error vanishes."""
    from msotq.eval.ape import ape_clock_offset, ape_in_gt_frame
    from msotq.geometry.se3 import exp_so3

    t = np.arange(0.0, 10.0, 0.05)
    poses = np.tile(np.eye(4), (t.shape[0], 1, 1))
    for k, tk in enumerate(t):
        poses[k, :3, :3] = exp_so3(np.array([0.3 * np.sin(tk), 0.2 * np.cos(0.7 * tk), 0.8 * np.sin(0.5 * tk)]))
        poses[k, :3, 3] = [np.sin(0.9 * tk), np.cos(0.6 * tk), 0.1 * tk]
    T_base_prism = np.eye(4)
    T_base_prism[:3, 3] = [0.0749, -0.0185, -0.1202]
    est = Trajectory(t, poses)
    gt_poses = np.tile(np.eye(4), (t.shape[0], 1, 1))
    gt_poses[:, :3, 3] = (poses @ T_base_prism)[:, :3, 3]
    assert ape_in_gt_frame(Trajectory(t, gt_poses), est, T_base_prism).rmse < 1e-9
    assert ape_in_gt_frame(Trajectory(t, gt_poses), est).rmse > 0.02  # the lever arm, ignored
    late = Trajectory(t + 0.145, gt_poses)
    off = ape_clock_offset(late, est, T_base_prism)
    # 1e-4 s grid; linear interpolation of a 20 Hz track of a ~1 m/s path: well under a millimetre
    assert off.offset_s == pytest.approx(0.145, abs=2e-4) and off.result.rmse < 1e-3
