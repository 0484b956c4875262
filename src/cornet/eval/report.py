"""Reports: the paper's Table 1 per (scene, object) target, BOP average recalls, recall
curves, as markdown, CSV and PNG.

Columns follow Table 1 of the paper: AD{D|I} at 10, 20, 30% of the diameter (ADI for
symmetric objects), computed over the instances *detected* (IoU > 0.4 between the
silhouettes rendered at the estimated and true poses), as the paper evaluates "on images
where the object of interest has been detected"; then the detection rate. Stricter figures
over all instances, and BOP's AR, follow.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cornet.eval.score import InstanceResult, average_recalls
from cornet.io import write_bytes

DETECTION_IOU = 0.4
LEVELS = (0.1, 0.2, 0.3)


@dataclass(frozen=True)
class TargetRow:
    target: str  # "scene:obj"
    instances: int
    ad_detected: tuple[float, float, float]  # % at 10/20/30 % of the diameter, of detected
    detection: float  # %
    ad_all: tuple[float, float, float]  # % of all instances
    ar: dict[str, float]


def target_rows(results: list[InstanceResult], targets: list[tuple[int, int]]) -> list[TargetRow]:
    rows = []
    for scene_id, obj_id in targets:
        chosen = [r for r in results if r.scene_id == scene_id and r.obj_id == obj_id]
        if not chosen:
            continue
        detected = [r for r in chosen if r.iou > DETECTION_IOU]
        relative = np.array([r.ad_di / r.diameter for r in chosen])
        relative_detected = np.array([r.ad_di / r.diameter for r in detected])
        rows.append(
            TargetRow(
                target=f"{scene_id:02d}: {obj_id}",
                instances=len(chosen),
                ad_detected=tuple(
                    float(100 * np.mean(relative_detected < level)) if len(detected) else 0.0 for level in LEVELS
                ),
                detection=100.0 * len(detected) / len(chosen),
                ad_all=tuple(float(100 * np.mean(relative < level)) for level in LEVELS),
                ar=average_recalls(chosen),
            )
        )
    return rows


def _mean_std(values: list[float]) -> str:
    return f"{np.mean(values):.1f} (±{np.std(values):.1f})" if values else "-"


def _ar_cells(ar: dict[str, float]) -> list[str]:
    return ["-" if math.isnan(ar[k]) else f"{ar[k]:.3f}" for k in ("ar_mssd", "ar_mspd", "ar_vsd", "ar")]


def markdown_table(rows: list[TargetRow], results: list[InstanceResult]) -> str:
    """Table 1 of the paper, then the stricter and BOP figures."""
    header = [
        "Scene: Obj", "AD{D\\|I} 10%", "AD{D\\|I} 20%", "AD{D\\|I} 30%", "detection [%]", "instances",
        "AD{D\\|I} 10% of all", "AR_MSSD", "AR_MSPD", "AR_VSD", "AR",
    ]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        cells = [r.target, *[f"{v:.1f}" for v in r.ad_detected], f"{r.detection:.1f}", str(r.instances)]
        cells += [f"{r.ad_all[0]:.1f}", *_ar_cells(r.ar)]
        lines.append("| " + " | ".join(cells) + " |")
    average = [_mean_std([r.ad_detected[k] for r in rows]) for k in range(3)]
    average += [_mean_std([r.detection for r in rows]), str(sum(r.instances for r in rows))]
    average += [_mean_std([r.ad_all[0] for r in rows]), *_ar_cells(average_recalls(results))]
    lines.append("| **Average** | " + " | ".join(average) + " |")
    return "\n".join(lines) + "\n"


def csv_table(rows: list[TargetRow]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(
        ["target", "instances", "ad_10_detected", "ad_20_detected", "ad_30_detected", "detection",
         "ad_10_all", "ad_20_all", "ad_30_all", "ar_mssd", "ar_mspd", "ar_vsd", "ar"]
    )  # fmt: skip
    for r in rows:
        cells = [r.target, r.instances, *[f"{v:.2f}" for v in r.ad_detected], f"{r.detection:.2f}"]
        cells += [f"{v:.2f}" for v in r.ad_all]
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


def write_report(out: Path, results: list[InstanceResult], targets: list[tuple[int, int]], title: str) -> str:
    """table.md, table.csv, recall.png under ``out``; returns the markdown."""
    rows = target_rows(results, targets)
    markdown = f"# {title}\n\n" + markdown_table(rows, results)
    write_bytes(out / "table.md", markdown.encode())
    write_bytes(out / "table.csv", csv_table(rows).encode())
    write_bytes(out / "recall.png", recall_curves_png(results, targets))
    return markdown
