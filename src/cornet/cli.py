"""The ``cornet`` command: one entry point, one subcommand per job.

Each subcommand parses its options here and imports its heavy modules only when it runs, so
``cornet --help`` answers at once.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from cornet import __version__
from cornet.errors import CornetError

if TYPE_CHECKING:
    from cornet.pose import PoseSettings

DEFAULT_SPACING_MM = 20.0


def _load_model(path: str, scale: float | None):
    from cornet.mesh import load_mesh

    return load_mesh(path, scale=scale)


# -- corners ------------------------------------------------------------------------------
def _add_corners(sub) -> None:
    p = sub.add_parser(
        "corners",
        help="find the 3D corners of a CAD model; write them as JSON and a picture",
        description=(
            "Find the corners of a CAD model (vertices where three feature edges meet), with "
            "each corner's frame and 7 control points, and write them as JSON (schema in "
            "docs/formats.md) and, optionally, a picture of the model with apex and axes drawn."
        ),
    )
    p.add_argument("model", help="CAD file: a mesh (PLY, OBJ, STL, ...) in millimetres, or STEP (with cornet[step])")
    p.add_argument("--out", default="corners.json", help="JSON output (default: %(default)s)")
    p.add_argument("--image", help="PNG picture of the corners (default: none)")
    p.add_argument(
        "--spacing",
        type=float,
        default=DEFAULT_SPACING_MM,
        help="control-point spacing s in mm (default: %(default)s, the shipped detector's)",
    )
    p.add_argument(
        "--feature-angle",
        type=float,
        default=30.0,
        help="degrees; edges with a larger dihedral angle are feature edges (default: %(default)s)",
    )
    p.add_argument(
        "--merge-radius",
        type=float,
        help="mm; fillets, chamfers and gaps narrower than this are bridged (default: 6%% of diameter)",
    )
    p.add_argument(
        "--min-edge",
        type=float,
        help="mm; faces narrower and corners with a shorter edge are dropped (default: 3%% of the diameter)",
    )
    p.add_argument(
        "--scale",
        type=float,
        help="factor from the file's unit to mm (1000 for metres, 25.4 for inches)",
    )
    p.set_defaults(run=_run_corners)


def _run_corners(args) -> int:
    from cornet.corners import CornerSettings, corners_to_json, find_corners
    from cornet.io import write_json

    model = _load_model(args.model, args.scale)
    start = time.perf_counter()
    search = find_corners(
        model,
        CornerSettings(
            feature_angle_deg=args.feature_angle, merge_radius=args.merge_radius, min_edge_length=args.min_edge
        ),
    )
    corners = search.corners
    elapsed = time.perf_counter() - start
    settings = {
        "feature_angle_deg": args.feature_angle,
        "merge_radius": args.merge_radius,
        "min_edge_length": args.min_edge,
    }
    write_json(args.out, corners_to_json(corners, model, args.spacing, **settings))
    print(
        f"{model.name}: {len(corners)} corners ({int(corners.convex.sum())} convex, "
        f"{int((~corners.convex).sum())} concave) in {elapsed:.2f} s; "
        f"diameter {model.diameter:.1f} mm -> {args.out}"
    )
    source = "the STEP file's B-rep faces" if model.brep_faces is not None else "faces found on the mesh"
    print(f"  from {source}:")
    for line in search.census.explain():
        print(f"  {line}")
    if len(corners) == 0:
        print("warning: no corners found; CorNet needs a model with corners", file=sys.stderr)
    if args.image:
        from cornet.draw import corners_picture
        from cornet.io import write_image

        write_image(args.image, corners_picture(model, corners, args.spacing))
        print(f"picture -> {args.image}")
    return 0


# -- info ---------------------------------------------------------------------------------
def _add_info(sub) -> None:
    p = sub.add_parser(
        "info",
        help="diameter, bounding box and symmetries of CAD models, as BOP's models_info.json",
        description=(
            "Compute what BOP's models_info.json holds for each model: the exact diameter, the "
            "bounding box and, unless --no-symmetries, the rotational symmetries found from "
            "the geometry (discrete ones as 4x4 transforms, continuous ones as axis and offset)."
        ),
    )
    p.add_argument(
        "models",
        nargs="+",
        help="mesh files; obj ids come from names like obj_000006.ply, else 1, 2, ...",
    )
    p.add_argument("--out", default="models_info.json", help="output (default: %(default)s)")
    p.add_argument("--no-symmetries", action="store_true", help="skip the symmetry search")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.01,
        help="symmetry tolerance, fraction of the diameter (default: %(default)s)",
    )
    p.add_argument("--scale", type=float, help="factor from the files' unit to mm")
    p.set_defaults(run=_run_info)


def _obj_id(path: str, fallback: int) -> int:
    import re

    match = re.search(r"obj_0*(\d+)", Path(path).stem)
    return int(match.group(1)) if match else fallback


def _run_info(args) -> int:
    from dataclasses import replace

    from cornet.data.bop import write_models_info
    from cornet.symmetry import find_symmetries

    infos = {}
    for index, path in enumerate(args.models, start=1):
        model = _load_model(path, args.scale)
        info = model.info()
        line = f"{model.name}: diameter {info.diameter:.2f} mm, size {info.size_xyz.round(1).tolist()}"
        if not args.no_symmetries:
            found = find_symmetries(model, tolerance=args.tolerance)
            info = replace(info, symmetries_discrete=found.discrete, symmetries_continuous=found.continuous)
            counts = f"{len(found.discrete)} discrete, {len(found.continuous)} continuous"
            line += f", symmetries: {counts}"
        infos[_obj_id(path, index)] = info
        print(line)
    write_models_info(args.out, infos)
    print(f"-> {args.out}")
    return 0


# -- synth --------------------------------------------------------------------------------
def _id_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated object ids, got {text!r}") from None
    if any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"object ids are positive integers, got {text!r}")
    return values


def _int_range(text: str) -> tuple[int, int]:
    parts = text.split(",")
    try:
        low, high = (int(parts[0]), int(parts[-1]))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX, got {text!r}") from None
    if low < 0 or high < low:
        raise argparse.ArgumentTypeError(f"expected 0 <= MIN <= MAX, got {text!r}")
    return low, high


def _add_synth(sub) -> None:
    p = sub.add_parser(
        "synth",
        help="render synthetic scenes with corner labels as a BOP dataset",
        description=(
            "Render random scenes of CAD models on textured planes under random lights, seen by a "
            "T-LESS-like camera, and write them as a BOP dataset with corner labels "
            "(scene_corners.json, COCO keypoint style). Parallel, resumable (run the same command "
            "again), deterministic for a seed. Use --distractors and --no-corner-labels for test sets."
        ),
    )
    p.add_argument("--out", help="dataset folder (required unless --preview)")
    p.add_argument(
        "--objects",
        type=_id_list,
        default=(6, 19, 25, 27, 28),
        help="T-LESS ids of the labelled objects (default: 6,19,25,27,28, CorNet's training set)",
    )
    p.add_argument("--images", type=int, default=20000, help="number of images (default: %(default)s)")
    p.add_argument(
        "--distractors",
        type=_id_list,
        default=(),
        help="T-LESS ids placed among them, with ground truth but no corner labels",
    )
    p.add_argument(
        "--instances",
        type=_int_range,
        default=(3, 8),
        help="labelled instances per image, MIN,MAX (default: 3,8)",
    )
    p.add_argument("--distractor-instances", type=_int_range, default=(0, 3), help="MIN,MAX (default: 0,3)")
    p.add_argument(
        "--primitives",
        type=_int_range,
        default=(0, 3),
        help="corner-free shapes (cylinders, spheres, tori) per image, MIN,MAX (default: 0,3)",
    )
    p.add_argument(
        "--occlusion",
        choices=["none", "low", "medium", "high"],
        default="medium",
        help="how tightly instances are packed (default: %(default)s)",
    )
    p.add_argument(
        "--spacing",
        type=float,
        default=DEFAULT_SPACING_MM,
        help="control-point spacing s, mm (default: %(default)s)",
    )
    p.add_argument(
        "--random-parts",
        type=int,
        default=0,
        metavar="N",
        help="label N procedurally generated corner-rich parts beside --objects (never the test objects; "
        "default: none, the paper's protocol)",
    )
    p.add_argument(
        "--random-part-share",
        type=float,
        default=0.5,
        help="share of the labelled instances that are random parts (default: %(default)s)",
    )
    p.add_argument(
        "--random-part-family",
        default="machined",
        help="machined: blocks with notches, steps, pockets and bosses; moulded: trays with ribs and bosses, "
        "placed upright, whose inner corners face the camera (default: %(default)s)",
    )
    p.add_argument(
        "--photo",
        action="store_true",
        help="scenes that look like photographs: parts resting in stable poses 0.3–1.5 m away, flat print on the "
        "table (text, labels, markers, keys, grids, screens; never labelled), shadows, a camera model (noise, blur, "
        "vignetting, white balance, demosaicing, JPEG)",
    )
    p.add_argument(
        "--depth-sensor",
        default="structured-light",
        choices=["structured-light", "perfect"],
        help="the depth images written: a Primesense-like camera's (noise growing with distance, disparity "
        "steps, holes at depth edges, grazing and dark surfaces) or the renderer's perfect depth (default: "
        "%(default)s)",
    )
    p.add_argument("--no-corner-labels", action="store_true", help="skip corner labels (test sets)")
    p.add_argument("--split", default="train_synth", help="split folder name (default: %(default)s)")
    p.add_argument("--images-per-scene", type=int, default=25, help="images per scene folder (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    _add_workers(p)
    p.add_argument(
        "--models", help="folder of obj_XXXXXX.ply or obj_XX.ply models (default: the bundled T-LESS models)"
    )
    p.add_argument(
        "--preview",
        metavar="PNG",
        help="only write a contact sheet of 6 images with their labels to PNG, nothing else",
    )
    p.set_defaults(run=_run_synth)


def _add_workers(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--workers", type=int, help="processes, or Ray actors with --ray (default: 2; with --ray, the cluster's CPUs)"
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="spread the work over a Ray cluster: auto (the one this machine is in), local (start one here), "
        "or HOST:PORT; needs cornet[ray] and the paths visible on every node",
    )


def _synth_job(args):
    from cornet.synth.dataset import SynthJob
    from cornet.synth.scene import SceneSettings, photo_settings

    if args.images <= 0:
        raise CornetError(f"--images must be positive, got {args.images}")
    try:
        settings = SceneSettings(
            objects=args.objects,
            distractors=args.distractors,
            instances=args.instances,
            distractor_instances=args.distractor_instances,
            primitives=args.primitives,
            occlusion=args.occlusion,
            spacing=args.spacing,
            label_corners=not args.no_corner_labels,
            random_parts=args.random_parts,
            random_part_share=args.random_part_share,
            random_part_family=args.random_part_family,
            depth_sensor=args.depth_sensor,
        )
    except ValueError as error:  # the settings' own checks, e.g. a share outside [0, 1]
        raise CornetError(f"synth: {error}") from None
    if args.photo:
        settings = photo_settings(settings)
    return SynthJob(settings, args.images, args.seed, args.images_per_scene, args.split)


def _run_synth(args) -> int:
    from cornet.assets import TLESS_MODELS
    from cornet.synth.dataset import synthesize

    job = _synth_job(args)
    models = Path(args.models) if args.models else TLESS_MODELS
    if args.preview:
        from cornet.io import write_image
        from cornet.synth.dataset import SceneMaker
        from cornet.synth.preview import contact_sheet

        write_image(args.preview, contact_sheet(SceneMaker(job, models)))
        print(f"preview -> {args.preview}")
        return 0
    if not args.out:
        raise CornetError("synth needs --out DIR (or --preview PNG)")
    start = time.perf_counter()
    written = synthesize(args.out, job, models, workers=args.workers, ray=args.ray)
    elapsed = time.perf_counter() - start
    rate = f", {written / elapsed:.1f} images/s" if written else ""
    print(f"{args.out}: {job.images} images ({written} made now in {elapsed:.0f} s{rate})")
    return 0


# -- train / detect -----------------------------------------------------------------------
def _add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train the corner detector on a synthetic dataset, or evaluate a checkpoint",
        description=(
            "Train Faster R-CNN with the control-point branch on a dataset written by `cornet synth`. "
            "Shows progress, checkpoints RUN/last.pt every --checkpoint-every steps and on Ctrl-C, "
            "resumes with --resume, logs RUN/train_log.csv and RUN/val_log.csv, plots RUN/curves.png. "
            "RUN/detector.pt is the half-precision file to ship. With --eval-only, prints AP50, "
            "recall and control-point errors of --checkpoint on the --val sets, and a breakdown "
            "(share of positives detected, apex error, arm angle and length) by visible fraction."
        ),
    )
    p.add_argument(
        "--data",
        action="append",
        default=[],
        help="training dataset (from cornet synth); repeat it to mix several, e.g. plain and --photo scenes",
    )
    p.add_argument("--out", help="run folder, e.g. runs/NAME")
    p.add_argument(
        "--val",
        action="append",
        default=[],
        help="validation dataset (repeatable); e.g. unseen objects 7,8,20,26,29 from cornet synth",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    p.add_argument("--steps", type=int, default=40000, help="total optimisation steps (default: %(default)s)")
    p.add_argument("--batch-size", type=int, default=2, help="images per step (default: %(default)s)")
    p.add_argument("--lr", type=float, default=2e-4, help="AdamW learning rate (default: %(default)s)")
    p.add_argument(
        "--warmup-steps", type=int, default=500, help="steps of linear learning-rate warm-up (default: %(default)s)"
    )
    p.add_argument("--crop", type=int, default=448, help="square training crop, pixels (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="data order and augmentation seed (default: %(default)s)")
    p.add_argument("--checkpoint-every", type=int, default=250, help="steps between checkpoints (default: %(default)s)")
    p.add_argument("--val-every", type=int, default=2000, help="steps between validations (default: %(default)s)")
    p.add_argument("--val-images", type=int, default=150, help="images per validation set (default: %(default)s)")
    p.add_argument("--workers", type=int, default=1, help="data-loading processes (default: %(default)s)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default: %(default)s)")
    p.add_argument(
        "--backbone",
        default="efficientnet_lite0",
        choices=["efficientnet_lite0", "resnet50"],
        help="efficientnet_lite0 (ImageNet weights bundled) or resnet50 (from scratch; for a GPU)",
    )
    p.add_argument(
        "--point-head",
        default="fc",
        choices=["fc", "heatmap", "frame"],
        help="control-point branch: fc (the paper's perceptron), heatmap (soft-argmax maps) or frame (the "
        "perceptron predicting apex, 3D rotation and scale: a corner by construction) (default: %(default)s)",
    )
    p.add_argument(
        "--point-rois",
        type=int,
        default=256,
        help="positive RoIs per image that train the control points (default: %(default)s)",
    )
    p.add_argument(
        "--label-orders",
        default="cyclic",
        choices=["cyclic", "any"],
        help="relabellings the control-point loss forgives: the three cyclic ones, or all six "
        "(mirrored too; the pose search then tries all six) (default: %(default)s)",
    )
    p.add_argument(
        "--point-hypotheses",
        type=int,
        default=1,
        help="corners the fc point branch reads per RoI, each with a confidence, trained by multiple-choice "
        "learning; the most confident is given (default: %(default)s)",
    )
    p.add_argument(
        "--trainable",
        default="all",
        choices=["all", "points"],
        help="what learns: the whole detector, or the control-point branch alone on the features of "
        "--init's detector (default: %(default)s)",
    )
    p.add_argument(
        "--point-roi-source",
        default="proposals",
        choices=["proposals", "labels"],
        help="RoIs that train the control points: the positive proposals, or each label's box moved and "
        "scaled by 10%% four times (default: %(default)s)",
    )
    p.add_argument(
        "--hard-corner-weight",
        type=float,
        default=1.0,
        help="weight of the control-point loss of corners with at most one convex edge (inner corners, a "
        "step's foot), where unseen objects' errors sit; needs labels with convex_edges (default: %(default)s)",
    )
    p.add_argument("--init", help="start from this checkpoint's weights where they fit (fine-tuning)")
    p.add_argument("--eval-only", action="store_true", help="evaluate --checkpoint on the --val sets and stop")
    p.add_argument("--checkpoint", help="checkpoint for --eval-only (default: the shipped detector)")
    p.add_argument("--refiner", help="with --eval-only: a point refiner (cornet train-refiner) after the detector")
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    if args.eval_only:
        from cornet.data.corner_dataset import read_corner_samples
        from cornet.detector.checkpoint import load_model
        from cornet.detector.infer import DEFAULT_CHECKPOINT
        from cornet.detector.metrics import format_breakdown
        from cornet.detector.train import evaluate

        if not args.val:
            raise CornetError("--eval-only needs at least one --val dataset")
        checkpoint = args.checkpoint or DEFAULT_CHECKPOINT
        model, payload = load_model(checkpoint, args.device)
        orders = payload["config"].get("label_orders", "cyclic")
        print(f"{checkpoint}: step {payload.get('step', '?')}, spacing {payload['spacing']} mm, label orders {orders}")
        refiner = None
        if args.refiner:
            from cornet.detector.checkpoint import load_refiner

            refiner, refined = load_refiner(args.refiner, args.device)
            if refined["spacing"] != payload["spacing"] or refiner.config.label_orders != orders:
                raise CornetError(f"{args.refiner}: spacing or label orders differ from {checkpoint}'s")
            print(f"{args.refiner}: step {refined.get('step', '?')}, its control points mixed with the detector's")
        tables = []
        print("| set | corners | AP50 | recall | median point error (px) | p90 point error (px) |")
        print("|---|---|---|---|---|---|")
        for path in args.val:
            samples, spacing = read_corner_samples(path)
            if spacing != payload["spacing"]:
                raise CornetError(f"{path}: spacing {spacing} mm, the checkpoint's is {payload['spacing']} mm")
            result = evaluate(model, samples, args.device, args.val_images, refiner)
            f = result.figures
            print(
                f"| {Path(path).name} | {int(f['corners'])} | {f['ap50']:.3f} | {f['recall']:.3f} | "
                f"{f['point_error_median']:.2f} | {f['point_error_p90']:.2f} |"
            )
            tables.append(format_breakdown(Path(path).name, result.breakdown))
        print(
            "\nLabelled positives with a detection (score >= 0.5, apex within 8 px), under its best "
            "ordering; arm = apex -> control point in the image:"
        )
        print("\n\n".join(tables))
        return 0
    from cornet.detector.train import TrainSettings, train

    if args.refiner:
        raise CornetError("--refiner goes with --eval-only; a refiner is trained by `cornet train-refiner`")
    if not args.data or not args.out:
        raise CornetError("training needs --data and --out (or --eval-only)")
    settings = TrainSettings(
        data=args.data[0] if len(args.data) == 1 else tuple(args.data),
        out=args.out,
        val=tuple(args.val),
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        crop=(args.crop, args.crop),
        seed=args.seed,
        device=args.device,
        checkpoint_every=args.checkpoint_every,
        val_every=args.val_every,
        val_images=args.val_images,
        workers=args.workers,
        threads=args.threads,
        backbone=args.backbone,
        pretrained=args.backbone == "efficientnet_lite0",
        point_head=args.point_head,
        point_rois_per_image=args.point_rois,
        label_orders=args.label_orders,
        init=args.init or "",
        point_hypotheses=args.point_hypotheses,
        trainable=args.trainable,
        point_roi_source=args.point_roi_source,
        hard_corner_weight=args.hard_corner_weight,
    )
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise CornetError("--device cuda: no CUDA device is available here")
    train(settings, resume=args.resume)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 wrote the run folder
        print(f"{args.out}: checkpoints last.pt (resume) and detector.pt (ship); curves.png")
    return 0


def _add_train_refiner(sub) -> None:
    p = sub.add_parser(
        "train-refiner",
        help="train the point refiner: control points read again from a patch around each detected apex",
        description=(
            "Train the second stage of the control points (cornet.detector.refiner) on apex-centred, "
            "freely turned patches of a dataset written by `cornet synth`. Resumable (--resume), logs "
            "RUN/train_log.csv and RUN/val_log.csv (7-point error and arm angle on the --val sets); "
            "RUN/refiner.pt is the file to pass as --refiner."
        ),
    )
    p.add_argument("--data", required=True, help="training dataset (from cornet synth)")
    p.add_argument("--out", required=True, help="run folder, e.g. runs/NAME")
    p.add_argument("--val", action="append", default=[], help="validation dataset (repeatable)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    p.add_argument("--head", choices=["fc", "heatmap"], default="fc",
                   help="fc: fully connected layers on the flattened features; heatmap: one map per point at "
                   "stride 4, soft-argmax (default: %(default)s)")  # fmt: skip
    for name, value, help_text in _REFINER_OPTIONS:
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value,
                       help=f"{help_text} (default: %(default)s)")  # fmt: skip
    p.set_defaults(run=_run_train_refiner)


# RefinerTrainSettings' fields the command line sets, with their defaults (written out, as for
# `cornet train`, so that parsing the command line does not import torch).
_REFINER_OPTIONS = (
    ("steps", 20000, "total optimisation steps"),
    ("images_per_step", 4, "images whose patches make a step"),
    ("patches_per_image", 12, "labelled corners taken from each image"),
    ("lr", 5e-4, "AdamW learning rate"),
    ("apex_jitter_px", 3.0, "σ of the apex noise the patches are centred with, px"),
    ("apex_weight", 1.0, "the apex's weight in the loss, each other point's 1"),
    ("seed", 0, "data order and augmentation seed"),
    ("checkpoint_every", 250, "steps between checkpoints"),
    ("val_every", 1000, "steps between validations"),
    ("val_images", 30, "images per validation set"),
    ("workers", 1, "data-loading processes"),
    ("threads", 2, "torch CPU threads"),
)


def _run_train_refiner(args) -> int:
    from cornet.detector.refiner_train import RefinerTrainSettings, train_refiner

    options = {name: getattr(args, name) for name, _, _ in _REFINER_OPTIONS}
    settings = RefinerTrainSettings(data=args.data, out=args.out, val=tuple(args.val), device=args.device,
                                    head=args.head, **options)  # fmt: skip
    train_refiner(settings, resume=args.resume)
    print(f"{args.out}: checkpoints last.pt (resume) and refiner.pt (--refiner)")
    return 0


def _add_refiner(p) -> None:
    p.add_argument(
        "--refiner",
        help="point refiner checkpoint (cornet train-refiner): each detection's control points read again "
        "from a patch around its apex and averaged with the detector's (default: none)",
    )


def _add_scales(p) -> None:
    p.add_argument(
        "--scales",
        default="1",
        help="the detector on an image pyramid: comma-separated resize factors, e.g. 1,0.5 (0.5 reads near parts "
        "at half size, 2 far ones at twice); detections merged in the full image (default: %(default)s)",
    )


def _add_runtime(p) -> None:
    p.add_argument(
        "--runtime",
        choices=["torch", "onnx"],
        default="torch",
        help="run the detector with torch, or its ONNX graph with onnxruntime (cornet[onnx]; --checkpoint "
        "may then be an .onnx file, a .pt is exported once to the cache) (default: %(default)s)",
    )


def _add_export(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export the corner detector as one ONNX graph",
        description=(
            "Write the whole detector (backbone, RPN, RoI heads, control-point branch, NMS) as one ONNX "
            "graph taking an RGB image of any size, for onnxruntime (pip install 'cornet[onnx]'); run it "
            "with --runtime onnx --checkpoint FILE.onnx."
        ),
    )
    p.add_argument("--onnx", required=True, help="ONNX file to write")
    p.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    p.set_defaults(run=_run_export)


def _run_export(args) -> int:
    from cornet.detector.infer import DEFAULT_CHECKPOINT
    from cornet.detector.onnx_graph import export_onnx

    checkpoint = args.checkpoint or DEFAULT_CHECKPOINT
    path = export_onnx(checkpoint, args.onnx)
    print(f"{checkpoint} -> {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    return 0


def _add_detect(sub) -> None:
    p = sub.add_parser(
        "detect",
        help="detect generic corners in an image with a trained detector",
        description="Run the corner detector on an RGB image; write the detections as JSON and an overlay.",
    )
    p.add_argument("image", help="RGB image (PNG, JPEG)")
    p.add_argument("--out", default="detections.json", help="JSON output (default: %(default)s)")
    p.add_argument("--image", dest="overlay", help="overlay PNG with boxes and control points")
    p.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    p.add_argument("--score", type=float, default=0.3, help="minimum score (default: %(default)s)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    _add_runtime(p)
    _add_refiner(p)
    _add_scales(p)
    p.set_defaults(run=_run_detect)


def _run_detect(args) -> int:
    from cornet.detector.infer import Detector, parse_scales
    from cornet.io import read_image, write_json

    image = read_image(args.image)
    detector = Detector(args.checkpoint, args.device, score_threshold=args.score, runtime=args.runtime,
                        refiner=args.refiner, scales=parse_scales(args.scales))  # fmt: skip
    start = time.perf_counter()
    detections = detector.detect(image)
    elapsed = time.perf_counter() - start
    header = {"image": args.image, "spacing": detector.spacing, "label_orders": detector.label_orders}
    write_json(args.out, {**header, **detections.to_json()})
    print(f"{args.image}: {len(detections)} corners in {elapsed:.2f} s -> {args.out}")
    if args.overlay:
        from cornet.draw import draw_detections
        from cornet.io import write_image

        write_image(args.overlay, draw_detections(image, detections))
        print(f"overlay -> {args.overlay}")
    return 0


# -- estimate -----------------------------------------------------------------------------
def _add_estimate(sub) -> None:
    p = sub.add_parser(
        "estimate",
        help="estimate the 6D poses of a CAD model in an image",
        description=(
            "Find a new object in an image from its CAD model alone: detect corners (shipped "
            "detector, or --detections), match them with the model's 3D corners, refine, score "
            "against the image gradients. Writes the poses as JSON (R row-major, t in mm, score, "
            "confidence, inliers) and an overlay of the best pose."
        ),
    )
    p.add_argument("--model", required=True, help="CAD mesh in mm (PLY, OBJ, STL)")
    p.add_argument("--image", required=True, help="RGB image")
    p.add_argument(
        "--camera", required=True, help='camera JSON: {"cam_K": [9 numbers]} (BOP), {"K": 3x3} or fx/fy/cx/cy'
    )
    p.add_argument("--detections", help="detections JSON from `cornet detect` (default: run the detector)")
    p.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    p.add_argument("--out", default="poses.json", help="JSON output (default: %(default)s)")
    p.add_argument("--overlay", help="overlay PNG: the best pose outlined, with its score and confidence")
    p.add_argument("--overlay-all", action="store_true", help="draw the other returned poses too, faint")
    p.add_argument("--max-poses", type=int, default=5, help="poses to keep, best first (default: %(default)s)")
    p.add_argument(
        "--corner-noise",
        nargs=2,
        type=float,
        metavar=("APEX", "OTHER"),
        help="the detected corners' noise, σ in pixels of the apexes and of the other control points, "
        "as `cornet train --eval-only` measured it (median / 1.177); precise corners then hold the pose "
        "where the image's edges would let it drift (default: the detections file's corner_noise_px, "
        "else the shipped detector's 3.5 9.7)",
    )
    p.add_argument(
        "--refine-top",
        type=int,
        metavar="N",
        help="best-ranked poses refined against the image's edges (default: 36, PoseSettings.image_refine_top; "
        "fewer are faster and find fewer, 0 none)",
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="the search's smaller budgets (PoseSettings.fast: 12 poses refined against the image in one pass, "
        "32 scored, 256 clusters refined, no mirrored search): several times faster, finds fewer among false "
        "detections",
    )
    p.add_argument(
        "--score-exponent",
        type=float,
        metavar="G",
        help="weigh each detection by its score ** G: a detection the detector doubts must fit closer (default: "
        "0, scores ignored; 1 found 47%% of an unseen object alone in a clean scene against 43%%, and fewer "
        "objects in clutter)",
    )
    p.add_argument(
        "--mirrored-search",
        action=argparse.BooleanOptionalAction,
        help="search a second time with the mirrored relabellings of the detections tried too, and merge the two "
        "searches' poses by confidence: finds more where the detector reads corners in a mirrored order, at about "
        "twice the search's time (default: on, PoseSettings.mirrored_search, off with --fast; no effect for a "
        "detector trained on all six orders)",
    )
    p.add_argument(
        "--stop-when-clear",
        action=argparse.BooleanOptionalAction,
        help="run the search of --fast's budgets first and stop where its best pose is clear (confidence at least "
        "PoseSettings.clear_confidence and clear_min_inliers inliers, right 95%% of the time or more on validation "
        "scenes: bench/early_stop.py); "
        "--no-stop-when-clear runs every search (default: on, PoseSettings.stop_when_clear)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        metavar="SECONDS",
        help="seconds for the pose search: when they run out, the search returns its best poses so far and "
        "says so (default: none)",
    )
    p.add_argument(
        "--image-overrules-corners-by",
        metavar="MARGIN",
        help="a refinement against the image whose gradient score beats its start's by more than this is kept "
        "whatever the detected corners say; `none`: the corners always decide, for a detector whose corners are "
        "precise (default: 0.2, ImageRefineSettings.image_overrules_corners_by)",
    )
    p.add_argument(
        "--depth",
        metavar="PNG",
        help="the depth image registered to --image (a 16-bit PNG as BOP stores it): the poses are then aligned "
        "to it by ICP and ranked by how well they agree with it",
    )
    p.add_argument(
        "--depth-scale",
        type=float,
        metavar="MM_PER_UNIT",
        help="millimetres per unit of the depth PNG (BOP's depth_scale; default: the --camera file's depth_scale, "
        "else 1: a PNG in mm)",
    )
    p.add_argument("--scale", type=float, help="factor from the model file's unit to mm")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    _add_runtime(p)
    _add_refiner(p)
    _add_scales(p)
    p.set_defaults(run=_run_estimate)


def _corner_noise(values, where: str) -> tuple[float, float]:
    """(apex σ, other σ) pixels from two numbers, or a clear error naming ``where``."""
    try:
        apex, other = (float(v) for v in values)
    except (TypeError, ValueError):
        message = f"{where}: corner noise must be two numbers (apex σ, other σ; pixels), got {values!r}"
        raise CornetError(message) from None
    if not (math.isfinite(apex) and math.isfinite(other) and apex > 0 and other > 0):
        raise CornetError(f"{where}: corner noise must be two positive numbers of pixels, got {apex}, {other}")
    return apex, other


def estimate_settings(args, detections_file: dict | None, detector) -> PoseSettings:
    """The pose search's settings for ``cornet estimate``: the detector's (or the detections
    file's) spacing and label orders, its corners' noise (``--corner-noise`` first, then the
    file's ``corner_noise_px``), ``--max-poses``, ``--fast`` then ``--refine-top``, ``--score-exponent``,
    ``--mirrored-search``, ``--stop-when-clear``, ``--time-budget``, ``--image-overrules-corners-by``."""
    from dataclasses import replace

    from cornet.corners import LABEL_ORDERS
    from cornet.pose import PoseSettings

    noise = None
    if detections_file is not None:
        orders = detections_file.get("label_orders", "cyclic")
        if orders not in LABEL_ORDERS:
            raise CornetError(f"{args.detections}: label_orders must be one of {tuple(LABEL_ORDERS)}, got {orders!r}")
        spacing = float(detections_file.get("spacing", DEFAULT_SPACING_MM))
        settings = PoseSettings(spacing=spacing, label_orders=orders)
        if "corner_noise_px" in detections_file:
            noise = _corner_noise(detections_file["corner_noise_px"], f"{args.detections}: corner_noise_px")
    else:
        settings = PoseSettings.for_detector(detector)
    if args.corner_noise is not None:
        noise = _corner_noise(args.corner_noise, "--corner-noise")
    if noise is not None:
        settings = replace(settings, image_refine=replace(settings.image_refine, corner_noise_px=noise))
    if args.fast:
        settings = settings.fast()
    if args.refine_top is not None:
        if args.refine_top < 0:
            raise CornetError(f"--refine-top: a count of poses cannot be negative, got {args.refine_top}")
        settings = replace(settings, image_refine_top=args.refine_top)
    if args.score_exponent is not None:
        settings = _checked_replace(settings, "--score-exponent", score_exponent=args.score_exponent)
    if args.mirrored_search is not None:
        settings = replace(settings, mirrored_search=args.mirrored_search)
    if args.stop_when_clear is not None:
        settings = replace(settings, stop_when_clear=args.stop_when_clear)
    if args.time_budget is not None:
        settings = _checked_replace(settings, "--time-budget", time_budget=args.time_budget)
    if args.image_overrules_corners_by is not None:
        margin = _overrule_margin(args.image_overrules_corners_by)
        overruling = _checked_replace(settings.image_refine, "--image-overrules-corners-by",
                                      image_overrules_corners_by=margin)  # fmt: skip
        settings = replace(settings, image_refine=overruling)
    return replace(settings, max_results=args.max_poses)


def _checked_replace(settings, option: str, **changes):
    """``replace(settings, **changes)``; the settings' own check of a value, if it fails, as an
    error that names the command-line ``option`` the value came from."""
    from dataclasses import replace

    try:
        return replace(settings, **changes)
    except CornetError as error:
        raise CornetError(f"{option}: {error}") from None


def _estimate_depth(args, camera):
    """``--depth`` read in mm (``--depth-scale``, else the camera file's depth_scale, else 1),
    or None without it."""
    if args.depth is None:
        if args.depth_scale is not None:
            raise CornetError("--depth-scale goes with --depth, the depth image it scales")
        return None
    from cornet.data.bop import read_depth_scale
    from cornet.depth import read_depth

    scale = args.depth_scale if args.depth_scale is not None else read_depth_scale(args.camera)
    return read_depth(args.depth, camera, scale)


def _overrule_margin(text: str) -> float | None:
    """``--image-overrules-corners-by``: a number (ImageRefineSettings checks its range), or `none`."""
    if text.strip().lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise CornetError(f"--image-overrules-corners-by: a score margin (0 or more) or `none`, got {text!r}") from None


def _run_estimate(args) -> int:
    from cornet.data.bop import read_camera_file
    from cornet.detector.infer import Detections, Detector, parse_scales
    from cornet.io import read_image, read_json, write_json
    from cornet.pipeline import Target, run_image

    image = read_image(args.image)
    camera = read_camera_file(args.camera, image.shape[1], image.shape[0])
    depth = _estimate_depth(args, camera)  # a bad depth image refused before the detector loads
    model = _load_model(args.model, args.scale)
    target = Target.from_model(1, model)
    if len(target.corners) == 0:
        raise CornetError(f"{args.model}: the model has no corners; CorNet needs objects with 3D corners")
    detector, detections, data = None, None, None
    if args.detections:
        data = read_json(args.detections, "detections file")
        detections = Detections.from_json(data, args.detections)
    else:
        detector = Detector(args.checkpoint, args.device, runtime=args.runtime, refiner=args.refiner,
                            scales=parse_scales(args.scales))  # fmt: skip
    settings = estimate_settings(args, data, detector)
    result = run_image(image, camera, [target], detector, detections, settings, depth=depth)
    poses, stages = result.poses[1], result.stages[1]
    write_json(
        args.out,
        {
            "model": args.model,
            "image": args.image,
            "seconds": {
                "detection": round(result.detection_seconds, 3),
                "pose": round(result.pose_seconds[1], 3),
            },
            "search": {"searches": stages.searches, "stopped": stages.stop},
            "poses": [
                {
                    "R": p.pose.R.ravel().round(8).tolist(),
                    "t": p.pose.t.round(4).tolist(),
                    "score": round(p.score, 5),
                    "separation": round(p.separation, 5),
                    "confidence": round(p.confidence, 5),
                    "inliers": p.inliers,
                    **({"depth_agreement": round(p.depth_agreement, 5)} if p.depth_agreement is not None else {}),
                }
                for p in poses
            ],
        },
    )
    print(
        f"{args.image}: {len(result.detections)} corners detected, {len(poses)} poses "
        f"(best score {poses[0].score:.3f}, {poses[0].inliers} inliers)"
        if poses
        else f"{args.image}: {len(result.detections)} corners detected, no pose found"
    )
    searched = f" ({stages.searches} search{'es' if stages.searches > 1 else ''}"
    searched += ": its best pose was clear)" if stages.stop == "clear" else ")"
    print(f"detection {result.detection_seconds:.2f} s, pose {result.pose_seconds[1]:.2f} s{searched} -> {args.out}")
    if stages.stop == "time budget":
        print(f"the time budget of {settings.time_budget:g} s ran out: these are the best poses found before it did")
    if args.overlay:
        from cornet.draw import draw_estimates
        from cornet.io import write_image

        canvas = draw_estimates(image, model, camera, poses, result.detections, others=args.overlay_all)
        write_image(args.overlay, canvas)
        print(f"overlay -> {args.overlay}")
    return 0


# -- eval ---------------------------------------------------------------------------------
def _add_eval(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="run cornet on a BOP dataset (e.g. T-LESS) and report the paper's and BOP's metrics",
        description=(
            "Run detection and pose estimation on the images of each SCENE:OBJ target of a BOP "
            "dataset (parallel, resumable: run it again to continue), write a BOP results CSV, "
            "and score it: the paper's Table 1 (AD{D|I} at 10/20/30% of the diameter, detection "
            "rate at IoU > 0.4, per image and per instance), BOP 2019 AR (MSSD, MSPD, VSD when depth "
            "exists), recall curves and overlays. With --results, score any method's BOP CSV the same "
            "way. AD{D|I} follows the BOP toolkit's conventions by default (on T-LESS every object "
            "is scored with ADI; the points are the vertices of models_eval/); the report states them "
            "in its first line. The dataset is known by its folder's name: a T-LESS copy in a folder "
            "not called tless is scored as an unknown dataset (ADI only for objects with symmetries) "
            "unless --dataset-name tless says what it is."
        ),
    )
    p.add_argument("--dataset", required=True, help="BOP dataset folder (e.g. a T-LESS download)")
    p.add_argument("--split", default="test_primesense", help="split folder (default: %(default)s)")
    p.add_argument(
        "--targets",
        help="SCENE:OBJ pairs, e.g. 2:7,3:8 (default: the paper's 12 T-LESS targets; "
        "with --results, every pair in the CSV)",
    )
    p.add_argument(
        "--results",
        help="score this BOP results CSV instead of running cornet (rows outside --targets are ignored; "
        "on a dataset with test_targets_bop19.json, only its images are scored unless --all-images)",
    )
    p.add_argument("--all-images", action="store_true", help="with --results: score every image of each target")
    p.add_argument(
        "--symmetric",
        help="objects scored with ADI in AD{D|I}: bop (the BOP toolkit's list for the dataset), auto (objects "
        "with symmetries), none (ADD for all) or ids such as 1,5,26 (default: bop for a dataset the toolkit "
        "knows, else auto)",
    )
    p.add_argument(
        "--dataset-name",
        help="the BOP name of the dataset, e.g. tless, lmo, ycbv, which picks the AD{D|I} convention (default: the "
        "dataset folder's name; a folder the BOP toolkit does not know gets ADI only for objects with symmetries)",
    )
    p.add_argument(
        "--points",
        choices=("vertices", "sampled"),
        default="vertices",
        help="points of ADD/ADI/MSSD/MSPD: the evaluation models' vertices, as BOP takes them, or 2000 "
        "points sampled over the surface (default: %(default)s)",
    )
    p.add_argument("--out", default="results", help="output folder (default: %(default)s)")
    p.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    p.add_argument("--max-images", type=int, help="at most this many images per target, evenly spaced")
    p.add_argument(
        "--jitter-px",
        type=float,
        help="move every detected control point by Gaussian noise of this sigma (pixels, e.g. 0.01) before "
        "the search: how much the figures move under a change too small to matter (a run of its own: "
        "another --out)",
    )
    p.add_argument("--jitter-seed", type=int, default=1, help="seed of --jitter-px's noise (default: %(default)s)")
    p.add_argument(
        "--mirrored-search",
        action=argparse.BooleanOptionalAction,
        help="the pose search with a second search of the detections' mirrored orders beside it (see cornet estimate "
        "--help; default: on, PoseSettings.mirrored_search): a run of its own, another --out",
    )
    p.add_argument(
        "--stop-when-clear",
        action=argparse.BooleanOptionalAction,
        help="the pose search stops after its cheap first search where that one's best pose is clear (see cornet "
        "estimate --help; default: on, PoseSettings.stop_when_clear): a run of its own, another --out",
    )
    p.add_argument(
        "--depth",
        action="store_true",
        help="align each pose to the split's depth images by ICP and rank by the agreement with them (RGB-D; off by "
        "default, even where the split has depth/, since the paper's protocol and its table are of colour alone): "
        "a run of its own, another --out",
    )
    _add_workers(p)
    p.add_argument("--overlays", type=int, default=3, help="overlay images per target (default: %(default)s)")
    p.add_argument("--min-visib", type=float, default=0.1, help="skip instances less visible (default: %(default)s)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    _add_runtime(p)
    _add_refiner(p)
    _add_scales(p)
    p.set_defaults(run=_run_eval)


def _run_eval(args) -> int:
    import numpy as np

    from cornet.data.bop import BopDataset
    from cornet.detector.infer import parse_scales
    from cornet.eval.bop_results import read_results, write_results
    from cornet.eval.report import write_report
    from cornet.eval.run import (
        PAPER_TARGETS,
        DetectionJitter,
        estimates_of,
        evaluated_images,
        image_tasks,
        parse_targets,
        run_evaluation,
    )
    from cornet.eval.score import bop19_images, score_estimates

    out = Path(args.out)
    dataset = BopDataset(args.dataset, args.split)
    if args.results:
        estimates = read_results(args.results)
        targets = parse_targets(args.targets) if args.targets else sorted({(e.scene_id, e.obj_id) for e in estimates})
        images = None if args.all_images else bop19_images(dataset)
        title = f"{Path(args.results).name} on {dataset.root.name}/{args.split}"
        wanted = set(targets)
        ignored = sum((e.scene_id, e.obj_id) not in wanted for e in estimates)
        if ignored:
            print(f"{ignored} of {len(estimates)} rows of {args.results} are outside --targets and not scored")
        if images is not None:
            print(f"scoring the images of {dataset.root / 'test_targets_bop19.json'} (--all-images: every image)")
    else:
        targets = parse_targets(args.targets) if args.targets else list(PAPER_TARGETS)
        tasks = image_tasks(dataset, targets, args.max_images)
        jitter = None
        if args.jitter_px is not None:
            if not args.jitter_px > 0:
                raise CornetError(f"--jitter-px must be a positive number of pixels. Got {args.jitter_px}")
            jitter = DetectionJitter(args.jitter_px, args.jitter_seed)
        entries = run_evaluation(
            dataset, tasks, out, args.checkpoint, args.workers, args.device, runtime=args.runtime, ray=args.ray,
            refiner=args.refiner, jitter=jitter, mirrored_search=args.mirrored_search,
            scales=parse_scales(args.scales), depth=args.depth, stop_when_clear=args.stop_when_clear,
        )
        estimates = estimates_of(entries)
        csv_path = write_results(out / f"cornet_{dataset.root.name}-{args.split}.csv", estimates)
        print(f"BOP results -> {csv_path}")
        images = evaluated_images(tasks)
        title = f"cornet on {dataset.root.name}/{args.split}" + (", with depth (RGB-D)" if args.depth else "")
        seconds = [e["time"] for e in entries]
        detection = [e["detection_seconds"] for e in entries]
        print(
            f"{len(entries)} images: {np.mean(detection):.2f} s detection + "
            f"{np.mean(seconds) - np.mean(detection):.2f} s poses per image (mean)"
        )
    scores = score_estimates(
        dataset, estimates, targets, images, min_visib=args.min_visib, symmetric=args.symmetric,
        dataset_name=args.dataset_name, points=args.points,
    )  # fmt: skip
    if scores.skipped:
        print(f"skipped {len(scores.skipped)} target(s): " + "; ".join(scores.skipped))
    markdown = write_report(out, scores, targets, title)
    _write_overlays(out / "overlays", dataset, estimates, scores.instances, targets, args.overlays)
    print(markdown)
    print(f"report -> {out / 'table.md'}, {out / 'table.csv'}, {out / 'recall.png'}, {out / 'overlays'}/")
    return 0


def _write_overlays(folder: Path, dataset, estimates, results, targets, per_target: int) -> None:
    from cornet.draw import ESTIMATE_COLOR, GT_COLOR, draw_pose, label
    from cornet.io import write_image

    best = {}
    for e in sorted(estimates, key=lambda e: e.score):
        best[(e.scene_id, e.im_id, e.obj_id)] = e
    for scene_id, obj_id in targets:
        chosen = [r for r in results if r.scene_id == scene_id and r.obj_id == obj_id]
        for r in chosen[:: max(1, len(chosen) // max(per_target, 1))][:per_target]:
            record = dataset.image(scene_id, r.im_id)
            model = dataset.model(obj_id)
            canvas = record.rgb()
            draw_pose(canvas, model, record.gts[r.gt_index].pose, record.camera, GT_COLOR)
            estimate = best.get((scene_id, r.im_id, obj_id))
            if estimate is not None:
                draw_pose(canvas, model, estimate.pose, record.camera, ESTIMATE_COLOR)
            share = 100 * r.ad_di / r.diameter
            verdict = "correct" if share < 10 else "wrong"
            text = f"obj {obj_id}: AD{{D|I}} {share:.1f}% of diameter ({verdict} at 10%), IoU {r.iou:.2f}"
            label(canvas, text if r.found else f"obj {obj_id}: no estimate", (8, 20))
            write_image(folder / f"{scene_id:06d}_{r.im_id:06d}_obj{obj_id:06d}.png", canvas)


# -- demo ---------------------------------------------------------------------------------
def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole pipeline on a built-in synthetic scene and report errors",
        description=(
            "Make a synthetic scene of T-LESS objects 7, 8, 20, 26, 29 (never used in training) "
            "among training objects and clutter, detect corners with the shipped detector, "
            "estimate each object's pose, and write scene.png, overlay.png (each estimate's outline in "
            "its own colour with its error, the truth white, detected corners as dots) and poses.json; "
            "print each object's AD{D|I} error, "
            "detection IoU and time."
        ),
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=int, default=3, help="scene seed (default: %(default)s)")
    p.add_argument("--scale", type=float, default=1.0, help="image scale, 1 = T-LESS 720x540 (default: %(default)s)")
    p.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    p.set_defaults(run=_run_demo)


def _run_demo(args) -> int:
    from cornet.demo import run_demo

    run_demo(args.out, seed=args.seed, image_scale=args.scale, checkpoint=args.checkpoint)
    return 0


# -- entry point ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cornet",
        description=(
            "Detect industrial objects in colour images and estimate their 6D pose from their "
            "CAD model alone, through generic 3D corners (CorNet)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"cornet {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


_SUBCOMMANDS = [
    _add_corners,
    _add_info,
    _add_synth,
    _add_train,
    _add_train_refiner,
    _add_detect,
    _add_export,
    _add_estimate,
    _add_eval,
    _add_demo,
]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "run"):
        parser.print_help()
        return 2
    try:
        return int(args.run(args) or 0)
    except CornetError as error:
        print(f"cornet: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cornet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
