"""The point refiner: patch geometry, labels that turn with their patches, training, checkpoints."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from conftest import kill_part_way_and_resume

from cornet.corners import ALL_ORDERS, MIRRORED, PERMUTATIONS
from cornet.data.corner_dataset import CornerSample, PatchTrainingSet, collate_patches
from cornet.detector.checkpoint import REFINER_FORMAT, CheckpointError, load_refiner, read_checkpoint, save_refiner
from cornet.detector.model import control_point_loss
from cornet.detector.refiner import (
    PointRefiner,
    RefinerConfig,
    codes_to_points,
    extract_patches,
    mix_readings,
    patch_transforms,
    points_to_codes,
    soft_argmax,
)
from cornet.errors import CornetError
from cornet.io import write_image


def test_codes_map_back_to_the_same_image_points_under_any_turn():
    rng = np.random.default_rng(0)
    points = rng.uniform(100, 400, (5, 7, 2))
    transforms = patch_transforms(points[:, 0], rng.uniform(0, 2 * np.pi, 5), 96)
    codes = points_to_codes(points, transforms, 96)
    assert np.allclose(codes[:, 0], 0.0, atol=1e-12)  # patches centred on the apexes
    assert np.allclose(codes_to_points(codes, transforms, 96), points)
    # A turn keeps distances: the arms keep their lengths in the patch.
    arms = np.linalg.norm(points[:, 1:] - points[:, :1], axis=2)
    assert np.allclose(np.linalg.norm(codes[:, 1:] - codes[:, :1], axis=2) * 48, arms)


def _dot_image(points: np.ndarray) -> np.ndarray:
    image = np.zeros((300, 400, 3), np.uint8)
    for k, (x, y) in enumerate(points):
        cv2.circle(image, (round(float(x)), round(float(y))), 2, (255, 20 * k, 0), -1)
    return image


def test_a_turned_patch_shows_each_labelled_point_where_its_code_says(tmp_path):
    points = np.array([[200, 150], [225, 140], [190, 125], [185, 170], [175, 160], [210, 175], [215, 130]], float)
    path = tmp_path / "dots.png"
    write_image(path, _dot_image(points))
    sample = CornerSample(path, np.zeros((1, 4), np.float32), points[None].astype(np.float32),
                          np.ones(1, np.int64), np.ones(1, np.float32))  # fmt: skip
    data = PatchTrainingSet([sample], size=96, per_image=1, apex_jitter_px=4.0, seed=3, augment=False)
    for epoch in range(3):
        data.epoch = epoch
        patches, codes = data[0]
        found = patches[0][..., 0] > 128
        for code in codes[0]:
            x, y = np.round(code * 48 + 48).astype(int)
            assert found[y, x], f"no dot at the code's pixel {x, y}"
    # Turned (augment on: photometric changes and a random turn), the dots follow the codes.
    turned = PatchTrainingSet([sample], size=96, per_image=1, apex_jitter_px=4.0, seed=3)
    patches, codes = turned[0]
    red = patches[0][..., 0].astype(float)
    assert not np.allclose(codes[0, 1:], data[0][1][0, 1:], atol=0.05)  # it did turn
    for code in codes[0]:
        x, y = np.round(code * 48 + 48).astype(int)
        assert red[y - 1 : y + 2, x - 1 : x + 2].max() > np.median(red) + 40


def test_patches_beyond_the_image_mirror_it_and_keep_their_size():
    image = np.random.default_rng(1).integers(0, 255, (50, 60, 3)).astype(np.uint8)
    patches = extract_patches(image, patch_transforms(np.array([[2.0, 3.0]]), np.zeros(1), 32), 32)
    assert patches.shape == (1, 32, 32, 3)
    assert np.array_equal(patches[0, 16, 16], image[3, 2])


def test_a_heatmap_peaked_at_a_cell_reads_as_that_cells_centre_in_the_image():
    model = PointRefiner(RefinerConfig(patch=96, head="heatmap"), pretrained=False)
    logits = torch.full((1, 7, 24, 24), -50.0)
    for k, (row, column) in enumerate([(0, 0), (23, 23), (10, 5), (12, 12), (3, 20), (20, 3), (11, 12)]):
        logits[0, k, row, column] = 50.0
    codes = soft_argmax(logits, model.cell_codes).numpy().astype(np.float64)
    centre = np.array([[300.0, 200.0]])
    points = codes_to_points(codes, patch_transforms(centre, np.zeros(1), 96), 96)[0]
    # Cell (row, column) at stride 4 covers patch pixels 4·column … 4·column + 3: centre 4·column + 1.5.
    cells = np.array([[0, 0], [23, 23], [5, 10], [12, 12], [20, 3], [3, 20], [12, 11]])
    np.testing.assert_allclose(points, centre + 4 * cells + 1.5 - 48, atol=1e-4)


@pytest.mark.parametrize("head", ["fc", "heatmap"])
def test_the_refiner_learns_a_few_patches_by_heart(tiny_dataset, head):
    from cornet.data.corner_dataset import read_corner_samples

    torch.manual_seed(0)
    samples, _ = read_corner_samples(tiny_dataset)
    patches, codes = collate_patches([PatchTrainingSet(samples, size=64, per_image=4, seed=1)[i] for i in range(2)])
    model = PointRefiner(RefinerConfig(patch=64, head=head))
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    for _ in range(40):
        loss = control_point_loss(model(patches), codes)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0], losses[::8]


def test_the_refiners_validation_reads_its_patches_alone_not_the_labels(tiny_dataset):
    from cornet.data.corner_dataset import read_corner_samples
    from cornet.detector.refiner_train import evaluate_refiner

    torch.manual_seed(0)
    samples, _ = read_corner_samples(tiny_dataset)
    model = PointRefiner(RefinerConfig(patch=64), pretrained=False)
    torch.nn.init.zeros_(model.fc2.weight)  # every reading: all seven points on the patch's centre
    figures = evaluate_refiner(model, samples, max_images=len(samples), apex_jitter_px=0.0)
    arms = np.concatenate([np.linalg.norm(s.points - s.points[:, :1], axis=2).mean(axis=1) for s in samples])
    assert figures["positives"] == len(arms)
    assert figures["point_error_median"] == pytest.approx(np.median(arms), rel=1e-3)
    assert figures["apex_error_median"] == pytest.approx(0.0, abs=1e-3)  # read where it started


_TRAIN_SCRIPT = """
import sys
from cornet.detector.refiner_train import RefinerTrainSettings, train_refiner

settings = RefinerTrainSettings(
    data=sys.argv[1], out=sys.argv[2], steps=8, images_per_step=1, patches_per_image=4, patch=64,
    checkpoint_every=2, val_every=10_000, workers=1, threads=1, seed=5,
)
train_refiner(settings, resume=len(sys.argv) > 3, progress=False)
"""


def test_refiner_training_killed_with_sigkill_and_resumed_ends_with_the_same_weights(tiny_dataset, tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run([sys.executable, "-c", _TRAIN_SCRIPT, str(tiny_dataset), str(whole)], check=True)
    stopped_at = kill_part_way_and_resume(
        _TRAIN_SCRIPT, tiny_dataset, killed, lambda path: int(read_checkpoint(path, expected=REFINER_FORMAT)["step"])
    )
    assert 2 <= stopped_at < 8, "the run was not killed part way"

    original = read_checkpoint(whole / "last.pt", expected=REFINER_FORMAT)
    resumed = read_checkpoint(killed / "last.pt", expected=REFINER_FORMAT)
    assert original["step"] == resumed["step"] == 8
    for name, tensor in original["model"].items():
        assert torch.equal(tensor, resumed["model"][name]), name
    steps = [int(line.split(",")[0]) for line in (killed / "train_log.csv").read_text().splitlines()[1:]]
    assert steps == list(range(1, 9))


@pytest.mark.parametrize("head", ["fc", "heatmap"])
def test_a_refiner_checkpoint_round_trips_and_a_detector_checkpoint_is_refused(tmp_path, head):
    from cornet.detector.infer import DEFAULT_CHECKPOINT, Detector

    model = PointRefiner(RefinerConfig(patch=64, head=head), pretrained=False).eval()
    path = save_refiner(tmp_path / "refiner.pt", model, spacing=20.0)
    loaded, payload = load_refiner(path)
    patches = torch.rand(3, 3, 64, 64)
    assert payload["config"]["patch"] == 64 and loaded.config.head == head
    with torch.no_grad():
        assert torch.allclose(loaded(patches), model(patches))
    with pytest.raises(CheckpointError, match="format 'cornet-detector/1'"):
        load_refiner(DEFAULT_CHECKPOINT)
    save_refiner(tmp_path / "other.pt", model, spacing=15.0)
    with pytest.raises(CornetError, match=r"15\.0 mm apart"):
        Detector(refiner=tmp_path / "other.pt")


def test_a_detector_with_a_refiner_gives_the_refiners_points_at_its_detections(tmp_path):
    from cornet.detector.infer import Detector

    model = PointRefiner(RefinerConfig(patch=64), pretrained=False).eval()
    path = save_refiner(tmp_path / "refiner.pt", model, spacing=Detector().spacing)
    image = np.random.default_rng(2).integers(0, 255, (240, 320, 3)).astype(np.uint8)
    cv2.rectangle(image, (100, 80), (220, 170), (200, 200, 200), -1)
    plain, refined = Detector(score_threshold=0.05), Detector(score_threshold=0.05, refiner=path)
    before, after = plain.detect(image), refined.detect(image)
    assert len(before) > 0 and np.array_equal(before.boxes, after.boxes)
    assert np.allclose(after.points, model.refine(image, before.points), atol=1e-4)
    assert not np.allclose(after.points, before.points)


def test_mixed_readings_relabel_the_refiners_points_to_the_detectors_order_first():
    rng = np.random.default_rng(4)
    detected = rng.uniform(0, 300, (5, 7, 2))
    shifted = detected + np.array([2.0, 0.0])
    refined = np.stack([shifted[k][PERMUTATIONS[k % 3]] for k in range(5)])  # each in another cyclic order
    np.testing.assert_allclose(mix_readings(detected, refined, 0.5, PERMUTATIONS), detected + [1.0, 0.0])
    np.testing.assert_allclose(mix_readings(detected, refined, 1.0, PERMUTATIONS), detected)
    assert mix_readings(detected, refined, 0.0, PERMUTATIONS) is refined
    mirrored = np.stack([shifted[k][MIRRORED[k % 3]] for k in range(5)])
    np.testing.assert_allclose(mix_readings(detected, mirrored, 0.5, ALL_ORDERS), detected + [1.0, 0.0])
    assert not np.allclose(mix_readings(detected, mirrored, 0.5, PERMUTATIONS), detected + [1.0, 0.0])
