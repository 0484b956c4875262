"""The corner detector: encode/decode, losses that fall, checkpoints, the dataset loader."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import PurePosixPath

import numpy as np
import pytest
import torch
from conftest import kill_part_way_and_resume

from cornet.corners import LABEL_ORDERS, MIRRORED, PERMUTATIONS
from cornet.data.corner_dataset import (
    CornerTrainingSet,
    collate,
    crop_corners,
    read_corner_samples,
    read_training_samples,
)
from cornet.detector.checkpoint import CheckpointError, load_model, read_checkpoint, save_checkpoint
from cornet.detector.model import (
    CONFIDENCE_WEIGHT,
    OTHER_READINGS_SHARE,
    ControlPointHead,
    DetectorConfig,
    FramePointHead,
    HeatmapPointHead,
    build_model,
    control_point_loss,
    decode_points,
    encode_points,
    grow_boxes,
    jittered_boxes,
    multiple_choice_loss,
    rotation_from_6d,
)
from cornet.detector.train import TrainSettings, _initialise_from, append_csv, evaluate, train
from cornet.errors import CornetError
from cornet.io import InputError

TINY = DetectorConfig(fpn_channels=32, head_hidden=128, point_hidden=64, anchor_sizes=(24, 48, 96, 192))


def test_control_point_codes_decode_to_the_same_image_points():
    rng = np.random.default_rng(0)
    boxes = torch.tensor(
        np.sort(rng.uniform(0, 700, (20, 2, 2)), axis=1).reshape(20, 4)[:, [0, 2, 1, 3]], dtype=torch.float64
    )
    boxes = torch.stack([boxes[:, 0], boxes[:, 2], boxes[:, 1], boxes[:, 3]], dim=1)  # x0 y0 x1 y1
    boxes[:, 2:] = boxes[:, :2] + torch.rand(20, 2, dtype=torch.float64) * 200 + 5
    points = torch.tensor(rng.uniform(-50, 750, (20, 7, 2)))
    codes = encode_points(points, boxes)
    assert torch.allclose(decode_points(codes, boxes), points, atol=1e-9)
    # The box's own corners encode to ±0.5.
    corners = torch.stack([boxes[:, :2], boxes[:, 2:]], dim=1).repeat(1, 4, 1)[:, :7]
    assert torch.allclose(encode_points(corners, boxes).abs(), torch.full((20, 7, 2), 0.5, dtype=torch.float64))


@pytest.mark.parametrize(
    "point_head, hypotheses, rois",
    [("fc", 1, "proposals"), ("heatmap", 1, "proposals"), ("frame", 1, "proposals"), ("fc", 3, "labels")],
)
def test_losses_are_finite_and_fall_when_overfitting_one_image(tiny_dataset, point_head, hypotheses, rois):
    torch.manual_seed(0)
    samples, _ = read_corner_samples(tiny_dataset)
    sample = max(samples, key=lambda s: len(s.boxes))
    dataset = CornerTrainingSet([sample], crop=(288, 288), seed=0, augment=False)
    images, targets = collate([dataset[0]])
    assert len(targets[0]["boxes"]) > 0
    config = dataclasses.replace(TINY, point_head=point_head, point_hypotheses=hypotheses, point_roi_source=rois)
    model = build_model(config)
    model.train()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    history = []
    for _ in range(20):
        losses = model(images, targets)
        assert set(losses) == {
            "loss_objectness",
            "loss_rpn_box_reg",
            "loss_classifier",
            "loss_box_reg",
            "loss_points",
        }
        total = sum(losses.values())
        assert torch.isfinite(total)
        history.append({k: float(v) for k, v in losses.items()})
        optimizer.zero_grad()
        total.backward()
        optimizer.step()

    def mean(steps, key=None):
        return np.mean([h[key] if key else sum(h.values()) for h in steps])

    assert mean(history[-3:]) < 0.7 * mean(history[:3])
    assert mean(history[-3:], "loss_points") < 0.7 * mean(history[:3], "loss_points")


def test_the_point_loss_forgives_mirrored_orders_only_when_told_to():
    truth = torch.rand(4, 7, 2) - 0.5
    mirrored = truth[:, list(MIRRORED[2])]
    assert float(control_point_loss(mirrored, truth, LABEL_ORDERS["any"])) == pytest.approx(0.0)
    assert float(control_point_loss(mirrored, truth, LABEL_ORDERS["cyclic"])) > 0.05
    assert float(control_point_loss(truth[:, list(PERMUTATIONS[1])], truth)) == pytest.approx(0.0)


def test_point_weights_scale_each_points_share_of_the_loss():
    truth = torch.zeros(3, 7, 2)
    apex_off, arm_off = truth.clone(), truth.clone()
    apex_off[:, 0] += 1.0
    arm_off[:, 3] += 1.0
    weights = torch.tensor([6.0, 1, 1, 1, 1, 1, 1])
    plain = float(control_point_loss(apex_off, truth))
    assert float(control_point_loss(apex_off, truth, point_weights=weights)) == pytest.approx(6 * plain)
    # the same error on an arm's point keeps its share, whichever relabelling fits it best
    assert float(control_point_loss(arm_off, truth, point_weights=weights)) == pytest.approx(plain)


def test_roi_weights_give_each_rois_loss_its_share_in_either_point_loss():
    truth = torch.zeros(2, 7, 2)
    codes = truth.clone()
    codes[1] += 1.0  # only the second RoI is wrong
    plain = float(control_point_loss(codes, truth))
    assert float(control_point_loss(codes, truth, roi_weights=torch.tensor([1.0, 3.0]))) == pytest.approx(1.5 * plain)
    assert float(control_point_loss(codes, truth, roi_weights=torch.tensor([3.0, 1.0]))) == pytest.approx(0.5 * plain)
    readings, confidence = codes[:, None].expand(2, 3, 7, 2), torch.zeros(2, 3)
    unweighted = float(multiple_choice_loss(readings, confidence, truth))
    weighted = float(multiple_choice_loss(readings, confidence, truth, roi_weights=torch.tensor([1.0, 3.0])))
    confidence_share = CONFIDENCE_WEIGHT * float(np.log(3.0))  # uniform logits: the same for either RoI
    assert weighted - confidence_share == pytest.approx(1.5 * (unweighted - confidence_share))


def test_corners_with_at_most_one_convex_edge_get_the_hard_corner_weight(tiny_dataset):
    heads = build_model(dataclasses.replace(TINY, hard_corner_weight=4.0)).roi_heads
    target = {"convex_edges": torch.tensor([3, 1, 0, 2])}
    weights = heads._hard_corner_weights(target, torch.tensor([0, 1, 1, 2, 3]))
    assert weights.tolist() == [1.0, 4.0, 4.0, 4.0, 1.0]
    with pytest.raises(ValueError, match="convex_edges"):
        heads._hard_corner_weights({}, torch.tensor([0]))
    samples, _ = read_corner_samples(tiny_dataset)
    sample = max(samples, key=lambda s: len(s.boxes))
    crop, crop_target = CornerTrainingSet([sample], crop=(288, 288), seed=0, augment=False)[0]
    assert len(crop_target["convex_edges"]) == len(crop_target["boxes"]) > 0  # one per corner of the crop
    kinds = crop_target["convex_edges"]
    assert (kinds <= 1).any() and (kinds > 1).any()  # both kinds, so the weight has something to move
    losses = {}
    for weight in (1.0, 4.0):
        torch.manual_seed(0)
        model = build_model(dataclasses.replace(TINY, point_roi_source="labels", hard_corner_weight=weight)).train()
        losses[weight] = {k: float(v) for k, v in model(*collate([(crop, crop_target)])).items()}
    assert losses[4.0]["loss_points"] != pytest.approx(losses[1.0]["loss_points"])
    assert losses[4.0]["loss_box_reg"] == pytest.approx(losses[1.0]["loss_box_reg"])  # the points' loss alone
    with pytest.raises(ValueError, match="hard_corner_weight"):
        build_model(dataclasses.replace(TINY, hard_corner_weight=0.0))


def test_a_hard_corner_weight_on_labels_without_convex_edges_is_refused(tiny_dataset, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(tiny_dataset, old)
    for path in old.glob("train_synth/*/scene_corners.json"):
        labels = json.loads(path.read_text())
        for corners in labels["images"].values():
            for corner in corners:
                del corner["convex_edges"]
        path.write_text(json.dumps(labels))
    settings = TrainSettings(data=str(old), out=str(tmp_path / "run"), steps=1, hard_corner_weight=3.0)
    with pytest.raises(CornetError, match="convex edges"):
        train(settings, progress=False)


def test_several_training_datasets_are_mixed_and_must_share_their_spacing(tiny_dataset, tmp_path):
    one, spacing = read_corner_samples(tiny_dataset)
    other = tmp_path / "other"
    shutil.copytree(tiny_dataset, other)
    mixed, mixed_spacing = read_training_samples((str(tiny_dataset), str(other)))
    assert mixed_spacing == spacing
    copies = [other / s.rgb_path.relative_to(tiny_dataset) for s in one]
    assert [s.rgb_path for s in mixed] == [s.rgb_path for s in one] + copies
    for path in other.glob("train_synth/*/scene_corners.json"):
        labels = json.loads(path.read_text())
        labels["spacing"] = spacing / 2
        path.write_text(json.dumps(labels))
    with pytest.raises(InputError, match=f"{other}: spacing {spacing / 2} mm differs"):
        read_training_samples((str(tiny_dataset), str(other)))


def test_label_boxes_are_moved_and_scaled_by_a_share_of_their_size_each_copy_apart():
    torch.manual_seed(0)
    boxes = torch.tensor([[10.0, 20.0, 50.0, 100.0], [200.0, 200.0, 230.0, 215.0]])
    moved = jittered_boxes(boxes, 0.1, 2000).view(2, 2000, 4)
    for box, copies in zip(boxes, moved, strict=True):
        size = box[2:] - box[:2]
        shift = ((copies[:, 2:] + copies[:, :2]) / 2 - (box[2:] + box[:2]) / 2) / size
        scale = torch.log((copies[:, 2:] - copies[:, :2]) / size)
        assert torch.allclose(shift.std(dim=0), torch.full((2,), 0.1), atol=0.01)
        assert torch.allclose(scale.std(dim=0), torch.full((2,), 0.1), atol=0.01)
        assert shift.mean(dim=0).abs().max() < 0.01 and scale.mean(dim=0).abs().max() < 0.01


def test_only_the_reading_nearest_the_target_learns_from_it_and_the_confidence_learns_which():
    arms = torch.tensor([[0.3, 0.0], [-0.15, 0.26], [-0.15, -0.26]])
    truth = torch.cat([torch.zeros(1, 2), arms, -arms]).expand(5, 7, 2)  # a corner seen along its diagonal
    far = truth + 0.3
    codes = torch.stack([far, truth[:, list(PERMUTATIONS[2])], far + 0.1], dim=1).requires_grad_(True)  # (5, 3, 7, 2)
    sure_of_the_right = torch.tensor([[0.0, 9.0, 0.0]]).expand(5, 3)
    loss = multiple_choice_loss(codes, sure_of_the_right, truth)
    loss.backward()
    # The winner (reading 1, exact under a cyclic order) has nothing to learn; the losers are
    # pulled by the share they get, the same for both (both are beyond smooth-L1's β).
    assert float(codes.grad[:, 1].abs().max()) == 0.0
    loser = codes.grad[:, 0].abs().sum()
    assert float(loser) == pytest.approx(float(codes.grad[:, 2].abs().sum()))
    assert float(loser) == pytest.approx(OTHER_READINGS_SHARE / 3 * 14, rel=1e-5)  # 14 numbers, mean over 5 RoIs
    sure_of_the_wrong = torch.tensor([[9.0, 0.0, 0.0]]).expand(5, 3)
    assert float(multiple_choice_loss(codes, sure_of_the_wrong, truth)) > float(loss) + 4.0


def test_a_head_of_several_readings_gives_its_most_confident_one_and_one_reading_as_before():
    torch.manual_seed(0)
    head = ControlPointHead(in_features=8 * 49, hidden=16, hypotheses=3)
    torch.nn.init.normal_(head.fc2.weight, std=1.0)
    torch.nn.init.normal_(head.confidence.weight, std=1.0)
    features = torch.randn(32, 8, 7, 7)
    readings, confidence = head.readings(features)
    assert readings.shape == (32, 3, 7, 2) and confidence.shape == (32, 3)
    chosen = confidence.argmax(dim=1)
    assert len(set(chosen.tolist())) > 1  # the choice is made per RoI
    assert torch.equal(head(features), readings[torch.arange(32), chosen])
    single = ControlPointHead(in_features=8 * 49, hidden=16)
    assert single.confidence is None and single(features).shape == (32, 7, 2)
    with pytest.raises(ValueError, match="at least 1"):
        ControlPointHead(8 * 49, 16, hypotheses=0)


def test_several_readings_start_near_the_one_of_the_checkpoint_they_fine_tune(tmp_path, capsys):
    torch.manual_seed(3)
    source = build_model(TINY).eval()
    torch.nn.init.normal_(source.roi_heads.point_head.fc2.weight, std=0.05)
    save_checkpoint(tmp_path / "one.pt", source, TINY, spacing=20.0, input_size=(384, 384))
    target = build_model(dataclasses.replace(TINY, point_hypotheses=3), pretrained_backbone=False).eval()
    _initialise_from(target, str(tmp_path / "one.pt"), spacing=20.0)
    assert "3 readings each start from" in capsys.readouterr().out
    features = torch.randn(16, TINY.fpn_channels, 7, 7)
    with torch.no_grad():
        one = source.roi_heads.point_head(features)
        readings, _ = target.roi_heads.point_head.readings(features)
    spread = float((one - one.mean(dim=0)).abs().mean())
    for k in range(3):
        assert float((readings[:, k] - one).abs().mean()) < 0.2 * spread
    assert not torch.equal(readings[:, 0], readings[:, 1])  # apart, so they can part further


def test_training_the_point_branch_alone_leaves_the_rest_of_the_detector_as_it_was(tiny_dataset, tmp_path):
    torch.manual_seed(4)
    start = build_model(DetectorConfig(), pretrained_backbone=False)
    save_checkpoint(tmp_path / "start.pt", start, DetectorConfig(), spacing=20.0, input_size=(160, 160))
    settings = TrainSettings(
        data=str(tiny_dataset), out=str(tmp_path / "run"), steps=2, batch_size=1, crop=(160, 160),
        checkpoint_every=100, val_every=10_000, workers=0, threads=1, pretrained=False, seed=5,
        warmup_steps=1, init=str(tmp_path / "start.pt"), trainable="points", point_hypotheses=2,
    )  # fmt: skip
    train(settings, progress=False)
    before, after = start.state_dict(), read_checkpoint(tmp_path / "run" / "last.pt")["model"]
    for name in ("backbone.fpn.layer_blocks.0.0.weight", "rpn.head.conv.0.0.weight", "roi_heads.box_head.fc6.weight"):
        assert torch.equal(before[name], after[name]), name
    assert not torch.equal(before["roi_heads.point_head.fc1.weight"], after["roi_heads.point_head.fc1.weight"])
    assert after["roi_heads.point_head.confidence.weight"].abs().sum() > 0
    with pytest.raises(CornetError, match="trained with --trainable points, resumed with all"):
        train(dataclasses.replace(settings, steps=3, trainable="all"), resume=True, progress=False)
    with pytest.raises(CornetError, match="needs --init"):
        train(dataclasses.replace(settings, out=str(tmp_path / "other"), init=""), progress=False)


def test_frame_head_outputs_an_image_of_some_corner_whatever_its_features():
    torch.manual_seed(0)
    head = FramePointHead(in_features=8 * 49, hidden=16)
    torch.nn.init.normal_(head.fc2.weight, std=1.0)  # far from its start: any output at all
    codes = head(torch.randn(64, 8, 7, 7))
    apex, plus, minus = codes[:, :1], codes[:, 1:4], codes[:, 4:]
    assert torch.allclose(plus - apex, apex - minus, atol=1e-6)  # each axis both ways about the apex
    # Arms (3 × 2 per RoI) are the (x, y) rows of a rotation, scaled per image axis: their
    # columns are orthogonal, which 6 free points almost never are.
    arms = plus - apex
    gram = arms.transpose(1, 2) @ arms  # (N, 2, 2)
    assert gram[:, 0, 1].abs().max() < 1e-5 * gram.diagonal(dim1=1, dim2=2).max()
    R = rotation_from_6d(torch.randn(16, 6))
    assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3).expand(16, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(16), atol=1e-5)


def test_heatmap_head_puts_each_point_at_the_peak_of_its_map_within_the_grown_box():
    head = HeatmapPointHead(in_channels=8)
    logits = torch.full((1, 7, 28, 28), -50.0)
    peaks = [(0, 0), (27, 27), (13, 20), (5, 9), (14, 14), (27, 0), (0, 27)]  # (row, column)
    for k, (row, column) in enumerate(peaks):
        logits[0, k, row, column] = 50.0
    head.heatmaps = lambda features: logits  # the soft-argmax alone
    codes = head(torch.zeros(1, 8, 14, 14))[0]
    expected = [((c + 0.5) / 28 - 0.5, (r + 0.5) / 28 - 0.5) for r, c in peaks]
    assert torch.allclose(codes, torch.tensor(expected), atol=1e-5)
    # Pooled over the box grown 1.5×: a map's edge reaches beyond the box itself.
    box = torch.tensor([[10.0, 20.0, 50.0, 60.0]])
    grown = grow_boxes(box, head.pool_scale)
    assert torch.allclose(grown, torch.tensor([[0.0, 10.0, 60.0, 70.0]]))
    edge = decode_points(codes[None] * head.pool_scale, box)[0]
    assert edge[0, 0] < box[0, 0] and edge[1, 1] > box[0, 3]


def test_fine_tuning_starts_from_the_weights_that_fit_and_a_new_point_head(tmp_path, capsys):
    torch.manual_seed(2)
    source = build_model(TINY)
    save_checkpoint(tmp_path / "fc.pt", source, TINY, spacing=20.0, input_size=(384, 384))
    target = build_model(dataclasses.replace(TINY, point_head="heatmap"), pretrained_backbone=False)
    _initialise_from(target, str(tmp_path / "fc.pt"), spacing=20.0)
    own, theirs = target.state_dict(), source.state_dict()
    for shared in ("backbone.fpn.layer_blocks.0.0.weight", "roi_heads.box_predictor.cls_score.weight"):
        assert torch.equal(own[shared], theirs[shared])
    assert not any(k.startswith("roi_heads.point_head.convs") for k in theirs)
    assert "new: roi_heads.point_head" in capsys.readouterr().out
    with pytest.raises(CheckpointError, match=r"spacing 20\.0, the data has 25\.0"):
        _initialise_from(target, str(tmp_path / "fc.pt"), spacing=25.0)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(1)
    model = build_model(TINY).eval()
    image = torch.rand(3, 160, 200)
    save_checkpoint(tmp_path / "model.pt", model, TINY, spacing=20.0, input_size=(384, 384), step=7)
    loaded, payload = load_model(tmp_path / "model.pt")
    assert payload["spacing"] == 20.0 and payload["step"] == 7
    with torch.no_grad():
        a, b = model([image])[0], loaded([image])[0]
    for key in ("boxes", "scores", "control_points"):
        assert torch.equal(a[key], b[key])


def test_a_detector_trained_on_any_order_makes_the_pose_search_try_all_six(tmp_path):
    from cornet.detector.infer import DEFAULT_CHECKPOINT, Detector
    from cornet.pose import PoseSettings

    config = dataclasses.replace(TINY, label_orders="any")
    save_checkpoint(tmp_path / "any.pt", build_model(config), config, spacing=20.0, input_size=(384, 384))
    assert PoseSettings.for_detector(Detector(tmp_path / "any.pt")).orders == LABEL_ORDERS["any"]
    assert len(LABEL_ORDERS["any"]) == 6
    # The shipped checkpoint predates the field: cyclic, as it was trained.
    assert PoseSettings.for_detector(Detector(DEFAULT_CHECKPOINT)).label_orders == "cyclic"


def test_foreign_and_corrupt_checkpoints_fail_clearly(tmp_path):
    torch.save({"format": "cornet-detector/0", "cornet_version": "0.0.1"}, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="format 'cornet-detector/0'"):
        read_checkpoint(tmp_path / "old.pt")
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as refused:
        read_checkpoint(tmp_path / "broken.pt")
    assert "weights_only" not in str(refused.value)  # never torch's advice to unpickle whatever it holds
    saved = tmp_path / "whole.pt"
    torch.save({"format": "cornet-detector/0"}, saved)
    (tmp_path / "cut.pt").write_bytes(saved.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"cut\.pt: not a readable checkpoint \(RuntimeError: .*zip archive"):
        read_checkpoint(tmp_path / "cut.pt")
    torch.save({"format": "cornet-detector/0", "where": PurePosixPath("runs")}, tmp_path / "obj.pt")  # an object
    with pytest.raises(CheckpointError, match=r"holds more than weights.*Unsupported global") as refused:
        read_checkpoint(tmp_path / "obj.pt")
    assert "weights_only" not in str(refused.value) and "add_safe_globals" not in str(refused.value)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="no format field"):
        read_checkpoint(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        read_checkpoint(tmp_path / "absent.pt")


def test_crops_keep_corners_whose_apex_and_most_of_the_box_are_inside():
    boxes = np.array([[10, 10, 50, 50], [90, 90, 130, 130], [-30, 10, 10, 50]], np.float32)
    points = np.zeros((3, 7, 2), np.float32)
    points[:, 0] = [[30, 30], [110, 110], [-10, 30]]
    kept_boxes, kept_points, kept = crop_corners(boxes, points, 0, 0, 100, 100)
    assert len(kept_boxes) == 1 and np.allclose(kept_points[0, 0], [30, 30])
    assert kept.tolist() == [True, False, False]  # which labels the crop's corners are
    shifted, _, _ = crop_corners(boxes, points, 5, 5, 100, 100)
    assert np.allclose(shifted[0], [5, 5, 45, 45])


@pytest.fixture(scope="module")
def rendered_box():
    """A box on a noise floor, rendered; the shipped detector; the labels of its corners."""
    from cornet.corners import extract_corners
    from cornet.detector.infer import Detector
    from cornet.geometry import Camera, Pose, look_at
    from cornet.mesh import box_mesh
    from cornet.render import Material, RenderObject, TexturedPlane, get_renderer
    from cornet.synth.labels import label_corners

    camera = Camera(np.array([[1075.65, 0, 360], [0, 1073.9, 270], [0, 0, 1]]), 720, 540)
    box = box_mesh((90, 60, 45))
    pose = look_at(np.array([380.0, -450.0, 420.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    texture = np.random.default_rng(0).integers(40, 200, (64, 64, 3)).astype(np.uint8)  # a noise floor
    floor = pose.compose(Pose(np.eye(3), np.array([0.0, 0.0, -22.5])))  # the box rests on it
    plane = TexturedPlane(texture, floor, size=(3000, 3000), repeat=20)
    out = get_renderer().render(
        [RenderObject(box, pose, Material((0.6, 0.6, 0.62)))], camera, plane=plane, silhouettes=True
    )
    detector = Detector()
    labels = label_corners(
        extract_corners(box), detector.spacing, pose, camera, out.depth, out.instance, 0, out.silhouettes[0], 3.0
    )
    return out.rgb, detector, labels


def _nearest_apex_px(truth: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) distance from each labelled apex (N, 2) to the nearest detected apex of ``points`` (D, 7, 2)."""
    return np.linalg.norm(truth[:, None] - points[None, :, 0], axis=2).min(axis=1)


def test_shipped_detector_finds_the_corners_of_a_rendered_box_where_they_are(rendered_box):
    rgb, detector, labels = rendered_box
    truth = labels.points[labels.positive, 0]
    # Seen from above a vertical edge, the box shows the faces right, front and top: the four
    # corners where two or three of them meet face the camera; the three on the outline do not.
    assert len(truth) == 4
    detections = detector.detect(rgb)
    distances = _nearest_apex_px(truth, detections.points)
    found = distances < 8.0
    assert found.sum() >= 3  # measured: 4 of the 4 above the default score threshold
    assert np.median(distances[found]) < 4.0  # measured: 3.1 px


def test_the_paper_protocols_detector_ships_beside_the_default_and_finds_the_same_corners(rendered_box):
    from cornet.detector.infer import PAPER_PROTOCOL_CHECKPOINT, Detector

    rgb, default, labels = rendered_box
    paper = Detector(PAPER_PROTOCOL_CHECKPOINT)
    weights, default_weights = paper.model.state_dict(), default.model.state_dict()
    assert weights.keys() == default_weights.keys()  # the same network, other weights
    key = "roi_heads.box_predictor.cls_score.weight"
    assert not torch.equal(weights[key], default_weights[key])
    truth = labels.points[labels.positive, 0]
    detections = paper.detect(rgb)
    distances = _nearest_apex_px(truth, detections.points)
    assert (distances < 8.0).sum() >= 3  # measured: 3 of the 4 (the default detector: 4)


def test_the_point_branch_alone_on_given_boxes_gives_what_detection_gives_on_its_own(rendered_box):
    rgb, detector, labels = rendered_box
    detections = detector.detect(rgb)
    assert np.allclose(detector.points_in_boxes(rgb, detections.boxes), detections.points, atol=1e-3)
    # On the labels' boxes the apexes land on the labelled ones.
    truth = labels.points[labels.positive]
    points = detector.points_in_boxes(rgb, labels.box[labels.positive])
    assert points.shape == truth.shape
    assert np.median(np.linalg.norm(points[:, 0] - truth[:, 0], axis=1)) < 4.0


def test_corners_that_coincide_in_the_image_are_labelled_once():
    from cornet.data.corner_dataset import separate

    def corner(x, y, visible):
        points = [(x, y)] + [(x + 20 * dx, y + 20 * dy) for dx, dy in ((1, 0), (0, 1), (-1, -1))] * 2
        return {"keypoints": [v for px, py in points for v in (px, py, 2)], "visible_fraction": visible}

    corners = [corner(100, 100, 0.6), corner(103, 101, 0.9), corner(160, 100, 0.5)]
    kept = separate(corners, 0.35)
    assert [c["visible_fraction"] for c in kept] == [0.9, 0.5]  # the more visible of the close pair
    assert len(separate(corners, 0.0)) == 3


_TRAIN_SCRIPT = """
import sys
from cornet.detector.train import TrainSettings, train

settings = TrainSettings(
    data=sys.argv[1], out=sys.argv[2], steps=8, batch_size=1, crop=(160, 160), checkpoint_every=2,
    val_every=10_000, workers=1, threads=1, pretrained=False, seed=5,
)
train(settings, resume=len(sys.argv) > 3, progress=False)
"""


def test_training_stopped_by_sigterm_to_its_process_group_saves_its_step_and_resumes(tiny_dataset, tmp_path):
    import os
    import signal
    import time

    run = tmp_path / "stopped"
    log = run / "train_log.csv"
    # Its own process group, as a shell job or a scheduler's: the signal reaches the loader's worker too.
    process = subprocess.Popen([sys.executable, "-c", _TRAIN_SCRIPT, str(tiny_dataset), str(run)],
                               start_new_session=True, stdout=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 300
    while (not log.exists() or len(log.read_text().splitlines()) < 3) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGTERM)
    out, _ = process.communicate(timeout=120)
    assert process.returncode == 0 and "resumes with --resume" in out
    stopped_at = int(read_checkpoint(run / "last.pt")["step"])
    assert 2 <= stopped_at < 8, "the run was not stopped part way"
    subprocess.run([sys.executable, "-c", _TRAIN_SCRIPT, str(tiny_dataset), str(run), "--resume"], check=True)
    assert int(read_checkpoint(run / "last.pt")["step"]) == 8


def test_training_killed_with_sigkill_and_resumed_ends_with_the_same_weights(tiny_dataset, tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run([sys.executable, "-c", _TRAIN_SCRIPT, str(tiny_dataset), str(whole)], check=True)
    stopped_at = kill_part_way_and_resume(_TRAIN_SCRIPT, tiny_dataset, killed,
                                          lambda path: int(read_checkpoint(path)["step"]))  # fmt: skip
    assert 2 <= stopped_at < 8, "the run was not killed part way"

    original, resumed = read_checkpoint(whole / "last.pt"), read_checkpoint(killed / "last.pt")
    assert original["step"] == resumed["step"] == 8
    assert original["model"].keys() == resumed["model"].keys()
    for name, tensor in original["model"].items():
        assert torch.equal(tensor, resumed["model"][name]), name
    # The log of the killed run holds each step once.
    steps = [int(line.split(",")[0]) for line in (killed / "train_log.csv").read_text().splitlines()[1:]]
    assert steps == list(range(1, 9))


_DDP_SCRIPT = """
import sys
from pathlib import Path

import torch

import cornet.detector.distributed as distributed
from cornet.detector.train import TrainSettings, train

data, out, batch = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
held = {}
wrap = distributed.wrap


def keep(model, ranks, device):  # each rank's own weights, for the test to compare
    held.update(model=model, rank=ranks.rank, start={k: v.clone() for k, v in model.state_dict().items()})
    return wrap(model, ranks, device)


distributed.wrap = keep
settings = TrainSettings(
    data=data, out=str(out), steps=3, batch_size=batch, crop=(160, 160), checkpoint_every=100,
    val_every=10_000, workers=0, threads=1, pretrained=False, seed=5, warmup_steps=1,
)
train(settings, progress=False)
torch.save({"start": held["start"], "end": held["model"].state_dict()}, out / f"rank{held['rank']}.pt")
"""


def test_each_rank_takes_its_batch_of_every_step_and_a_resumed_shard_continues_it():
    from cornet.detector.distributed import Ranks, shard

    order = np.arange(20)
    parts = [shard(order, 2, Ranks(rank, 3)) for rank in range(3)]
    assert parts[0] == [0, 1, 6, 7, 12, 13] and parts[2] == [4, 5, 10, 11, 16, 17]  # 18, 19: no whole step
    assert sorted(i for part in parts for i in part) == list(range(18))
    # A run resumed after step 1 shards the rest of the epoch's order (what train does).
    assert shard(order[6:18], 2, Ranks(1, 3)) == parts[1][2:]


def test_two_processes_under_torchrun_train_as_one_on_their_combined_batch(tiny_dataset, tmp_path):
    script = tmp_path / "train_ranks.py"
    script.write_text(_DDP_SCRIPT)
    ranks, single = tmp_path / "ranks", tmp_path / "single"
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517"]
    launched = [
        subprocess.Popen([*torchrun, str(script), str(tiny_dataset), str(ranks), "1"]),
        subprocess.Popen([sys.executable, str(script), str(tiny_dataset), str(single), "2"]),
    ]
    assert [p.wait(timeout=600) for p in launched] == [0, 0]

    def weights(path):
        return torch.load(path, weights_only=True)

    rank0, rank1, alone = weights(ranks / "rank0.pt"), weights(ranks / "rank1.pt"), weights(single / "rank0.pt")
    for name, tensor in rank0["end"].items():
        assert torch.equal(tensor, rank1["end"][name]), name  # DDP keeps the ranks identical
    names = [k for k, v in alone["start"].items() if v.is_floating_point()]
    assert all(torch.equal(rank0["start"][k], alone["start"][k]) for k in names)

    def update(run):
        return torch.cat([(run["end"][k] - run["start"][k]).double().ravel() for k in names])

    # Not equal: each process samples its own RoIs, and a rank whose image has no positive
    # RoI halves the mean point loss. Measured: cosine 0.91, against 0.70 for a single
    # process on rank 0's image alone.
    together, combined = update(rank0), update(alone)
    assert float(together @ combined / (together.norm() * combined.norm())) > 0.85
    # Only rank 0 wrote the run folder, and its log counts each step once.
    assert sorted(p.name for p in ranks.glob("*.pt")) == ["detector.pt", "last.pt", "rank0.pt", "rank1.pt"]
    assert [line.split(",")[0] for line in (ranks / "train_log.csv").read_text().splitlines()[1:]] == ["1", "2", "3"]
    assert read_checkpoint(ranks / "last.pt")["world_size"] == 2

    # A run of two processes resumed by one would see other images at each step: refused.
    result = subprocess.run(
        [sys.executable, "-c", _TRAIN_SCRIPT, str(tiny_dataset), str(ranks), "--resume"], capture_output=True, text=True
    )
    assert result.returncode != 0 and "resume with torchrun --nproc_per_node 2" in result.stderr


def test_evaluation_gives_the_figures_and_the_breakdown_of_every_labelled_positive(tiny_dataset):
    torch.manual_seed(4)
    samples, _ = read_corner_samples(tiny_dataset)
    result = evaluate(build_model(TINY), samples, "cpu")
    positives = sum(len(s.boxes) for s in samples)
    assert result.figures["corners"] == positives
    assert {"ap50", "recall", "detected", "apex_error_median", "arm_angle_median"} <= set(result.figures)
    groups = [row.group for row in result.breakdown]
    assert groups[0] == "all" and len(groups) == 11
    assert result.breakdown[0].positives == positives
    assert sum(row.positives for row in result.breakdown[1:4]) == positives  # visible groups partition
    assert sum(row.positives for row in result.breakdown[4:7]) == positives  # so do the distance groups
    assert sum(row.positives for row in result.breakdown[7:]) == positives  # and the convexity groups
    convex_edges = np.concatenate([s.convex_edges for s in samples])
    assert result.breakdown[7].positives == (convex_edges == 3).sum() > 0  # the labels' own counts


def test_evaluation_measures_a_refiners_points_when_given_one(tiny_dataset):
    from cornet.detector.infer import DEFAULT_CHECKPOINT

    class Moved:  # moves every control point by 30 px, as a refiner replaces them
        def refine(self, image, points):
            return points + np.array([18.0, 24.0])

    class Kept:
        def refine(self, image, points):
            return points

    model, _ = load_model(DEFAULT_CHECKPOINT)
    samples, _ = read_corner_samples(tiny_dataset)
    plain = evaluate(model, samples, "cpu").figures
    assert evaluate(model, samples, "cpu", refiner=Kept()).figures == plain
    moved = evaluate(model, samples, "cpu", refiner=Moved()).figures
    assert moved["ap50"] == plain["ap50"]  # the boxes stay the detector's
    # Apexes 30 px off match no labelled apex (within 8 px) but by chance.
    assert plain["detected"] > 0.2 and moved["detected"] < 0.3 * plain["detected"]


def test_a_log_resumed_with_a_column_more_keeps_every_value_under_its_own_name(tmp_path):
    log = tmp_path / "val_log.csv"
    append_csv(log, {"step": 1, "point_error_median": 14.5})
    append_csv(log, {"step": 2, "point_error_median": 14.1, "apex_error_median": 3.9})
    append_csv(log, {"step": 3, "point_error_median": 13.9, "apex_error_median": 3.7})
    assert log.read_text().splitlines() == [
        "step,point_error_median,apex_error_median",
        "1,14.5,",
        "2,14.1,3.9",
        "3,13.9,3.7",
    ]


def test_detections_at_several_scales_merge_in_the_full_images_pixels_each_corner_once():
    from cornet.detector.infer import Detections, merge_scales

    points = np.tile(np.array([[10.0, 10.0]]), (7, 1))[None] + np.arange(7)[None, :, None]
    full = Detections(np.array([[5.0, 5.0, 25.0, 25.0]]), np.array([0.6]), points)

    def halved(x):  # full-image pixels in the half-size image's (pixel centres at integers)
        return (np.asarray(x) + 0.5) / 2 - 0.5

    # The same corner found in the half-size image (better scored), and another found only there.
    half = Detections(
        halved([[5.0, 5.0, 25.0, 25.0], [100.0, 100.0, 120.0, 120.0]]), np.array([0.9, 0.4]),
        np.concatenate([halved(points), halved(points + 100.0)]),
    )  # fmt: skip
    merged = merge_scales([(1.0, full), (0.5, half)], iou=0.7, limit=100)
    assert len(merged) == 2
    assert np.allclose(merged.scores, [0.9, 0.4])
    assert np.allclose(merged.boxes[0], full.boxes[0]) and np.allclose(merged.points[0], points[0])
    assert np.allclose(merged.boxes[1], [100.0, 100.0, 120.0, 120.0])
    assert len(merge_scales([(1.0, full), (0.5, half)], iou=0.7, limit=1)) == 1


def test_scales_must_be_distinct_positive_factors():
    from cornet.detector.infer import parse_scales

    assert parse_scales("1,0.5") == (1.0, 0.5)
    for bad in ("", "1,1", "0", "-1", "1,x", "9"):
        with pytest.raises(CornetError, match="--scales"):
            parse_scales(bad)


def test_the_pyramids_detections_of_a_near_box_lie_at_its_corners_in_the_full_images_pixels(rendered_box):
    from cornet.detector.infer import Detector, resize_image

    rgb, _, labels = rendered_box
    # The same view at twice the size: a box twice as near, its arms beyond most of training's.
    near = resize_image(rgb, 2.0)
    truth = labels.points[labels.positive]
    pyramid = Detector(scales=(1.0, 0.5))
    found = pyramid.detect(near)
    doubled = (truth + 0.5) * 2 - 0.5  # the labels in the doubled image's pixels
    distances = _nearest_apex_px(doubled[:, 0], found.points)
    assert (distances < 8.0).sum() >= 3  # measured: 4 of 4 at 2.5–4.6 px
    # Read at half size too, the arms come back in the full image's pixels, near the labels' length.
    nearest = [int(np.argmin(np.linalg.norm(found.points[:, 0] - t[0], axis=1))) for t in doubled]
    arms = np.linalg.norm(found.points[nearest, 1:4] - found.points[nearest, :1], axis=2).mean()
    true_arms = np.linalg.norm(truth[:, 1:4] - truth[:, :1], axis=2).mean() * 2
    assert 0.65 < arms / true_arms < 1.4  # measured: 0.81 (0.74 from the full image alone)


def test_blended_detectors_lie_between_their_two_ends_and_refuse_other_architectures(tmp_path):
    from cornet.detector.interpolate import interpolate_checkpoints

    torch.manual_seed(2)
    first, second = build_model(TINY).eval(), build_model(TINY).eval()
    save_checkpoint(tmp_path / "a.pt", first, TINY, spacing=20.0, input_size=(384, 384), step=3)
    save_checkpoint(tmp_path / "b.pt", second, TINY, spacing=20.0, input_size=(384, 384))
    ends = [load_model(tmp_path / name)[0].state_dict() for name in ("a.pt", "b.pt")]
    for weight, expected in ((0.0, ends[0]), (1.0, ends[1])):
        interpolate_checkpoints(tmp_path / "a.pt", tmp_path / "b.pt", weight, tmp_path / "end.pt")
        blended = load_model(tmp_path / "end.pt")[0].state_dict()  # fp16 storage: to its precision
        for key, value in expected.items():
            assert torch.allclose(blended[key].float(), value.float(), rtol=1e-3, atol=1e-3), key
    interpolate_checkpoints(tmp_path / "a.pt", tmp_path / "b.pt", 0.25, tmp_path / "mid.pt")
    model, payload = load_model(tmp_path / "mid.pt")
    assert payload["step"] == 3 and payload["interpolated"]["weight"] == 0.25
    key = next(k for k, v in ends[0].items() if v.is_floating_point() and not torch.equal(v, ends[1][k]))
    assert torch.allclose(model.state_dict()[key], 0.75 * ends[0][key] + 0.25 * ends[1][key], rtol=1e-3, atol=1e-3)

    other = dataclasses.replace(TINY, head_hidden=64)
    save_checkpoint(tmp_path / "c.pt", build_model(other), other, spacing=20.0, input_size=(384, 384))
    with pytest.raises(CheckpointError, match="differ in config"):
        interpolate_checkpoints(tmp_path / "a.pt", tmp_path / "c.pt", 0.5, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match=r"weight must lie in \[0, 1\]"):
        interpolate_checkpoints(tmp_path / "a.pt", tmp_path / "b.pt", 1.5, tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()
