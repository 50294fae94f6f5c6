"""The paper's Table 1 analogue: APE of fused, LIO, VIO and KISS-ICP on sim recordings.

    for s in 1 2 3; do msotq sim record --seed $s --duration 60 --config rec.yaml --out data/rec_s$s; done
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.slam_table1 --data data/rec_s1 data/rec_s2 data/rec_s3

(`rec.yaml` sets `sim.rgbd.rate_hz: 1.0`: no SLAM mode reads the RGB-D camera.) The same as
`msotq bench slam`, plus the machine facts in `bench/results/slam_table1.json`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench._common import save_results
from msotq.app.slam_table import MODES, bench_dataset, markdown, ratios
from msotq.config import load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", type=Path, required=True, help="recordings with ground truth")
    ap.add_argument("--out", type=Path, default=Path("out/bench_slam"))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--name", default="slam_table1", help="results file bench/results/<name>.json")
    args = ap.parse_args()
    cfg = load_config()
    rows = []
    for path in args.data:
        rows += bench_dataset(path, cfg, args.out, tuple(args.modes.split(",")))
    print(markdown(rows))
    print(f"saved {save_results(args.name, {'rows': [r.to_dict() for r in rows], 'ratios': ratios(rows)})}")


if __name__ == "__main__":
    main()
