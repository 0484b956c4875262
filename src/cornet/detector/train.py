"""Training the corner detector: a plain PyTorch loop, resumable, logged, plotted.

A run folder holds::

    RUN/train_settings.json   what ran
    RUN/last.pt               full state (weights, optimizer, schedule, step, RNG): --resume
    RUN/detector.pt           half-precision weights only, the file to ship
    RUN/train_log.csv         step, time, learning rate and every named loss
    RUN/val_log.csv           step and validation figures (AP50, recall, point errors)
    RUN/curves.png            the two logs as plots

The data order is a function of (seed, epoch) and each sample's crop and augmentation of
(seed, epoch, index), so a resumed run continues exactly where it stopped. Under torchrun the
same loop runs on every rank (``cornet.detector.distributed``): a step takes world × batch
images, rank 0 writes the run folder.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from cornet.data.corner_dataset import (
    CornerSample,
    CornerTrainingSet,
    collate,
    read_corner_samples,
    read_training_samples,
)
from cornet.detector import distributed
from cornet.detector.checkpoint import CheckpointError, detector_config, read_checkpoint, save_checkpoint
from cornet.detector.metrics import BreakdownRow, DetectionTally, PointBreakdown
from cornet.detector.model import NUM_POINTS, DetectorConfig, build_model, image_to_tensor
from cornet.errors import CornetError
from cornet.io import read_image, read_json, write_image, write_json

LOSS_NAMES = ("loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg", "loss_points")


@dataclass(frozen=True)
class TrainSettings:
    data: str | tuple[str, ...]  # one dataset, or several mixed (their images shuffled together)
    out: str
    val: tuple[str, ...] = ()
    steps: int = 40000
    batch_size: int = 2
    lr: float = 2e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 500
    crop: tuple[int, int] = (448, 448)
    seed: int = 0
    device: str = "cpu"
    checkpoint_every: int = 250
    val_every: int = 2000
    val_images: int = 150
    workers: int = 1
    threads: int = 2
    backbone: str = "efficientnet_lite0"
    pretrained: bool = True
    point_head: str = "fc"
    point_rois_per_image: int = 256
    label_orders: str = "cyclic"  # or "any": the loss forgives mirrored orders too
    init: str = ""  # a checkpoint whose weights start the run where they fit (fine-tuning)
    point_hypotheses: int = 1  # corners the fc point branch reads per RoI (multiple-choice learning)
    trainable: str = "all"  # or "points": only the control-point branch learns (the rest as --init left it)
    point_roi_source: str = "proposals"  # or "labels": see DetectorConfig
    hard_corner_weight: float = 1.0  # see DetectorConfig; needs labels with convex_edges


def epoch_order(seed: int, step: int, steps_per_epoch: int, images_per_step: int, count: int) -> tuple[int, np.ndarray]:
    """(epoch, the indices of its images still to come) at ``step``: an epoch's order is a
    function of (seed, epoch) alone and step k takes its images k·n … k·n + n − 1, so a
    resumed run continues where it stopped."""
    epoch, offset = divmod(step, steps_per_epoch)
    order = np.random.default_rng([seed, epoch]).permutation(count)
    return epoch, order[offset * images_per_step : steps_per_epoch * images_per_step]


def learning_rate_factor(step: int, settings: TrainSettings) -> float:
    if step < settings.warmup_steps:
        return (step + 1) / settings.warmup_steps
    progress = min(1.0, (step - settings.warmup_steps) / max(1, settings.steps - settings.warmup_steps))
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress))


@dataclass(frozen=True)
class Evaluation:
    """Figures of a detector on one validation set: ``figures`` (AP50, recall, point errors, and
    the breakdown's overall apex, arm angle and detected share; the validation log's columns)
    and the breakdown's rows (all, by visible fraction, by distance, by convex edges where known)."""

    figures: dict[str, float]
    breakdown: list[BreakdownRow]


@torch.no_grad()
def evaluate(
    model: torch.nn.Module,
    samples: list[CornerSample],
    device: str,
    max_images: int | None = None,
    refiner: torch.nn.Module | None = None,
) -> Evaluation:
    """Detection figures of ``model`` on whole images of ``samples``, its control points
    measured under the relabellings its loss forgave; with a ``refiner``
    (``cornet.detector.refiner.PointRefiner``), the points it reads at each detection."""
    was_training = model.training
    model.eval()
    orders = model.roi_heads.label_orders
    tally = DetectionTally(orders=orders)
    breakdown = PointBreakdown(orders=orders)
    chosen = samples[:max_images] if max_images else samples
    for start in range(0, len(chosen), 2):
        batch = chosen[start : start + 2]
        images = [read_image(s.rgb_path) for s in batch]
        outputs = model([image_to_tensor(image).to(device) for image in images])
        for sample, image, out in zip(batch, images, outputs, strict=True):
            boxes, scores = out["boxes"].cpu().numpy(), out["scores"].cpu().numpy()
            points = out["control_points"].cpu().numpy()
            if refiner is not None:
                points = refiner.refine(image, points)
            tally.add(boxes, scores, points, sample.boxes, sample.points)
            breakdown.add(scores, points, sample.points, sample.visible, sample.convex_edges)
    model.train(was_training)
    rows = breakdown.rows()
    overall = rows[0]
    figures = {
        **tally.summary(),
        "detected": overall.detected,
        "apex_error_median": overall.apex_median,
        "arm_angle_median": overall.angle_median,
        "arm_angle_p90": overall.angle_p90,
        "arm_length_median": overall.length_median,
    }
    return Evaluation(figures, rows)


def append_csv(path: Path, row: dict) -> None:
    """Append ``row`` to the log at ``path``; a log begun with other columns (a run resumed by a
    version that logs more) is first rewritten with the union of both, blanks where unknown."""
    fields = list(row)
    if path.exists():
        with path.open(newline="") as stream:
            reader = csv.DictReader(stream)
            header, rows = reader.fieldnames or [], list(reader)
        if header and header != fields:
            fields = header + [name for name in fields if name not in header]
            _rewrite_csv(path, fields, rows)
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=fields, restval="")
        if new:
            writer.writeheader()
        writer.writerow(row)


def truncate_log(path: Path, step: int) -> None:
    """Drop the rows of a training log after ``step`` (written, then lost with a killed run)."""
    if not path.exists():
        return
    with path.open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    kept = [row for row in rows if int(row["step"]) <= step]
    if len(kept) == len(rows) or not rows:
        return
    _rewrite_csv(path, list(rows[0]), kept)


def _rewrite_csv(path: Path, fields: list[str], rows: list[dict]) -> None:
    temporary = path.with_suffix(".csv.tmp")  # a log is never left half-written
    with temporary.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows)
    temporary.replace(path)


def plot_curves(run: Path) -> Path | None:
    """curves.png: smoothed losses and validation figures against steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = run / "train_log.csv"
    if not log.exists():
        return None
    with log.open() as stream:
        rows = list(csv.DictReader(stream))
    if not rows:
        return None
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    steps = np.array([float(r["step"]) for r in rows])
    window = max(1, len(rows) // 100)
    for name in (*LOSS_NAMES, "loss"):
        values = np.array([float(r[name]) for r in rows])
        smooth = np.convolve(values, np.ones(window) / window, mode="valid")
        left.plot(steps[window - 1 :], smooth, label=name, linewidth=2 if name == "loss" else 1)
    left.set_yscale("log")
    left.set_xlabel("step")
    left.set_title("training losses")
    left.legend(fontsize=8)
    val_log = run / "val_log.csv"
    if val_log.exists():
        with val_log.open() as stream:
            val_rows = list(csv.DictReader(stream))
        for prefix in sorted({r["set"] for r in val_rows}):
            chosen = [r for r in val_rows if r["set"] == prefix]
            x = [float(r["step"]) for r in chosen]
            right.plot(x, [float(r["ap50"]) for r in chosen], "o-", label=f"{prefix}: AP50")
            right.plot(x, [float(r["recall"]) for r in chosen], "s--", label=f"{prefix}: recall")
        axis = right.twinx()
        for prefix in sorted({r["set"] for r in val_rows}):
            chosen = [r for r in val_rows if r["set"] == prefix]
            axis.plot(
                [float(r["step"]) for r in chosen],
                [float(r["point_error_median"]) for r in chosen],
                ":",
                label=f"{prefix}: median point error (px)",
            )
        axis.set_ylabel("pixels")
        axis.legend(fontsize=8, loc="center right")
        right.legend(fontsize=8, loc="lower right")
    right.set_xlabel("step")
    right.set_title("validation")
    figure.tight_layout()
    path = run / "curves.png"
    from io import BytesIO

    buffer = BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    plt.close(figure)
    import cv2

    image = cv2.imdecode(np.frombuffer(buffer.getvalue(), np.uint8), cv2.IMREAD_COLOR)
    write_image(path, image[..., ::-1])
    return path


class StopFlag:
    """Turns SIGINT/SIGTERM into a request to save and stop after the current step."""

    def __init__(self) -> None:
        self.stop = False
        self._previous = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.stop:  # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.stop = True
        print("\nstopping after this step; the run resumes with --resume", flush=True)

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _leave_stop_signals_to_the_trainer(worker_id: int) -> None:
    """A data-loading worker ignores SIGINT and SIGTERM: sent to the whole process group
    (Ctrl-C, a scheduler, ``pkill -f``), they would kill it mid-batch, and the trainer would
    fail on the lost worker instead of saving its step. The loader ends its workers itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


TRAINABLE = ("all", "points")


def _initialise_from(model: torch.nn.Module, path: str, spacing: float, seed: int = 0) -> None:
    """Copy the weights of checkpoint ``path`` into ``model`` where name and shape agree; a
    point branch of several readings starts each from a one-reading checkpoint's."""
    payload = read_checkpoint(path)
    if float(payload["spacing"]) != spacing:
        raise CheckpointError(f"{path}: trained with spacing {payload['spacing']}, the data has {spacing}")
    own = model.state_dict()
    weights = {k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()}
    fitting = {k: v for k, v in weights.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(fitting, strict=False)
    head = model.roi_heads.point_head
    last = "roi_heads.point_head.fc2."
    if head.hypotheses > 1 and weights.get(last + "bias", torch.zeros(0)).shape == (2 * NUM_POINTS,):
        head.start_from_one_reading(weights[last + "weight"], weights[last + "bias"], seed)
        print(f"the point branch's {head.hypotheses} readings each start from {path}'s one")
    fresh = sorted({k.rsplit(".", 2)[0] for k in own if k not in fitting})
    print(f"initialised {len(fitting)} of {len(own)} tensors from {path}; new: {', '.join(fresh) or 'none'}")


def train(settings: TrainSettings, resume: bool = False, progress: bool = True) -> dict:
    """Train (or continue training) a corner detector; returns the last validation figures
    (on rank 0; an empty dict on the other ranks of a torchrun)."""
    ranks, device = distributed.join(settings.device)
    try:
        return _train(settings, resume, progress, ranks, device)
    finally:
        distributed.leave(ranks)


def _train(settings: TrainSettings, resume: bool, progress: bool, ranks: distributed.Ranks, device: str) -> dict:
    run = Path(settings.out)
    torch.set_num_threads(settings.threads)
    samples, spacing = read_training_samples(settings.data)
    data_name = settings.data if isinstance(settings.data, str) else " + ".join(settings.data)
    val_sets = {Path(v).name: read_corner_samples(v)[0] for v in settings.val}
    for name, (_, val_spacing) in ((Path(v).name, read_corner_samples(v)) for v in settings.val):
        if val_spacing != spacing:
            raise CornetError(f"validation set {name} has spacing {val_spacing}, the training data {spacing}")

    settings_path = run / "train_settings.json"
    last = run / "last.pt"
    if last.exists() and not resume:
        raise CornetError(f"{run} already holds a run (last.pt): pass --resume to continue it, or choose another --out")
    if resume and not last.exists():
        raise CornetError(f"{run}: nothing to resume (no last.pt)")

    if settings.point_hypotheses < 1:
        raise CornetError(f"--point-hypotheses must be at least 1, got {settings.point_hypotheses}")
    if not settings.hard_corner_weight > 0:
        raise CornetError(f"--hard-corner-weight must be > 0, got {settings.hard_corner_weight}")
    if settings.hard_corner_weight != 1.0 and any(s.convex_edges is None for s in samples):
        raise CornetError(
            f"{data_name}: its corner labels do not tell the corners' convex edges (a dataset made before "
            "2026-12-18), which --hard-corner-weight needs: make it again with `cornet synth` (the same seed "
            "gives the same images and labels), or leave --hard-corner-weight at 1"
        )
    if settings.point_hypotheses > 1 and settings.point_head != "fc":
        raise CornetError(f"--point-hypotheses > 1 needs --point-head fc, not {settings.point_head}")
    if settings.trainable not in TRAINABLE:
        raise CornetError(f"trainable must be one of {TRAINABLE}, got {settings.trainable!r}")
    if settings.trainable == "points" and not (settings.init or resume):
        raise CornetError(
            "--trainable points trains the control-point branch alone: it needs --init, a detector to start from"
        )
    config = DetectorConfig(
        backbone=settings.backbone,
        point_head=settings.point_head,
        point_rois_per_image=settings.point_rois_per_image,
        label_orders=settings.label_orders,
        point_hypotheses=settings.point_hypotheses,
        point_roi_source=settings.point_roi_source,
        hard_corner_weight=settings.hard_corner_weight,
    )
    # Each rank its own RoI sampling draws; rank 0's seed is a single process's.
    torch.manual_seed(settings.seed + ranks.rank)
    step, state = 0, None
    if resume:
        state = read_checkpoint(last)
        config = detector_config(state)
        if float(state["spacing"]) != spacing:
            raise CheckpointError(f"{last}: trained with spacing {state['spacing']}, the data has {spacing}")
        if int(state.get("world_size", 1)) != ranks.world:
            raise CornetError(
                f"{last}: trained on {state.get('world_size', 1)} process(es), resumed on {ranks.world}; a step's "
                f"images depend on it: resume with torchrun --nproc_per_node {state.get('world_size', 1)}"
            )
        step = int(state["step"])
        previous = read_json(settings_path) if settings_path.exists() else {}
        if previous.get("trainable", "all") != settings.trainable:
            raise CornetError(
                f"{run}: trained with --trainable {previous.get('trainable', 'all')}, resumed with "
                f"{settings.trainable}; resume it as it was trained"
            )
        if previous.get("steps") != settings.steps and ranks.is_main:
            print(
                f"note: total steps changed from {previous.get('steps')} to {settings.steps}; "
                "the schedule follows the new total"
            )
    model = build_model(config, pretrained_backbone=settings.pretrained and state is None).to(device)
    if settings.trainable == "points":
        for name, parameter in model.named_parameters():
            parameter.requires_grad_(name.startswith("roi_heads.point_head."))
    parameters = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(parameters, lr=settings.lr, weight_decay=settings.weight_decay)
    if state is None and settings.init:
        _initialise_from(model, settings.init, spacing, settings.seed)
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state.get("torch_rng_ranks", [state["torch_rng"]])[ranks.rank])
    stepper = distributed.wrap(model, ranks, device)
    if ranks.is_main:
        run.mkdir(parents=True, exist_ok=True)
        write_json(settings_path, dataclasses.asdict(settings))
        if resume:
            truncate_log(run / "train_log.csv", step)  # steps after last.pt are done again

    dataset = CornerTrainingSet(samples, crop=settings.crop, seed=settings.seed)
    images_per_step = settings.batch_size * ranks.world
    steps_per_epoch = len(dataset) // images_per_step
    if steps_per_epoch == 0:
        raise CornetError(f"{data_name}: {len(dataset)} images, fewer than one step's {images_per_step}")

    def save() -> None:
        rng_states = distributed.gather_rng_states(ranks)  # on every rank: a collective call
        if not ranks.is_main:
            return
        extra = {
            "step": step,
            "optimizer": optimizer.state_dict(),
            "torch_rng": rng_states[0],
            "torch_rng_ranks": rng_states,
            "world_size": ranks.world,
        }
        save_checkpoint(last, model, config, spacing, settings.crop, **extra)
        save_checkpoint(run / "detector.pt", model, config, spacing, settings.crop, half=True, step=step)

    def validate() -> dict:
        figures = {}
        for name, val_samples in val_sets.items():
            result = evaluate(model, val_samples, device, settings.val_images).figures
            append_csv(
                run / "val_log.csv",
                {"step": step, "set": name, **{k: round(v, 4) for k, v in result.items()}},
            )
            figures[name] = result
            print(
                f"step {step} validation {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in result.items()),
                flush=True,
            )
        plot_curves(run)
        return figures

    bar = None
    if progress and ranks.is_main:
        from tqdm import tqdm

        bar = tqdm(total=settings.steps, initial=step, unit="step", desc=f"train {run.name}", smoothing=0.02)
    model.train()
    figures: dict = {}
    started = time.perf_counter()
    stop = False
    with StopFlag() as flag:
        while step < settings.steps and not stop:
            epoch, order = epoch_order(settings.seed, step, steps_per_epoch, images_per_step, len(dataset))
            dataset.epoch = epoch
            order = distributed.shard(order, settings.batch_size, ranks)
            loader = DataLoader(
                dataset,
                batch_size=settings.batch_size,
                sampler=order,
                collate_fn=collate,
                num_workers=settings.workers,
                worker_init_fn=_leave_stop_signals_to_the_trainer,
                drop_last=True,
                # Its own generator: a loader made at a resume must not draw from the global
                # RNG that the RPN's sampling uses, or a resumed run would part from the original.
                generator=torch.Generator().manual_seed(settings.seed * 1_000_003 + epoch),
            )
            for images, targets in loader:
                factor = learning_rate_factor(step, settings)
                for group in optimizer.param_groups:
                    group["lr"] = settings.lr * factor
                images = [i.to(device) for i in images]
                targets = [{k: v.to(device) for k, v in t.items()} for t in targets]
                losses = stepper(images, targets)
                loss = sum(losses.values())
                if distributed.any_rank(not torch.isfinite(loss), ranks):  # every rank stops, none waits
                    raise CornetError(
                        f"step {step}: the loss is not finite ({ {k: float(v) for k, v in losses.items()} })"
                    )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(parameters, 10.0)
                optimizer.step()
                step += 1
                values = distributed.mean_over_ranks(
                    {**{name: losses[name].item() for name in LOSS_NAMES}, "loss": loss.item()}, ranks
                )
                stop = distributed.any_rank(flag.stop, ranks)
                if ranks.is_main:
                    row = {
                        "step": step,
                        "epoch": epoch,
                        "seconds": round(time.perf_counter() - started, 1),
                        "lr": settings.lr * factor,
                        **{name: round(value, 5) for name, value in values.items()},
                    }
                    append_csv(run / "train_log.csv", row)
                if bar:
                    bar.update(1)
                    bar.set_postfix(loss=f"{values['loss']:.3f}", points=f"{values['loss_points']:.3f}")
                if step % settings.checkpoint_every == 0 or step == settings.steps:
                    save()
                if val_sets and ranks.is_main and (step % settings.val_every == 0 or step == settings.steps):
                    figures = validate()
                if step >= settings.steps or stop:
                    break
    save()
    if ranks.is_main:
        plot_curves(run)
    if bar:
        bar.close()
    return figures
