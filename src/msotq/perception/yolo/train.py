"""Training YOLOv4-tiny on a `msotq detector dataset` folder, and export to ONNX.

AdamW with linear warm-up and cosine decay, a weight EMA (validated and shipped), mosaic for all but
the last epochs, last.pt and best.pt (by validation AP50) each epoch. torch is imported only in this
package (the `train` extra).
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from msotq.errors import DataError, InputError
from msotq.perception.anchors import kmeans_anchors, mean_best_iou
from msotq.perception.detector import input_hw_for, letterbox, nms
from msotq.perception.metrics import evaluate
from msotq.perception.yolo.data import TrainSamples, image_size, collate, epoch_batches, load_rgb, read_split
from msotq.perception.yolo.loss import YoloLoss
from msotq.perception.yolo.model import YoloV4Tiny


@dataclass(frozen=True)
class TrainOptions:
    epochs: int = 6
    imgsz: int = 320
    batch: int = 16
    width: float = 0.5
    lr: float = 2e-3
    weight_decay: float = 5e-4
    warmup_iters: int = 150
    close_mosaic_epochs: int = 1  # the last epochs see whole frames, as at inference
    ema_decay: float = 0.998
    seed: int = 0
    threads: int = 1
    device: str = "cpu"
    max_iters: int | None = None  # stop early (smoke runs)
    # With a budget, the schedule runs on the fraction of the budget spent rather than on
    # iterations, so that a shared, busy CPU still ends with a fully decayed rate on time.
    time_budget_min: float | None = None
    repeat: tuple[int, ...] = ()  # per data folder: how often its training frames appear per epoch
    val_max_images: int = 240
    # Fine-tune: start from this checkpoint's EMA weights, with its anchors and width.
    init_checkpoint: str | None = None


class ModelEma:
    """Weights averaged over recent steps; the ramp lets early epochs follow the model closely."""

    def __init__(self, model: torch.nn.Module, decay: float, tau: float = 100.0) -> None:
        self.ema = copy.deepcopy(model).eval()
        self.decay, self.tau, self.updates = decay, tau, 0
        for p in self.ema.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (decay if p.ndim == 4 else no_decay).append(p)  # conv kernels only; BN and biases free
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def lr_at(it: int, progress: float, base: float, warmup: int, final_frac: float = 0.05) -> float:
    """Linear warm-up over `warmup` iterations, then cosine in `progress` (0..1) to final_frac·base."""
    if it < warmup:
        return base * (it + 1) / warmup
    return base * (final_frac + (1 - final_frac) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


@torch.no_grad()
def predict_boxes(model: torch.nn.Module, images: list[Path], input_hw: tuple[int, int],
                  score_min: float = 0.001, nms_iou: float = 0.45) -> tuple[list, list]:
    model.eval()
    dets, scores = [], []
    for p in images:
        img = load_rgb(p)
        lb, r, (px, py) = letterbox(img, input_hw)
        x = torch.from_numpy(np.ascontiguousarray(lb.transpose(2, 0, 1)))[None].float() / 255
        out = model(x)[0].numpy().astype(np.float64)
        out = out[out[:, 4] >= score_min]
        xyxy = np.c_[out[:, :2] - out[:, 2:4] / 2, out[:, :2] + out[:, 2:4] / 2]
        xyxy = (xyxy - [px, py, px, py]) / r
        keep = nms(xyxy, out[:, 4], nms_iou)[:20] if len(out) else np.zeros(0, int)
        dets.append(xyxy[keep])
        scores.append(out[keep, 4])
    return dets, scores


def export_onnx(model: YoloV4Tiny, input_hw: tuple[int, int], out: Path, meta: dict) -> Path:
    """Opset 17, fixed input (1, 3, H, W) RGB in [0, 1]; boxes decoded in the graph."""
    import onnx

    model = copy.deepcopy(model).cpu().eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(model, (torch.zeros(1, 3, *input_hw),), str(out), opset_version=17, dynamo=False,
                      input_names=["images"], output_names=["boxes"])
    m = onnx.load(str(out))
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, json.dumps(v)
    onnx.save(m, str(out))
    return out


def export_checkpoint(ckpt_path: Path, out: Path) -> dict:
    """The EMA weights of a training checkpoint (best.pt or last.pt) as the ONNX that `train` writes."""
    ckpt = _load_init(Path(ckpt_path), None)
    opts = ckpt["options"]
    input_hw = input_hw_for(int(opts["imgsz"]))
    model = YoloV4Tiny([tuple(a) for a in ckpt["anchors"]], float(opts["width"]))
    model.load_state_dict(ckpt["ema"])
    meta = {"anchors_px": ckpt["anchors"], "input_hw": list(input_hw), "width": float(opts["width"]),
            "classes": ["husky"], "decode": "in-graph: cx cy w h (input px), score",
            "val_ap50": ckpt.get("val_ap50"), "checkpoint": {"path": str(ckpt_path), "epoch": ckpt.get("epoch"),
                                                             "iter": ckpt.get("iter")}, "options": opts}
    export_onnx(model, input_hw, Path(out), meta)
    return meta


def _read_dirs(data_dirs: list[Path], split: str, required: bool, repeat: tuple[int, ...] = ()
               ) -> tuple[list[Path], list[np.ndarray]]:
    images: list[Path] = []
    boxes: list[np.ndarray] = []
    for k, d in enumerate(data_dirs):
        try:
            i, b = read_split(Path(d), split)
        except DataError:
            if required:
                raise
            continue
        times = repeat[k] if k < len(repeat) else 1
        images += i * times
        boxes += b * times
    return images, boxes


def _pick_val(data_dirs: list[Path], max_images: int) -> tuple[list[Path], list[np.ndarray]]:
    """An equal share of the validation frames from each folder, spread over its worlds, so
    that best.pt is not chosen by whichever source has the most frames."""
    per_dir = [_read_dirs([d], "val", required=False) for d in data_dirs]
    per_dir = [(i, b) for i, b in per_dir if i]
    shares, left = {}, max_images
    for n_left, k in enumerate(sorted(range(len(per_dir)), key=lambda k: len(per_dir[k][0]))):
        shares[k] = min(len(per_dir[k][0]), left // (len(per_dir) - n_left))  # a small folder's rest goes on
        left -= shares[k]
    images: list[Path] = []
    boxes: list[np.ndarray] = []
    for k, (i, b) in enumerate(per_dir):
        pick = np.linspace(0, len(i) - 1, shares[k]).astype(int)
        images += [i[j] for j in pick]
        boxes += [b[j] for j in pick]
    return images, boxes


def _load_init(path: Path, input_hw: tuple[int, int] | None) -> dict:
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu")
    except Exception as e:  # torch raises several types for a damaged file
        raise DataError(f"{path}: not a readable training checkpoint ({e})") from e
    if not isinstance(ckpt, dict) or not {"ema", "anchors", "options"} <= set(ckpt):
        raise DataError(f"{path}: expected a checkpoint from `msotq detector train` (keys ema, anchors, options)")
    ck_hw = input_hw_for(int(ckpt["options"]["imgsz"]))
    if input_hw is not None and tuple(ck_hw) != tuple(input_hw):
        raise InputError(f"--init {path}: trained at input {ck_hw}, this run asks for {input_hw}; use its --imgsz")
    return ckpt


def train(data_dirs: Path | list[Path], out_onnx: Path, opts: TrainOptions, work_dir: Path | None = None,
          log: Callable[[str], None] = print) -> dict:
    """Train on the train splits of one or more dataset folders (validate on their val splits),
    checkpoint into `work_dir` (default: next to the ONNX), export the best EMA weights."""
    torch.manual_seed(opts.seed)
    torch.set_num_threads(opts.threads)
    import cv2

    cv2.setNumThreads(1)
    if opts.device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("--device: cuda asked for but torch sees no CUDA device")
    device = torch.device(opts.device)
    rng = np.random.default_rng(opts.seed)
    data_dirs = [Path(d) for d in (data_dirs if isinstance(data_dirs, (list, tuple)) else [data_dirs])]
    work_dir = Path(work_dir) if work_dir else out_onnx.parent / (out_onnx.stem + "_train")
    work_dir.mkdir(parents=True, exist_ok=True)

    train_imgs, train_boxes = _read_dirs(data_dirs, "train", required=True, repeat=opts.repeat)
    val_imgs, val_boxes = _pick_val(data_dirs, opts.val_max_images)
    input_hw = input_hw_for(opts.imgsz)

    # Anchors on the boxes as the network sees them (letterbox ratio of each image's size).
    wh_list = []
    for img_path, b in zip(train_imgs, train_boxes):
        if len(b):
            iw, ih = image_size(img_path)
            wh_list.append((b[:, 2:] - b[:, :2]) * min(input_hw[0] / ih, input_hw[1] / iw))
    wh = np.concatenate(wh_list) if wh_list else np.zeros((0, 2))
    if len(wh) < 6:
        raise DataError(f"{data_dirs[0]}: need at least 6 labelled boxes to fit anchors, found {len(wh)}")
    init = _load_init(Path(opts.init_checkpoint), input_hw) if opts.init_checkpoint else None
    if init is None:
        anchors = kmeans_anchors(wh, 6, seed=opts.seed)
        width = opts.width
    else:  # the heads were trained on these anchors; re-fitting them would undo that
        anchors, width = np.asarray(init["anchors"], float), float(init["options"]["width"])
        opts = replace(opts, width=width)  # checkpoints and metadata record the width trained
    log(f"anchors (px): {np.round(anchors, 1).tolist()}  mean best IoU {mean_best_iou(wh, anchors):.3f}")

    model = YoloV4Tiny([tuple(a) for a in anchors.tolist()], width).to(device)
    if init is not None:
        model.load_state_dict(init["ema"])
        log(f"initialised from {opts.init_checkpoint} (width {width}, its val AP50 {init.get('val_ap50')})")
    ema = ModelEma(model, opts.ema_decay)
    loss_fn = YoloLoss(model.anchors)
    optim = torch.optim.AdamW(_param_groups(model, opts.weight_decay), lr=opts.lr, betas=(0.937, 0.999))
    samples = TrainSamples(train_imgs, train_boxes, input_hw, augment=True)
    per_epoch = max(1, len(samples) // opts.batch)
    total = per_epoch * opts.epochs if opts.max_iters is None else min(per_epoch * opts.epochs, opts.max_iters)
    history: list[dict] = []
    best_ap, it, t0 = -1.0, 0, time.time()
    budget_s = None if opts.time_budget_min is None else opts.time_budget_min * 60.0
    warmup = min(opts.warmup_iters, max(1, total // 10))

    def progress() -> float:
        p = it / total
        return max(p, (time.time() - t0) / budget_s) if budget_s else p

    done = False
    for epoch in range(opts.epochs):
        model.train()
        losses = []
        for batch_idx in epoch_batches(len(samples), opts.batch, rng):
            frac = progress()
            if it >= total or frac >= 1.0:
                done = True
                break
            last_phase = epoch >= opts.epochs - opts.close_mosaic_epochs or (budget_s and frac > 0.85)
            samples.mosaic_p = 0.0 if last_phase else 1.0
            for g in optim.param_groups:
                g["lr"] = lr_at(it, frac, opts.lr, warmup)
            imgs, targets = collate([samples.get(int(i), rng) for i in batch_idx])
            loss, parts = loss_fn(model.raw(imgs.to(device)), targets.to(device))
            optim.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            optim.step()
            ema.update(model)
            losses.append(float(loss.detach()))
            history.append({"iter": it, "loss": losses[-1], **parts})
            it += 1
            if it % 20 == 0 or it == 1:
                log(f"epoch {epoch} iter {it}/{total} loss {losses[-1]:.4f} box {parts['box']:.4f} "
                    f"obj {parts['obj']:.4f} lr {optim.param_groups[0]['lr']:.2e} {time.time() - t0:.0f}s")
        ap = float("nan")
        if val_imgs and opts.max_iters is None:
            dets, scores = predict_boxes(ema.ema, val_imgs, input_hw)
            m = evaluate(val_boxes, dets, scores)
            ap = m.ap50
            log(f"epoch {epoch} val AP50 {m.ap50:.4f} AP50:95 {m.ap50_95:.4f} P {m.precision:.3f} "
                f"R {m.recall:.3f}")
        ckpt = {"model": model.state_dict(), "ema": ema.ema.state_dict(), "optim": optim.state_dict(),
                "epoch": epoch, "iter": it, "anchors": anchors.tolist(), "options": asdict(opts),
                "val_ap50": ap}
        torch.save(ckpt, work_dir / "last.pt")
        if not math.isnan(ap) and ap > best_ap:
            best_ap = ap
            torch.save(ckpt, work_dir / "best.pt")
        if done or it >= total:
            break
    best = work_dir / "best.pt"
    if best.exists():
        ema.ema.load_state_dict(torch.load(best, map_location="cpu")["ema"])
    meta = {"anchors_px": anchors.tolist(), "input_hw": list(input_hw), "width": width,
            "classes": ["husky"], "decode": "in-graph: cx cy w h (input px), score",
            "val_ap50": best_ap, "options": asdict(opts)}
    export_onnx(ema.ema, input_hw, out_onnx, meta)
    summary = {"onnx": str(out_onnx), "iters": it, "seconds": time.time() - t0, "best_val_ap50": best_ap,
               "first_losses": [h["loss"] for h in history[:5]], "last_losses": [h["loss"] for h in history[-5:]],
               **meta}
    (work_dir / "history.json").write_text(json.dumps(history))
    (work_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
