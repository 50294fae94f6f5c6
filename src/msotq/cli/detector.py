"""`msotq detector dataset|train|eval|eval-target`: render data, train, export and score the detector."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import prepare_out_dir
from msotq.errors import InputError

app = typer.Typer(no_args_is_help=True, help="Target detector (YOLOv4-tiny): data, training, evaluation.")


def _progress(total: int, label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    prog = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                    TimeRemainingColumn(), transient=False)
    task = prog.add_task(label, total=total)
    return prog, (lambda k: prog.advance(task, k))


@app.command("dataset")
def dataset(
    n: int = typer.Option(4000, "--n", help="Frames to render."),
    seed: int = typer.Option(1000, help="First world seed; worlds seed, seed+1, ... are used."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (YOLO layout)."),
    frames_per_world: int = typer.Option(20, help="Frames rendered in each world."),
    val_every: int = typer.Option(10, help="Every k-th world goes to the validation split (0: none)."),
    negative_fraction: float = typer.Option(0.15, help="Share of frames without the Husky."),
    source: str = typer.Option("sim", help="sim: the mission's worlds (msotq.sim.world_spec); boxes: a "
                               "simpler textured-box arena, cheaper to render."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """Render RGB frames from the A1 camera's pose with exact Husky boxes from the segmentation mask."""
    from msotq.config import load_config, save_config

    if source not in ("sim", "boxes"):
        raise InputError(f"--source: expected sim or boxes, got {source!r}")
    if n <= 0 or frames_per_world <= 0 or not 0 <= negative_fraction < 1:
        raise InputError("--n, --frames-per-world: expected > 0; --negative-fraction: expected [0, 1)")
    cfg = load_config(config)
    out_dir = prepare_out_dir(out)
    save_config(cfg, out_dir)
    from msotq.perception.dataset import write_dataset

    prog, advance = _progress(n, "rendering")
    with prog:
        summary = write_dataset(cfg.sim.world, cfg.sim.rgbd, n, seed, out_dir, frames_per_world=frames_per_world,
                                val_every=val_every, negative_fraction=negative_fraction, source=source,
                                progress=advance)
    typer.echo(json.dumps(summary["counts"]))


@app.command("train")
def train(
    data: list[Path] = typer.Argument(..., help="Dataset folder(s) from `msotq detector dataset`."),
    out: Path = typer.Option(..., "--out", "-o", help="ONNX file to write."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    epochs: int = typer.Option(6, help="Epochs (an upper bound when --time-budget-min is set)."),
    imgsz: int = typer.Option(320, help="Network input: the long image side (320 or 416)."),
    batch: int = typer.Option(16),
    width: float = typer.Option(0.5, help="Channel multiplier of YOLOv4-tiny (1.0 = published)."),
    lr: float = typer.Option(2e-3),
    threads: int = typer.Option(1, help="torch CPU threads (1 leaves a core for other work)."),
    ema_decay: float = typer.Option(0.998, help="EMA of the weights; lower for short runs."),
    warmup_iters: int = typer.Option(150, help="Linear LR warm-up iterations."),
    time_budget_min: Optional[float] = typer.Option(None, help="Stop after this many minutes; the LR "
                                                     "schedule runs on the fraction of the budget spent."),
    max_iters: Optional[int] = typer.Option(None, help="Stop after this many iterations (smoke runs)."),
    repeat: Optional[list[int]] = typer.Option(None, help="Per data folder, in order: how often its "
                                                "training frames appear per epoch (default 1)."),
    seed: int = typer.Option(0),
    val_max_images: int = typer.Option(240, help="Validation frames per epoch, an equal share per folder."),
    init: Optional[Path] = typer.Option(None, help="Fine-tune from this checkpoint (best.pt/last.pt of an "
                                        "earlier run): its EMA weights, anchors and width."),
) -> None:
    """Train YOLOv4-tiny (mosaic, flip, HSV; CIoU + objectness BCE; cosine LR; EMA) and export ONNX."""
    try:
        from msotq.perception.yolo.train import TrainOptions, train as run_train
    except ImportError as e:
        raise InputError(f"training needs the `train` extra (pip install 'msotq[train]'): {e}") from e
    from msotq.config import load_config, save_config

    for d in data:
        if not d.is_dir():
            raise InputError(f"{d}: dataset folder not found")
    if imgsz % 32 or imgsz < 64:
        raise InputError(f"--imgsz: expected a multiple of 32 >= 64, got {imgsz}")
    out_dir = prepare_out_dir(out.parent if str(out.parent) else Path("."))
    save_config(load_config(None), out_dir)
    opts = TrainOptions(epochs=epochs, imgsz=imgsz, batch=batch, width=width, lr=lr, threads=threads,
                        device=device, time_budget_min=time_budget_min, ema_decay=ema_decay, warmup_iters=warmup_iters, max_iters=max_iters, seed=seed,
                        repeat=tuple(repeat or ()), init_checkpoint=str(init) if init else None,
                        val_max_images=val_max_images)
    summary = run_train(list(data), out, opts, log=lambda s: typer.echo(s))
    typer.echo(json.dumps({k: summary[k] for k in ("onnx", "iters", "seconds", "best_val_ap50")}))


@app.command("export")
def export(
    checkpoint: Path = typer.Argument(..., help="best.pt or last.pt from a `msotq detector train` run."),
    out: Path = typer.Option(..., "--out", "-o", help="ONNX file to write."),
) -> None:
    """Export a training checkpoint's EMA weights to ONNX (as `train` does with best.pt)."""
    try:
        from msotq.perception.yolo.train import export_checkpoint
    except ImportError as e:
        raise InputError(f"export needs the `train` extra (pip install 'msotq[train]'): {e}") from e
    prepare_out_dir(out.parent if str(out.parent) else Path("."))
    meta = export_checkpoint(checkpoint, out)
    typer.echo(json.dumps({"onnx": str(out), **{k: meta[k] for k in ("checkpoint", "val_ap50", "width", "input_hw")}}))


@app.command("eval")
def evaluate(
    data: Path = typer.Argument(..., help="Dataset folder (its `val` split, else `train`)."),
    model: Optional[Path] = typer.Option(None, "--model", "-m", help="ONNX model (default: the shipped one)."),
    split: str = typer.Option("auto", help="train | val | auto"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for eval.json."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """AP50, AP50:95, precision, recall and FPS of a model on a rendered split, as JSON and a table."""
    from msotq.config import load_config
    from msotq.perception.evaluation import evaluate_detector, metrics_table

    cfg = load_config(config, overrides={"perception": {"detector": {"model_path": str(model)}}} if model else None)
    result = evaluate_detector(cfg, data, split)
    typer.echo(metrics_table(result))
    _echo_and_save(result, cfg, out, "eval.json")


@app.command("eval-target")
def evaluate_target(
    n: int = typer.Option(200, "--n", help="Frames to render."),
    seed: int = typer.Option(910000, help="First world seed (keep clear of the training seeds)."),
    max_distance: float = typer.Option(8.0, help="Husky distances are drawn in [1, max] m."),
    source: str = typer.Option("sim", help="sim (the mission's worlds) or boxes."),
    frames_per_world: int = typer.Option(10),
    truth_boxes: bool = typer.Option(False, help="Use the segmentation-mask boxes (isolates the locator)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for eval_target.json."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """Target position error (detector + depth centroid) against the simulator's Husky centre."""
    from msotq.config import load_config
    from msotq.perception.evaluation import evaluate_target_position

    if source not in ("sim", "boxes"):
        raise InputError(f"--source: expected sim or boxes, got {source!r}")
    cfg = load_config(config)
    prog, advance = _progress(n, "rendering + locating")
    with prog:
        result = evaluate_target_position(cfg, n, seed, max_distance, source, frames_per_world,
                                          truth_boxes, progress=advance)
    _echo_and_save(result, cfg, out, "eval_target.json")


def _echo_and_save(result: dict, cfg, out: Path | None, name: str) -> None:
    """Print the result as JSON; with --out, also write it there beside the run's config."""
    from msotq.config import save_config

    text = json.dumps(result, indent=1)
    if out is not None:
        out_dir = prepare_out_dir(out)
        save_config(cfg, out_dir)
        (out_dir / name).write_text(text)
    typer.echo(text)
