"""`msotq eval ape` prints and saves evo's statistics; bad files exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msotq.cli import main
from msotq.eval.ape import ape
from msotq.types import Trajectory
from msotq.io.tum import read_kitti_poses, write_kitti, write_tum


def _pair(n: int = 100) -> tuple[Trajectory, Trajectory]:
    rng = np.random.default_rng(5)
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, :3, 3] = np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0, 0, 0.7]).as_matrix()
    est = T @ gt
    est[:, :3, 3] += rng.normal(0, 0.1, (n, 3))
    t = np.arange(n) * 0.1
    return Trajectory(t, gt), Trajectory(t, est)


def test_eval_ape_tum_prints_and_saves_json(tmp_path, capsys):
    gt, est = _pair()
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    assert main(["eval", "ape", str(tmp_path / "gt.tum"), str(tmp_path / "est.tum"), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    saved = json.loads((tmp_path / "o" / "ape.json").read_text())
    expected = ape(gt, est)
    for key in ("mean", "median", "min", "rmse", "max"):
        assert key in out
        assert saved[key] == pytest.approx(getattr(expected, key), abs=1e-6)
    assert (tmp_path / "o" / "config.yaml").is_file()
    assert saved["rmse"] < 0.2  # 0.1 m noise per axis gives about 0.17 m RMSE once aligned


def test_eval_ape_kitti_and_no_align(tmp_path):
    gt, est = _pair()
    write_kitti(tmp_path / "gt.txt", gt)
    write_kitti(tmp_path / "est.txt", est)
    assert main(["eval", "ape", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt"), "--format", "kitti",
                 "--no-align", "--out", str(tmp_path / "o")]) == 0
    saved = json.loads((tmp_path / "o" / "ape.json").read_text())
    g, e = read_kitti_poses(tmp_path / "gt.txt"), read_kitti_poses(tmp_path / "est.txt")
    assert saved["rmse"] == pytest.approx(ape(g, e, align=False).rmse, abs=1e-9)
    assert saved["rmse"] > 1.0  # the 0.7 rad yaw is not removed without alignment


def test_eval_ape_bad_input_exits_2(tmp_path, capsys):
    (tmp_path / "bad.tum").write_text("1 2 3\n")
    assert main(["eval", "ape", str(tmp_path / "bad.tum"), str(tmp_path / "bad.tum")]) == 2
    assert "bad.tum" in capsys.readouterr().err
    assert main(["eval", "ape", str(tmp_path / "nothing.tum"), str(tmp_path / "bad.tum")]) == 2
