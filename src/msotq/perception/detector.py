"""The target detector: YOLOv4-tiny served by onnxruntime, or a darknet model through OpenCV dnn.

`Detector.detect(image)` letterboxes the RGB frame, runs the network, maps boxes back to image
pixels and applies NMS. The shipped ONNX model decodes in-graph: one output (1, N, 5) = cx cy w h
(input pixels) and score; docs/detector.md says how it was trained.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from msotq.config.perception import DetectorConfig
from msotq.errors import InputError
from msotq.types import Detection, Image

SHIPPED_MODEL = "yolov4_tiny_husky.onnx"
PAD_VALUE = 114
PRE_NMS_TOP_K = 300  # bounds the NMS cost at low thresholds (AP evaluation runs at 0.001)


def shipped_model_path() -> Path:
    return Path(str(resources.files("msotq.perception") / "models" / SHIPPED_MODEL))


def input_hw_for(imgsz: int, image_wh: tuple[int, int] = (320, 240)) -> tuple[int, int]:
    """Network input (H, W): the long image side at `imgsz`, the other rounded up to a multiple of 32."""
    w, h = image_wh
    r = imgsz / max(w, h)
    return int(np.ceil(h * r / 32) * 32), int(np.ceil(w * r / 32) * 32)


def letterbox(img: np.ndarray, out_hw: tuple[int, int]) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping the aspect ratio and pad to `out_hw`; returns (image, ratio, (pad_x, pad_y))."""
    h, w = img.shape[:2]
    r = min(out_hw[0] / h, out_hw[1] / w)
    nw, nh = int(round(w * r)), int(round(h * r))
    if (nw, nh) != (w, h):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
    px, py = (out_hw[1] - nw) / 2, (out_hw[0] - nh) / 2
    top, left = int(round(py - 0.1)), int(round(px - 0.1))
    out = cv2.copyMakeBorder(img, top, out_hw[0] - nh - top, left, out_hw[1] - nw - left,
                             cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3)
    return out, r, (float(left), float(top))


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression, best score first."""
    order = np.argsort(-scores)
    keep = []
    areas = (boxes_xyxy[:, 2] - boxes_xyxy[:, 0]) * (boxes_xyxy[:, 3] - boxes_xyxy[:, 1])
    while len(order):
        i = order[0]
        keep.append(i)
        rest = order[1:]
        lt = np.maximum(boxes_xyxy[i, :2], boxes_xyxy[rest, :2])
        rb = np.minimum(boxes_xyxy[i, 2:], boxes_xyxy[rest, 2:])
        inter = np.clip(rb - lt, 0, None).prod(1)
        iou = inter / np.maximum(areas[i] + areas[rest] - inter, 1e-12)
        order = rest[iou <= iou_threshold]
    return np.array(keep, dtype=np.int64)


def darknet_param_count(cfg_path: Path) -> int:
    """Float32 parameters a darknet .cfg expects in its .weights (convolutional layers only)."""
    sections: list[tuple[str, dict[str, str]]] = []
    for raw in cfg_path.read_text().splitlines():
        line = raw.split("#")[0].strip()
        if not line:
            continue
        if line.startswith("["):
            sections.append((line.strip("[]").lower(), {}))
        elif "=" in line and sections:
            k, v = line.split("=", 1)
            sections[-1][1][k.strip()] = v.strip()
    if not sections or sections[0][0] not in ("net", "network"):
        raise InputError(f"{cfg_path}: expected a darknet cfg starting with [net]")
    channels = int(sections[0][1].get("channels", 3))
    outs: list[int] = []
    total = 0
    for kind, opts in sections[1:]:
        prev = outs[-1] if outs else channels
        if kind == "convolutional":
            n, k, groups = int(opts["filters"]), int(opts.get("size", 1)), int(opts.get("groups", 1))
            bn = int(opts.get("batch_normalize", 0))
            total += n * (4 if bn else 1) + n * (prev // groups) * k * k
            outs.append(n)
        elif kind == "route":
            layers = [int(v) for v in opts["layers"].split(",")]
            c = sum(outs[li if li >= 0 else len(outs) + li] for li in layers)
            outs.append(c // int(opts.get("groups", 1)))
        else:  # maxpool, upsample, shortcut, yolo, dropout keep the channel count
            outs.append(prev)
    return total


@dataclass(frozen=True)
class _Backend:
    kind: str  # "onnx" | "darknet"
    handle: Any
    source: str  # the file(s), for messages


class Detector:
    """One narrow method, `detect`. Build with `from_config`, `from_onnx` or `from_darknet`."""

    def __init__(self, backend: _Backend, input_hw: tuple[int, int], score_threshold: float = 0.25,
                 nms_iou: float = 0.45, max_detections: int = 20) -> None:
        self._backend = backend
        self.input_hw = input_hw
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou
        self.max_detections = max_detections

    @property
    def source(self) -> str:
        return self._backend.source

    @staticmethod
    def from_config(d: DetectorConfig) -> "Detector":
        kw = dict(score_threshold=d.score_threshold, nms_iou=d.nms_iou, max_detections=d.max_detections)
        if d.darknet_cfg is not None or d.darknet_weights is not None:
            if d.darknet_cfg is None or d.darknet_weights is None:
                raise InputError("perception.detector: field 'darknet_cfg'/'darknet_weights': expected both")
            return Detector.from_darknet(Path(d.darknet_cfg), Path(d.darknet_weights), d.imgsz, **kw)
        path = Path(d.model_path) if d.model_path is not None else shipped_model_path()
        return Detector.from_onnx(path, num_threads=d.num_threads, **kw)

    @staticmethod
    def from_onnx(path: Path, num_threads: int = 1, **kw: Any) -> "Detector":
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: ONNX model not found")
        so = ort.SessionOptions()
        so.intra_op_num_threads = num_threads
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        try:
            sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for a bad file
            raise InputError(f"{path}: not a loadable ONNX model ({type(e).__name__}: {str(e)[:200]})") from e
        inputs, outputs = sess.get_inputs(), sess.get_outputs()
        shape = inputs[0].shape if len(inputs) == 1 else None
        if shape is None or len(shape) != 4 or not all(isinstance(s, int) for s in shape[2:]) or shape[1] != 3:
            raise InputError(f"{path}: expected one input of shape (1, 3, H, W), got "
                             f"{[i.shape for i in inputs]}")
        if len(outputs) != 1 or outputs[0].shape[-1] != 5:
            raise InputError(f"{path}: expected one output (1, N, 5) = cx cy w h score, got "
                             f"{[o.shape for o in outputs]}")
        return Detector(_Backend("onnx", sess, str(path)), (int(shape[2]), int(shape[3])), **kw)

    @staticmethod
    def from_darknet(cfg_path: Path, weights_path: Path, imgsz: int = 416, **kw: Any) -> "Detector":
        """A user's darknet model (e.g. yolov4-tiny.cfg + .weights) through OpenCV's dnn module."""
        cfg_path, weights_path = Path(cfg_path), Path(weights_path)
        for p in (cfg_path, weights_path):
            if not p.is_file():
                raise InputError(f"{p}: file not found")
        source = f"{cfg_path} + {weights_path}"
        try:
            expected = darknet_param_count(cfg_path)
        except (KeyError, ValueError, IndexError) as e:
            raise InputError(f"{cfg_path}: cannot parse darknet cfg ({e})") from e
        header = weights_path.read_bytes()[:12]
        if len(header) < 12:
            raise InputError(f"{weights_path}: too short for a darknet .weights header")
        major, minor = int.from_bytes(header[0:4], "little"), int.from_bytes(header[4:8], "little")
        header_bytes = 20 if major * 10 + minor >= 2 else 16
        got = (weights_path.stat().st_size - header_bytes) // 4
        if got != expected:
            raise InputError(f"{weights_path}: holds {got} weights but {cfg_path} needs {expected}; "
                             "cfg and weights do not match")
        try:
            net = cv2.dnn.readNetFromDarknet(str(cfg_path), str(weights_path))
        except cv2.error as e:
            raise InputError(f"{source}: OpenCV cannot load this darknet model ({str(e).strip()[:200]})") from e
        net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
        net.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)
        params = _darknet_net_size(cfg_path)
        input_hw = params if params is not None else (imgsz, imgsz)
        return Detector(_Backend("darknet", net, source), input_hw, **kw)

    def detect(self, image: Image) -> list[Detection]:
        if not isinstance(image, Image):
            raise InputError(f"{self.source}: detect() expects msotq.types.Image, got {type(image).__name__}")
        px = image.pixels
        if px.ndim != 3 or px.shape[2] != 3 or px.dtype != np.uint8:
            raise InputError(f"{self.source}: expected an RGB image (H, W, 3) uint8, got {px.dtype} {px.shape}")
        img, ratio, (pad_x, pad_y) = letterbox(px, self.input_hw)
        boxes_cxcywh, scores = self._forward(img)
        keep = np.nonzero(scores >= self.score_threshold)[0]
        keep = keep[np.argsort(-scores[keep])[:PRE_NMS_TOP_K]]
        boxes_cxcywh, scores = boxes_cxcywh[keep], scores[keep]
        if not len(scores):
            return []
        xyxy = np.c_[boxes_cxcywh[:, :2] - boxes_cxcywh[:, 2:] / 2, boxes_cxcywh[:, :2] + boxes_cxcywh[:, 2:] / 2]
        xyxy = (xyxy - [pad_x, pad_y, pad_x, pad_y]) / ratio
        h, w = px.shape[:2]
        xyxy = np.clip(xyxy, 0, [w, h, w, h])
        idx = nms(xyxy, scores, self.nms_iou)[: self.max_detections]
        return [Detection(xyxy[i], float(scores[i]), 0) for i in idx]

    def _forward(self, img_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._backend.kind == "onnx":
            x = np.ascontiguousarray(img_rgb.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
            out = self._backend.handle.run(None, {self._backend.handle.get_inputs()[0].name: x})[0][0]
            return out[:, :4].astype(np.float64), out[:, 4].astype(np.float64)
        net = self._backend.handle
        blob = cv2.dnn.blobFromImage(img_rgb, 1 / 255.0, (self.input_hw[1], self.input_hw[0]), swapRB=False)
        net.setInput(blob)
        outs = net.forward(net.getUnconnectedOutLayersNames())
        rows = np.concatenate([o.reshape(-1, o.shape[-1]) for o in outs])
        # OpenCV's region layer: cx cy w h normalised to the input, objectness, class scores
        # (already multiplied by the objectness).
        scale = np.array([self.input_hw[1], self.input_hw[0]] * 2, dtype=np.float64)
        scores = rows[:, 5:].max(1) if rows.shape[1] > 5 else rows[:, 4]
        return rows[:, :4].astype(np.float64) * scale, scores.astype(np.float64)


def _darknet_net_size(cfg_path: Path) -> tuple[int, int] | None:
    h = w = None
    for raw in cfg_path.read_text().splitlines():
        line = raw.split("#")[0].strip()
        if line.startswith("[") and line.lower() not in ("[net]", "[network]"):
            break
        if line.startswith("height="):
            h = int(line.split("=")[1])
        elif line.startswith("width="):
            w = int(line.split("=")[1])
    return (h, w) if h and w else None
