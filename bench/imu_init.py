"""Start-up levelling: how level the SLAM world is when the A1 stands while its IMU
initialises (the default, `mission.startup_s`) against trotting in place from 0.5 s (the
controller's own default), the peer, in the same run.

Per seed and start-up: the IMU's accel std and |mean| over the LIO's initialisation window,
whether the LIO warned "initialisation while moving", and the tilt at the first fused pose:
the angle between the estimated and the true gravity direction in the base frame (the
simulator's truth, for evaluation only).

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.imu_init [--seeds 1,3]
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.mission import Mission, loop


class _Warnings(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def measure(seed: int, stand_while_initialising: bool) -> dict:
    original = loop.make_locomotion
    if not stand_while_initialising:  # the peer: the controller's 0.5 s stand, then trotting in place
        loop.make_locomotion = lambda cfg, startup_settle_s=None: original(cfg)
    handler = _Warnings()
    logging.getLogger("msotq.slam.lio").addHandler(handler)
    m = Mission(load_config(), seed=seed, duration_s=3.0)
    try:
        loop.make_locomotion = original
        lio = m.slam.lio.odometry
        while m.pose is None:
            m.step()
        # The LIO's initialisation window (its buffer, read here for the figure only).
        acc = np.vstack([b.accel_mps2 for b in lio._init_buffer])
        up = np.array([0.0, 0.0, 1.0])
        up_est = m.pose.T_world_base[:3, :3].T @ up
        up_true = m.sim.ground_truth().T_world_base[:3, :3].T @ up
        tilt_deg = float(np.degrees(np.arccos(np.clip(up_est @ up_true, -1.0, 1.0))))
        return {"seed": seed, "start": "stand until startup_s" if stand_while_initialising else "trot from 0.5 s",
                "imu_samples": int(len(acc)), "accel_std_mps2": float(np.linalg.norm(acc.std(axis=0))),
                "accel_mean_norm_mps2": float(np.linalg.norm(acc.mean(axis=0))),
                "warned_moving": any("initialisation while moving" in s for s in handler.messages),
                "first_pose_s": float(m.sim.t_s), "tilt_deg": tilt_deg}
    finally:
        loop.make_locomotion = original
        logging.getLogger("msotq.slam.lio").removeHandler(handler)
        m.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,3")
    args = ap.parse_args()
    rows = [measure(int(s), stand) for s in args.seeds.split(",") for stand in (True, False)]
    print(markdown_table(["seed", "start", "IMU samples", "accel std [m/s²]", "|accel mean| [m/s²]",
                          "warned 'while moving'", "first fused pose [s]", "tilt [°]"],
                         [[r["seed"], r["start"], r["imu_samples"], r["accel_std_mps2"], r["accel_mean_norm_mps2"],
                           r["warned_moving"], r["first_pose_s"], r["tilt_deg"]] for r in rows]))
    print(f"saved {save_results('imu_init', rows)}")


if __name__ == "__main__":
    main()
