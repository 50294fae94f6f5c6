"""The detector: the shipped model on rendered frames, OpenCV dnn darknet loading, bad input.

Rendered frames come from world seeds far from the training seeds (1000-1199 boxes, 2000-2012
sim worlds; see docs/detector.md). The boxes they are checked against are the exact boxes
from pybullet's segmentation mask: ground truth, used here only to score the detector.
"""

from pathlib import Path

import numpy as np
import pytest

from msotq.config import load_config
from msotq.config.sim import RgbdConfig, WorldConfig
from msotq.errors import InputError
from msotq.perception.anchors import kmeans_anchors, mean_best_iou
from msotq.perception.dataset import SceneRenderer
from msotq.perception.detector import Detector, darknet_param_count, letterbox, shipped_model_path
from msotq.perception.metrics import box_iou, evaluate
from msotq.types import Image

TINY_CFG = """[net]
width=64
height=64
channels=3

[convolutional]
batch_normalize=1
filters=8
size=3
stride=2
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[route]
layers=-1

[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear

[yolo]
mask=0,1,2
anchors=10,14, 23,27, 37,58
classes=1
num=3
"""


def write_darknet_weights(path: Path, n_params: int, seed: int = 0) -> None:
    """Darknet's binary layout: int32 major, minor, revision, int64 images seen, float32 weights."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0, 0.1, n_params).astype(np.float32)
    w[24:32] = np.abs(w[24:32]) + 0.5  # the BN running variances of the first layer
    header = np.array([0, 2, 0], np.int32).tobytes() + np.array([0], np.int64).tobytes()
    path.write_bytes(header + w.tobytes())


@pytest.fixture(scope="module")
def detector() -> Detector:
    assert shipped_model_path().is_file(), "the shipped ONNX model is missing from the package"
    return Detector.from_config(load_config().perception.detector)


@pytest.fixture(scope="module")
def sim_scene(tmp_path_factory):
    scene = SceneRenderer(WorldConfig(), RgbdConfig(), 424242, tmp_path_factory.mktemp("tex"), "sim")
    yield scene
    scene.close()


def test_shipped_model_finds_the_husky(detector, sim_scene):
    found = 0
    for _ in range(3):
        f = sim_scene.render(False, distance_range_m=(2.0, 6.0))
        dets = detector.detect(Image(0.0, f.rgb))
        if dets and box_iou(dets[0].box_xyxy, f.box_xyxy)[0, 0] >= 0.5:
            found += 1
    # Husky 2-6 m away and at least 30 px visible: the model's recall there is near 1 (see
    # docs/detector.md); 2 of 3 leaves room for a heavily occluded draw.
    assert found >= 2


def test_shipped_model_finds_nothing_in_an_empty_scene(detector, sim_scene):
    # Strict: no box at all, in any of six Husky-free frames, at the configured operating
    # threshold (0.55). Why zero is the right tolerance: that threshold was chosen on the
    # validation splits as the lowest at which no Husky-free mission-world frame gets a box, and
    # on the held-out sets the shipped model boxes 0 of 63 Husky-free mission-world frames (3 of
    # 91 in the box arenas, a different world type; docs/detector.md). The frames are seeded,
    # so the test is deterministic; the highest score in them is 0.42 (the second frame), so a
    # box here means the model or the threshold regressed.
    for k in range(6):
        f = sim_scene.render(True)
        assert f.box_xyxy is None
        dets = detector.detect(Image(0.0, f.rgb))
        assert dets == [], f"empty frame {k}: {[(d.box_xyxy.round(1).tolist(), round(d.score, 3)) for d in dets]}"


def test_bad_image_names_the_model(detector):
    with pytest.raises(InputError, match="yolov4_tiny_husky.onnx.*RGB"):
        detector.detect(Image(0.0, np.zeros((240, 320), np.uint8)))
    with pytest.raises(InputError, match="Image"):
        detector.detect(np.zeros((240, 320, 3), np.uint8))


def test_corrupt_or_missing_model_names_the_file(tmp_path):
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"not an onnx model" * 10)
    with pytest.raises(InputError, match="broken.onnx"):
        Detector.from_onnx(bad)
    with pytest.raises(InputError, match="missing.onnx"):
        Detector.from_onnx(tmp_path / "missing.onnx")


def test_darknet_model_loads_through_opencv(tmp_path):
    cfg = tmp_path / "tiny.cfg"
    cfg.write_text(TINY_CFG)
    n = darknet_param_count(cfg)
    assert n == 8 * 4 + 8 * 3 * 3 * 3 + 18 + 18 * 8  # BN conv + linear 1x1 conv
    weights = tmp_path / "tiny.weights"
    write_darknet_weights(weights, n)
    det = Detector.from_darknet(cfg, weights, score_threshold=0.0, max_detections=5)
    assert det.input_hw == (64, 64)
    out = det.detect(Image(0.0, np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)))
    assert 0 < len(out) <= 5
    for d in out:  # boxes come back in image pixels
        assert np.all(d.box_xyxy >= 0) and d.box_xyxy[2] <= 320 and d.box_xyxy[3] <= 240


def test_darknet_cfg_and_weights_that_do_not_match(tmp_path):
    cfg = tmp_path / "tiny.cfg"
    cfg.write_text(TINY_CFG)
    weights = tmp_path / "other.weights"
    write_darknet_weights(weights, darknet_param_count(cfg) - 7)
    with pytest.raises(InputError, match="other.weights.*tiny.cfg"):
        Detector.from_darknet(cfg, weights)


def test_letterbox_keeps_aspect_and_maps_back():
    img = np.zeros((240, 320, 3), np.uint8)
    img[100:140, 50:90] = 255
    out, r, (px, py) = letterbox(img, (320, 320))
    assert out.shape == (320, 320, 3) and r == 1.0 and (px, py) == (0.0, 40.0)
    ys, xs = np.nonzero(out[..., 0] == 255)
    back = (np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]) - [px, py, px, py]) / r
    assert np.allclose(back, [50, 100, 90, 140])


def test_metrics_against_hand_counts():
    gt = [np.array([[0, 0, 10, 10]]), np.array([[20, 20, 40, 40]]), np.zeros((0, 4))]
    perfect = evaluate(gt, [g.copy() for g in gt], [np.ones(len(g)) for g in gt])
    assert perfect.ap50 == pytest.approx(1.0) and perfect.ap50_95 == pytest.approx(1.0)
    # One box right, one box shifted to IoU 1/3, one false positive in the empty frame, scored
    # highest: AP50 = area under P-R with the FP first -> precision 0.5 at recall 0.5.
    dets = [np.array([[0, 0, 10, 10]]), np.array([[25, 20, 45, 40]]) + [5, 0, 5, 0], np.array([[0, 0, 5, 5]])]
    m = evaluate(gt, dets, [np.array([0.8]), np.array([0.7]), np.array([0.9])])
    assert m.recall == pytest.approx(0.5) and m.precision == pytest.approx(1 / 3)
    assert m.ap50 == pytest.approx(0.5 * 0.5, abs=0.01)


def test_kmeans_anchors_recover_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[8, 6], [16, 10], [30, 20], [60, 35], [100, 60], [160, 100]], float)
    wh = np.concatenate([c * rng.uniform(0.95, 1.05, (200, 2)) for c in centres])
    anchors = kmeans_anchors(wh, 6)
    assert np.allclose(anchors, centres, rtol=0.06)
    assert mean_best_iou(wh, anchors) > 0.9
