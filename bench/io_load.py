"""Loader cost per message: what reading the data adds to each odometry step.

    .venv/bin/python -m bench.io_load [--sim DIR] [--frames 20]

- Sim recording (`--sim`, a `msotq sim record` folder): per LiDAR scan, our `lidar_scans()`
  (reading, rosbags deserialisation, PointCloud2 decoding, NaN drop, per-point time) against the
  peer, rosbags' own `AnyReader` reading and deserialising the same messages.
- EuRoC (752x480, MH_01's calibration, generated PNGs): per stereo pair, our `stereo_frames()`
  (two PNG reads + undistort/rectify remaps) against the peer, the two `cv2.imread` alone.

Times are medians of this thread's CPU time (`thread_time`, unaffected by waiting for a core
on a shared machine) and of wall time. OpenCV runs on one thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import markdown_table, save_results  # noqa: E402
from msotq.io import open_dataset  # noqa: E402

EUROC_CAMS = {
    "cam0": ([0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975, 0.999557249008,
              0.0149672133247, 0.025715529948, -0.064676986768, -0.0257744366974, 0.00375618835797,
              0.999660727178, 0.00981073058949, 0.0, 0.0, 0.0, 1.0],
             [458.654, 457.296, 367.215, 248.375], [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
    "cam1": ([0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556, 0.999598781151,
              0.0130119051815, 0.0251588363115, 0.0453689425024, -0.0253898008918, 0.0179005838253,
              0.999517347078, 0.00786212447038, 0.0, 0.0, 0.0, 1.0],
             [457.587, 456.134, 379.999, 255.238], [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]),
}


def _timed(it):
    """Yield (item, cpu_ms, wall_ms) for each item an iterator produces."""
    while True:
        c0, w0 = time.thread_time(), time.perf_counter()
        try:
            item = next(it)
        except StopIteration:
            return
        yield item, (time.thread_time() - c0) * 1e3, (time.perf_counter() - w0) * 1e3


def _median(xs: list[float]) -> float:
    return float(np.median(xs)) if xs else float("nan")


def bench_bag(path: Path) -> dict:
    from rosbags.highlevel import AnyReader

    ds = open_dataset(path)
    ours = [(c, w) for _s, c, w in _timed(iter(ds.lidar_scans()))]
    n_points = [len(s) for s in ds.lidar_scans()]
    peer = []
    bag = path / "bag" if (path / "bag").is_dir() else path
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == ds.lidar_topic]  # type: ignore[attr-defined]
        it = reader.messages(connections=conns)
        while True:
            c0, w0 = time.thread_time(), time.perf_counter()
            try:
                conn, _t, raw = next(it)
            except StopIteration:
                break
            reader.deserialize(raw, conn.msgtype)
            peer.append(((time.thread_time() - c0) * 1e3, (time.perf_counter() - w0) * 1e3))
    ev = [(c, w) for _e, c, w in _timed(iter(ds.events()))]
    return {
        "scans": len(ours), "points_per_scan": _median([float(n) for n in n_points]),
        "ours_scan_cpu_ms": _median([c for c, _ in ours]), "ours_scan_wall_ms": _median([w for _, w in ours]),
        "peer_deser_cpu_ms": _median([c for c, _ in peer]), "peer_deser_wall_ms": _median([w for _, w in peer]),
        "events": len(ev), "event_cpu_ms_mean": float(np.mean([c for c, _ in ev])) if ev else float("nan"),
    }


def make_euroc(root: Path, frames: int) -> Path:
    mav = root / "mav0"
    rng = np.random.default_rng(0)
    for cam, (T_BS, intr, dist) in EUROC_CAMS.items():
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text(
            f"sensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: {T_BS}\nrate_hz: 20\n"
            f"resolution: [752, 480]\ncamera_model: pinhole\nintrinsics: {intr}\n"
            f"distortion_model: radial-tangential\ndistortion_coefficients: {dist}\n")
        lines = ["#timestamp [ns],filename"]
        for k in range(frames):
            ns = 1403636579763555584 + k * 50_000_000
            img = cv2.GaussianBlur(rng.integers(0, 256, (480, 752), dtype=np.uint8), (5, 5), 0)
            cv2.imwrite(str(mav / cam / "data" / f"{ns}.png"), img)
            lines.append(f"{ns},{ns}.png")
        (mav / cam / "data.csv").write_text("\n".join(lines) + "\n")
    return mav


def bench_euroc(frames: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        mav = make_euroc(Path(tmp), frames)
        ds = open_dataset(mav)
        ours = [(c, w) for _p, c, w in _timed(iter(ds.stereo_frames()))]
        peer = []
        for _t, f0, f1 in ds._pairs:  # the same files, read without rectification
            c0, w0 = time.thread_time(), time.perf_counter()
            cv2.imread(str(f0), cv2.IMREAD_GRAYSCALE)
            cv2.imread(str(f1), cv2.IMREAD_GRAYSCALE)
            peer.append(((time.thread_time() - c0) * 1e3, (time.perf_counter() - w0) * 1e3))
    return {"frames": len(ours), "ours_pair_cpu_ms": _median([c for c, _ in ours]),
            "ours_pair_wall_ms": _median([w for _, w in ours]),
            "peer_imread_cpu_ms": _median([c for c, _ in peer]), "peer_imread_wall_ms": _median([w for _, w in peer])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=Path, action="append", default=[], help="sim recording folder(s)")
    ap.add_argument("--frames", type=int, default=20, help="EuRoC stereo pairs to generate")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rows, results = [], {"euroc": bench_euroc(args.frames), "sim": {}}
    e = results["euroc"]
    rows.append(["EuRoC 752x480 stereo pair", e["frames"], e["ours_pair_cpu_ms"], e["ours_pair_wall_ms"],
                 e["peer_imread_cpu_ms"], e["ours_pair_cpu_ms"] / e["peer_imread_cpu_ms"]])
    for path in args.sim:
        b = bench_bag(path)
        results["sim"][str(path)] = b
        rows.append([f"sim scan ({b['points_per_scan']:.0f} pts)", b["scans"], b["ours_scan_cpu_ms"],
                     b["ours_scan_wall_ms"], b["peer_deser_cpu_ms"], b["ours_scan_cpu_ms"] / b["peer_deser_cpu_ms"]])
    print(markdown_table(["message", "n", "ours CPU ms", "ours wall ms", "peer CPU ms", "ours / peer"], rows))
    print("\npeer: EuRoC = two cv2.imread without rectification; sim = rosbags AnyReader read + deserialize")
    print(f"saved {save_results('io_load', results)}")


if __name__ == "__main__":
    main()
