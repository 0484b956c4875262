"""Reports: the paper's Table 1 per (scene, object) target, BOP average recalls, recall
curves, as markdown, CSV and PNG.

Columns follow Table 1 of the paper: AD{D|I} at 10, 20, 30% of the diameter, computed over
the detections (IoU > 0.4 between the silhouettes rendered at the estimated and true poses),
as the paper evaluates "on images where the object of interest has been detected"; then the
detection rate. Each figure is given two ways: per image (the paper's count: an image's
best-scored estimate against the nearest instance) and per instance (BOP's count: every
instance, the estimates matched to them). Stricter figures over all instances, and BOP's
AR, follow. The caption states the conventions behind the numbers.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cornet.eval.score import ImageResult, InstanceResult, Scores, average_recalls
from cornet.io import write_bytes

DETECTION_IOU = 0.4
LEVELS = (0.1, 0.2, 0.3)


@dataclass(frozen=True)
class Recalls:
    """The paper's figures over one count (images or instances), in %."""

    ad_detected: tuple[float, float, float]  # AD{D|I} < 10/20/30 % of the diameter, of the detected
    detection: float  # detected (IoU > 0.4), of all
    ad_all: tuple[float, float, float]  # AD{D|I} < 10/20/30 %, of all


@dataclass(frozen=True)
class TargetRow:
    target: str  # "scene:obj"
    images: int
    instances: int
    per_image: Recalls
    per_instance: Recalls
    ar: dict[str, float]


def recalls(results: list[InstanceResult] | list[ImageResult]) -> Recalls:
    """Table-1 figures of instance or image results."""
    relative = np.array([r.ad_di / r.diameter for r in results])
    detected = np.array([r.iou > DETECTION_IOU for r in results])
    return Recalls(
        ad_detected=tuple(
            float(100 * np.mean(relative[detected] < level)) if detected.any() else 0.0 for level in LEVELS
        ),
        detection=float(100 * detected.mean()) if len(results) else 0.0,
        ad_all=tuple(float(100 * np.mean(relative < level)) if len(results) else 0.0 for level in LEVELS),
    )


def target_rows(scores: Scores, targets: list[tuple[int, int]]) -> list[TargetRow]:
    rows = []
    for scene_id, obj_id in targets:
        instances = [r for r in scores.instances if r.scene_id == scene_id and r.obj_id == obj_id]
        images = [r for r in scores.images if r.scene_id == scene_id and r.obj_id == obj_id]
        if not instances:
            continue
        rows.append(
            TargetRow(
                target=f"{scene_id:02d}: {obj_id}",
                images=len(images),
                instances=len(instances),
                per_image=recalls(images),
                per_instance=recalls(instances),
                ar=average_recalls(instances),
            )
        )
    return rows


def _mean_std(values: list[float]) -> str:
    return f"{np.mean(values):.1f} (±{np.std(values):.1f})" if values else "-"


def _ar_cells(ar: dict[str, float]) -> list[str]:
    return ["-" if math.isnan(ar[k]) else f"{ar[k]:.3f}" for k in ("ar_mssd", "ar_mspd", "ar_vsd", "ar")]


def caption(scores: Scores) -> str:
    """What the numbers mean: the counts, the detection condition, the conventions."""
    lines = [
        "AD{D|I} columns: % of the *detected* (IoU > 0.4 between the silhouettes rendered at the estimated and "
        "the true pose) whose AD{D|I} is below 10/20/30% of the diameter; detection: % detected. "
        "*Per image* (the paper's count): each image showing the object counts once, judged by its best-scored "
        "estimate against the nearest instance. *Per instance* (BOP's count): every instance, estimates matched to "
        'instances best score first, each to the nearest free one; "10% of all" counts every instance.',
        f"AD{{D|I}}: {scores.convention.description} (--symmetric {scores.convention.name}). "
        f"Points: {scores.points}. Instances with visib_fract < {scores.min_visib:g} are not counted. "
        "MSSD/MSPD: the models' own symmetries (models_info.json, else found from the geometry).",
    ]
    if scores.skipped:
        lines.append(f"Skipped {len(scores.skipped)} target(s): " + "; ".join(scores.skipped) + ".")
    return "\n\n".join(lines) + "\n"


def markdown_table(rows: list[TargetRow], scores: Scores) -> str:
    """Table 1 of the paper per image and per instance, then the stricter and BOP figures."""
    header = [
        "Scene: Obj", "images", "AD{D\\|I} 10%", "20%", "30%", "detection [%]",
        "instances", "AD{D\\|I} 10%", "20%", "30%", "detection [%]", "10% of all",
        "AR_MSSD", "AR_MSPD", "AR_VSD", "AR",
    ]  # fmt: skip
    groups = "| | per image (paper) | | | | | per instance (BOP) | | | | | | BOP 2019 | | | |"
    lines = [groups, "|" + "---|" * len(header), "| " + " | ".join(header) + " |"]
    for r in rows:
        cells = [r.target, str(r.images), *[f"{v:.1f}" for v in r.per_image.ad_detected]]
        cells += [f"{r.per_image.detection:.1f}"]
        cells += [str(r.instances), *[f"{v:.1f}" for v in r.per_instance.ad_detected]]
        cells += [f"{r.per_instance.detection:.1f}", f"{r.per_instance.ad_all[0]:.1f}", *_ar_cells(r.ar)]
        lines.append("| " + " | ".join(cells) + " |")
    average = [str(sum(r.images for r in rows))]
    average += [_mean_std([r.per_image.ad_detected[k] for r in rows]) for k in range(3)]
    average += [_mean_std([r.per_image.detection for r in rows]), str(sum(r.instances for r in rows))]
    average += [_mean_std([r.per_instance.ad_detected[k] for r in rows]) for k in range(3)]
    average += [_mean_std([r.per_instance.detection for r in rows])]
    average += [_mean_std([r.per_instance.ad_all[0] for r in rows])]
    average += _ar_cells(average_recalls(scores.instances))
    lines.append("| **Average** | " + " | ".join(average) + " |")
    return "\n".join(lines) + "\n\n" + caption(scores)


def csv_table(rows: list[TargetRow]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(
        ["target", "images", "image_ad_10", "image_ad_20", "image_ad_30", "image_detection",
         "instances", "ad_10_detected", "ad_20_detected", "ad_30_detected", "detection",
         "ad_10_all", "ad_20_all", "ad_30_all", "ar_mssd", "ar_mspd", "ar_vsd", "ar"]
    )  # fmt: skip
    for r in rows:
        cells = [r.target, r.images, *[f"{v:.2f}" for v in r.per_image.ad_detected], f"{r.per_image.detection:.2f}"]
        cells += [r.instances, *[f"{v:.2f}" for v in r.per_instance.ad_detected], f"{r.per_instance.detection:.2f}"]
        cells += [f"{v:.2f}" for v in r.per_instance.ad_all]
        cells += [f"{r.ar[k]:.4f}" for k in ("ar_mssd", "ar_mspd", "ar_vsd", "ar")]
        writer.writerow(cells)
    return buffer.getvalue()


def recall_curves_png(results: list[InstanceResult], targets: list[tuple[int, int]]) -> bytes:
    """Fraction of instances with AD{D|I} below a threshold, 0 to 50% of the diameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thresholds = np.linspace(0, 0.5, 101)
    figure, axis = plt.subplots(figsize=(7, 4.5))
    for scene_id, obj_id in targets:
        chosen = [r for r in results if r.scene_id == scene_id and r.obj_id == obj_id]
        if not chosen:
            continue
        relative = np.array([r.ad_di / r.diameter for r in chosen])
        axis.plot(
            100 * thresholds,
            [100 * np.mean(relative < t) for t in thresholds],
            label=f"{scene_id:02d}: {obj_id}",
        )
    axis.set_xlabel("AD{D|I} threshold [% of diameter]")
    axis.set_ylabel("correct poses [% of instances]")
    axis.set_ylim(0, 100)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7, ncol=2)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    return buffer.getvalue()


def write_report(out: Path, scores: Scores, targets: list[tuple[int, int]], title: str) -> str:
    """table.md, table.csv, recall.png under ``out``; returns the markdown."""
    rows = target_rows(scores, targets)
    markdown = f"# {title}\n\n{scores.convention_line()}\n\n" + markdown_table(rows, scores)
    write_bytes(out / "table.md", markdown.encode())
    write_bytes(out / "table.csv", csv_table(rows).encode())
    write_bytes(out / "recall.png", recall_curves_png(scores.instances, targets))
    return markdown
