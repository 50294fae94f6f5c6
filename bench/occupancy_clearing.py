"""How fast the occupancy map forgets a person who walked by, and whether a static wall survives.

A person-sized column (0.4 x 0.4 x 1.7 m) stands, then walks across in front of a 10 Hz LiDAR whose
scans enter the map at `mission.occupancy_rate_hz`; a wall is watched for 20 s from a path along it.
Run: `.venv/bin/python -m bench.occupancy_clearing` (docs/decisions/planning-occupancy-clearing.md).
"""

from __future__ import annotations

import argparse

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.config.planning import OccupancyConfig
from msotq.planning.synthetic import LIDAR_RATE_HZ, person_clearing_s, wall_erosion


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clamps", type=float, nargs="+", default=[0.971, 0.95, 0.9])
    args = ap.parse_args()
    insert_hz = load_config().mission.occupancy_rate_hz
    rows, results = [], []
    for clamp in args.clamps:
        cfg = OccupancyConfig(clamping_thres_max=clamp)
        r = {"clamping_thres_max": clamp}
        for name, hold_s, moving in (("walk", 0.0, False), ("stand3s", 3.0, False), ("stand3s_moving", 3.0, True)):
            r[f"{name}_band_clear_s"], r[f"{name}_to_0.8m_clear_s"] = person_clearing_s(cfg, insert_hz, hold_s, moving)
        for d in (0.6, 1.0):
            e = wall_erosion(cfg, insert_hz, d)
            r[f"wall_{d}m_lost_cells"], r[f"wall_{d}m_cells"] = e["lost_cells"], e["wall_cells"]
            r[f"wall_{d}m_blocked"] = f"{e['columns_blocked']}/{e['columns']}"
        results.append(r)
        rows.append([clamp, r["walk_band_clear_s"], r["stand3s_band_clear_s"], r["stand3s_moving_band_clear_s"],
                     r["stand3s_moving_to_0.8m_clear_s"],
                     f"{r['wall_0.6m_lost_cells']}/{r['wall_0.6m_cells']}", r["wall_0.6m_blocked"],
                     f"{r['wall_1.0m_lost_cells']}/{r['wall_1.0m_cells']}", r["wall_1.0m_blocked"]])
    print(f"map insertion {insert_hz:g} Hz, LiDAR {LIDAR_RATE_HZ:g} Hz")
    print(markdown_table(["clamping_thres_max", "walk: band clear s", "stood 3 s: band clear s",
                          "stood 3 s, A1 moving: band clear s", "same, cells to 0.8 m: clear s",
                          "wall 0.6 m: cells lost", "0.6 m: columns blocked", "wall 1.0 m: cells lost",
                          "1.0 m: columns blocked"], rows))
    print(save_results("occupancy_clearing", results))


if __name__ == "__main__":
    main()
