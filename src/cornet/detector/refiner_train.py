"""Training the point refiner (``cornet.detector.refiner``): the loop of ``cornet.detector.train``
on apex-centred patches instead of whole images; resumable, logged, exact on resume.

A run folder holds::

    RUN/train_settings.json   what ran
    RUN/last.pt               full state (weights, optimizer, step, RNG): --resume
    RUN/refiner.pt            half-precision weights only, the file to ship
    RUN/train_log.csv         step, time, learning rate, loss
    RUN/val_log.csv           step and validation figures (7-point error, arm angle, apex)

Step ``k`` takes the patches of ``images_per_step`` images, in an order that is a function
of (seed, epoch); each image's patches, their jitter, turn and augmentation a function of
(seed, epoch, index): a run stopped and resumed from last.pt ends with the same weights.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from cornet.corners import LABEL_ORDERS
from cornet.data.corner_dataset import CornerSample, PatchTrainingSet, collate_patches, read_corner_samples
from cornet.detector.checkpoint import REFINER_FORMAT, CheckpointError, read_checkpoint, save_refiner
from cornet.detector.metrics import arm_errors, order_errors
from cornet.detector.model import NUM_POINTS, control_point_loss
from cornet.detector.refiner import REFINER_HEADS, PointRefiner, RefinerConfig
from cornet.detector.train import StopFlag, append_csv, epoch_order, learning_rate_factor, truncate_log
from cornet.errors import CornetError
from cornet.io import read_image, write_json


@dataclass(frozen=True)
class RefinerTrainSettings:
    data: str
    out: str
    val: tuple[str, ...] = ()
    steps: int = 20000
    images_per_step: int = 4
    patches_per_image: int = 12
    lr: float = 5e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    apex_jitter_px: float = 3.0  # about the detector's apex error, which the refiner starts from
    seed: int = 0
    device: str = "cpu"
    checkpoint_every: int = 250
    val_every: int = 1000
    val_images: int = 30
    workers: int = 1
    threads: int = 2
    patch: int = 96
    label_orders: str = "cyclic"
    head: str = "fc"
    apex_weight: float = 1.0  # the apex's share of the loss against each other point's


@torch.no_grad()
def evaluate_refiner(
    model: PointRefiner, samples: list[CornerSample], max_images: int, apex_jitter_px: float, seed: int = 0
) -> dict[str, float]:
    """The refiner on every labelled positive of the first ``max_images`` images, from its apex
    moved by Gaussian noise of ``apex_jitter_px`` (a fixed draw): 7-point error and arm angle
    (median, p90) under the best of the relabellings its loss forgave, and the apex's error
    (median). The refiner's reading alone: the start's other points are the labels' own,
    which a mix would pass on."""
    was_training = model.training
    model.eval()
    orders = LABEL_ORDERS[model.config.label_orders]
    rng = np.random.default_rng(seed)
    point_errors, apex_errors, angles = [], [], []
    for sample in samples[:max_images]:
        if len(sample.points) == 0:
            continue
        truth = sample.points.astype(np.float64)
        start = truth.copy()
        start[:, 0] += rng.normal(0.0, apex_jitter_px, (len(truth), 2))
        found = model.refine(read_image(sample.rgb_path), start, detector_share=0.0)
        for predicted, true in zip(found, truth, strict=True):
            errors = order_errors(predicted, true, orders)
            point_errors.append(errors.min())
            apex_errors.append(float(np.linalg.norm(predicted[0] - true[0])))
            angles.extend(arm_errors(predicted[orders[int(errors.argmin())]], true)[0])
    model.train(was_training)
    if not point_errors:
        raise CornetError("no labelled positive in the validation images")
    return {
        "positives": float(len(point_errors)),
        "point_error_median": float(np.median(point_errors)),
        "point_error_p90": float(np.percentile(point_errors, 90)),
        "arm_angle_median": float(np.median(angles)),
        "arm_angle_p90": float(np.percentile(angles, 90)),
        "apex_error_median": float(np.median(apex_errors)),
    }


def train_refiner(settings: RefinerTrainSettings, resume: bool = False, progress: bool = True) -> dict:
    """Train (or continue training) a point refiner; returns the last validation figures."""
    run = Path(settings.out)
    torch.set_num_threads(settings.threads)
    samples, spacing = read_corner_samples(settings.data)
    val_sets = {}
    for path in settings.val:
        val_samples, val_spacing = read_corner_samples(path)
        if val_spacing != spacing:
            raise CornetError(f"validation set {path} has spacing {val_spacing}, the training data {spacing}")
        val_sets[Path(path).name] = val_samples
    last = run / "last.pt"
    if last.exists() and not resume:
        raise CornetError(f"{run} already holds a run (last.pt): pass --resume to continue it, or choose another --out")
    if resume and not last.exists():
        raise CornetError(f"{run}: nothing to resume (no last.pt)")
    if settings.label_orders not in LABEL_ORDERS:
        raise CornetError(f"label_orders must be one of {tuple(LABEL_ORDERS)}, got {settings.label_orders!r}")
    if settings.head not in REFINER_HEADS:
        raise CornetError(f"head must be one of {REFINER_HEADS}, got {settings.head!r}")
    if not settings.apex_weight > 0:
        raise CornetError(f"apex_weight must be positive, got {settings.apex_weight}")

    step, state = 0, None
    config = RefinerConfig(patch=settings.patch, label_orders=settings.label_orders, head=settings.head)
    if resume:
        state = read_checkpoint(last, expected=REFINER_FORMAT)
        config = RefinerConfig(**state["config"])
        if float(state["spacing"]) != spacing:
            raise CheckpointError(f"{last}: trained with spacing {state['spacing']}, the data has {spacing}")
        step = int(state["step"])
    torch.manual_seed(settings.seed)  # the new layers' first weights; nothing random after them
    model = PointRefiner(config, pretrained=state is None).to(settings.device)
    parameters = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(parameters, lr=settings.lr, weight_decay=settings.weight_decay)
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
    run.mkdir(parents=True, exist_ok=True)
    write_json(run / "train_settings.json", dataclasses.asdict(settings))
    if resume:
        truncate_log(run / "train_log.csv", step)
        truncate_log(run / "val_log.csv", step)
    orders = LABEL_ORDERS[config.label_orders]
    point_weights = torch.tensor([settings.apex_weight] + [1.0] * (NUM_POINTS - 1))

    dataset = PatchTrainingSet(samples, config.patch, settings.patches_per_image, settings.apex_jitter_px,
                               settings.seed)  # fmt: skip
    steps_per_epoch = len(dataset) // settings.images_per_step
    if steps_per_epoch == 0:
        raise CornetError(f"{settings.data}: {len(dataset)} images, fewer than one step's {settings.images_per_step}")

    def save() -> None:
        save_refiner(last, model, spacing, step=step, optimizer=optimizer.state_dict())
        save_refiner(run / "refiner.pt", model, spacing, half=True, step=step)

    def validate() -> dict:
        figures = {}
        for name, val_samples in val_sets.items():
            result = evaluate_refiner(model, val_samples, settings.val_images, settings.apex_jitter_px)
            append_csv(run / "val_log.csv", {"step": step, "set": name, **{k: round(v, 4) for k, v in result.items()}})
            print(f"step {step} validation {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in result.items()), flush=True)
            figures[name] = result
        return figures

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=settings.steps, initial=step, unit="step", desc=f"train {run.name}", smoothing=0.02)
    model.train()
    figures: dict = {}
    started = time.perf_counter()
    stop = False
    with StopFlag() as flag:
        while step < settings.steps and not stop:
            epoch, order = epoch_order(settings.seed, step, steps_per_epoch, settings.images_per_step, len(dataset))
            dataset.epoch = epoch
            loader = DataLoader(
                dataset,
                batch_size=settings.images_per_step,
                sampler=order,
                collate_fn=collate_patches,
                num_workers=settings.workers,
                drop_last=True,
            )
            for patches, codes in loader:
                factor = learning_rate_factor(step, settings)
                for group in optimizer.param_groups:
                    group["lr"] = settings.lr * factor
                loss_value = 0.0  # images without labelled corners: the step counts, nothing learns
                if len(codes):
                    predicted = model(patches.to(settings.device))
                    loss = control_point_loss(predicted, codes.to(settings.device), orders, point_weights)
                    if not torch.isfinite(loss):
                        raise CornetError(f"step {step}: the loss is not finite ({float(loss)})")
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(parameters, 10.0)
                    optimizer.step()
                    loss_value = loss.item()
                step += 1
                row = {"step": step, "epoch": epoch, "seconds": round(time.perf_counter() - started, 1),
                       "lr": settings.lr * factor, "patches": len(codes), "loss": round(loss_value, 5)}  # fmt: skip
                append_csv(run / "train_log.csv", row)
                if bar:
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss_value:.3f}")
                if step % settings.checkpoint_every == 0 or step == settings.steps:
                    save()
                if val_sets and (step % settings.val_every == 0 or step == settings.steps):
                    figures = validate()
                stop = flag.stop
                if step >= settings.steps or stop:
                    break
    save()
    if bar:
        bar.close()
    return figures
