"""Training smoke tests: the loss goes down over two steps; a 2-iteration run exports a model
that the Detector loads; the CLI turns bad arguments into exit code 2.

torch comes from the `train` extra; without it these tests are skipped.
"""

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from msotq.cli import main  # noqa: E402
from msotq.config.sim import RgbdConfig, WorldConfig  # noqa: E402
from msotq.errors import DataError  # noqa: E402
from msotq.perception.dataset import write_dataset  # noqa: E402
from msotq.perception.detector import Detector  # noqa: E402
from msotq.perception.yolo.data import TrainSamples, collate, read_split  # noqa: E402
from msotq.perception.yolo.loss import YoloLoss, bbox_ciou  # noqa: E402
from msotq.perception.yolo.model import YoloV4Tiny  # noqa: E402
from msotq.perception.yolo.train import TrainOptions, train  # noqa: E402
from msotq.types import Image  # noqa: E402

ANCHORS = [(9, 10), (20, 9), (33, 15), (56, 27), (87, 44), (138, 81)]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("det_data")
    # 16 frames from two worlds of the cheap box arena; the second world is the val split.
    write_dataset(WorldConfig(texture_px=64, n_blocks=4), RgbdConfig(), 16, 777000, out, frames_per_world=8,
                  val_every=2, negative_fraction=0.0, source="boxes")
    return out


def test_two_steps_on_a_fixed_batch_lower_the_loss(tiny_dataset):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    images, boxes = read_split(tiny_dataset, "train")
    samples = TrainSamples(images, boxes, (128, 160), augment=False)  # half size: the net is fully convolutional
    imgs, targets = collate([samples.get(i, np.random.default_rng(0)) for i in range(2)])
    assert len(targets) >= 1
    model = YoloV4Tiny(ANCHORS, width=0.25)
    model.train()
    loss_fn = YoloLoss(model.anchors)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(3):  # two updates, and the loss after them
        loss, _ = loss_fn(model.raw(imgs), targets)
        losses.append(float(loss.detach()))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses[2] < losses[0]


def test_ciou_is_iou_for_concentric_boxes_of_one_shape_and_penalises_offsets():
    a = torch.tensor([[10.0, 10.0, 4.0, 2.0]])
    b = torch.tensor([[10.0, 10.0, 8.0, 4.0]])
    assert float(bbox_ciou(a, b)) == pytest.approx(0.25, abs=1e-5)  # same aspect: v = 0, rho = 0
    shifted = torch.tensor([[12.0, 10.0, 8.0, 4.0]])
    assert float(bbox_ciou(shifted, b)) < float(bbox_ciou(b, b)) == pytest.approx(1.0, abs=1e-5)


def test_two_iteration_run_exports_a_loadable_onnx(tiny_dataset, tmp_path):
    out = tmp_path / "smoke.onnx"
    summary = train(tiny_dataset, out, TrainOptions(epochs=1, batch=2, width=0.25, max_iters=2), log=lambda s: None)
    assert summary["iters"] == 2 and out.is_file()
    det = Detector.from_onnx(out, score_threshold=0.0)
    assert det.input_hw == (256, 320)
    dets = det.detect(Image(0.0, np.zeros((240, 320, 3), np.uint8)))
    assert isinstance(dets, list)


def test_fine_tune_starts_from_the_checkpoint_with_its_anchors_and_width(tiny_dataset, tmp_path):
    first = train(tiny_dataset, tmp_path / "a.onnx", TrainOptions(epochs=1, batch=2, width=0.25, max_iters=2),
                  log=lambda s: None)
    ckpt = tmp_path / "a_train" / "last.pt"
    # A different --width is overridden: the checkpoint's weights only fit their own width.
    second = train(tiny_dataset, tmp_path / "b.onnx", TrainOptions(epochs=1, batch=2, width=0.5, max_iters=1,
                                                                   init_checkpoint=str(ckpt)), log=lambda s: None)
    assert second["width"] == 0.25
    assert np.allclose(second["anchors_px"], first["anchors_px"])
    saved = torch.load(tmp_path / "b_train" / "last.pt", map_location="cpu")
    assert saved["options"]["width"] == 0.25
    # `msotq detector export` writes the checkpoint's EMA as the same ONNX that train writes.
    assert main(["detector", "export", str(ckpt), "--out", str(tmp_path / "e.onnx")]) == 0
    assert Detector.from_onnx(tmp_path / "e.onnx").input_hw == (256, 320)
    with pytest.raises(DataError, match="bad.pt"):
        bad = tmp_path / "bad.pt"
        bad.write_bytes(b"not a checkpoint")
        train(tiny_dataset, tmp_path / "c.onnx", TrainOptions(max_iters=1, init_checkpoint=str(bad)), log=lambda s: None)


def test_cli_bad_arguments_exit_2(tmp_path):
    assert main(["detector", "train", str(tmp_path / "nope"), "--out", str(tmp_path / "m.onnx")]) == 2
    assert main(["detector", "eval", str(tmp_path / "nope")]) == 2
    assert main(["detector", "dataset", "--n", "0", "--out", str(tmp_path / "d")]) == 2
