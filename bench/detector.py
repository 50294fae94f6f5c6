"""Detector speed: the shipped YOLOv4-tiny ONNX through onnxruntime and through OpenCV dnn.

    .venv/bin/python -m bench.detector [--n 200] [--model M.onnx]

Times `Detector.detect` (letterbox + network + decode + NMS) on a rendered 320x240 frame, with
onnxruntime at 1 and 2 threads, and the network alone through OpenCV's dnn module reading the
same ONNX file. The machine's load average is saved with the numbers: on a shared machine it
explains much of the spread.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.perception.detector import Detector, letterbox, shipped_model_path
from msotq.types import Image


def rendered_frame() -> np.ndarray:
    from msotq.config.sim import RgbdConfig, WorldConfig
    from msotq.perception.dataset import SceneRenderer

    with tempfile.TemporaryDirectory() as tex:
        scene = SceneRenderer(WorldConfig(texture_px=128), RgbdConfig(), 515151, Path(tex), "boxes")
        try:
            return scene.render(False, distance_range_m=(3.0, 6.0)).rgb
        finally:
            scene.close()


def time_it(fn, n: int, warmup: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Wall and process-CPU milliseconds per call (CPU summed over the library's threads)."""
    for _ in range(warmup):
        fn()
    t = np.empty(n)
    c = np.empty(n)
    for k in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        t[k], c[k] = time.perf_counter() - t0, time.process_time() - c0
    return t * 1e3, c * 1e3


def summary(t: np.ndarray, c: np.ndarray) -> dict:
    return {"median_ms": float(np.median(t)), "mean_ms": float(t.mean()), "p95_ms": float(np.percentile(t, 95)),
            "fps_median": float(1e3 / np.median(t)), "cpu_ms_median": float(np.median(c)),
            "fps_cpu_bound": float(1e3 / np.median(c))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped one)")
    args = ap.parse_args()
    rgb = rendered_frame()
    model = args.model or shipped_model_path()
    cfg = load_config(None, overrides={"perception": {"detector": {"model_path": str(model)}}})
    rows, results = [], {}
    load_before = os.getloadavg()
    for threads in (1, 2):
        c = cfg.model_copy(update={"perception": cfg.perception.model_copy(update={
            "detector": cfg.perception.detector.model_copy(update={"num_threads": threads})})})
        det = Detector.from_config(c.perception.detector)
        img = Image(0.0, rgb)
        key = f"onnxruntime_{threads}t"
        results[key] = {**summary(*time_it(lambda: det.detect(img), args.n)), "detections": len(det.detect(img))}
        rows.append([f"onnxruntime, {threads} thread(s), detect()", *_cols(results[key])])
    net = cv2.dnn.readNetFromONNX(str(model))
    cv2.setNumThreads(2)
    lb, _, _ = letterbox(rgb, det.input_hw)
    blob = np.ascontiguousarray(lb.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0

    def cv_forward() -> None:
        net.setInput(blob)
        net.forward()

    results["opencv_dnn_2t_forward"] = summary(*time_it(cv_forward, args.n))
    rows.append(["OpenCV dnn (same ONNX), 2 threads, forward only", *_cols(results["opencv_dnn_2t_forward"])])
    ratio = results["opencv_dnn_2t_forward"]["median_ms"] / results["onnxruntime_2t"]["median_ms"]
    results["opencv_over_onnxruntime_2t"] = ratio
    # The configured default is one thread; its ratio is the one a user of the default sees.
    ratio_1t = results["opencv_dnn_2t_forward"]["median_ms"] / results["onnxruntime_1t"]["median_ms"]
    results["opencv_over_onnxruntime_1t"] = ratio_1t
    results["onnxruntime_2t_over_1t_cpu_ms"] = (results["onnxruntime_2t"]["cpu_ms_median"]
                                                / results["onnxruntime_1t"]["cpu_ms_median"])
    results["input_hw"] = list(det.input_hw)
    results["model"] = str(model)
    results["load_average_before_after"] = [list(load_before), list(os.getloadavg())]
    results["opencv"] = cv2.__version__
    import onnxruntime

    results["onnxruntime"] = onnxruntime.__version__
    print(markdown_table(["backend", "wall median ms", "wall p95 ms", "FPS (wall median)", "CPU ms / frame",
                          "1000 / CPU ms"], rows))
    print(f"\ninput {det.input_hw[1]}x{det.input_hw[0]}; OpenCV dnn / onnxruntime time ratio {ratio_1t:.2f} "
          f"(1 thread), {ratio:.2f} (2 threads); onnxruntime CPU per frame 2 threads / 1 thread "
          f"{results['onnxruntime_2t_over_1t_cpu_ms']:.2f}; load average before {load_before[0]:.1f}, "
          f"after {os.getloadavg()[0]:.1f}")
    print(save_results("detector", results))


def _cols(r: dict) -> list:
    return [round(r["median_ms"], 2), round(r["p95_ms"], 2), round(r["fps_median"], 1), round(r["cpu_ms_median"], 2),
            round(r["fps_cpu_bound"], 1)]


if __name__ == "__main__":
    main()
