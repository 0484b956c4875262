"""The colour separation of a silhouette: high at the true outline, low where it crosses the object."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cornet.errors import CornetError
from cornet.geometry import Camera, Pose
from cornet.pose import PoseSettings
from cornet.pose.score import score_poses
from cornet.pose.separation import MIN_BAND_PIXELS, band_masks, colour_separation, separations
from cornet.render import RenderObject, TexturedPlane, get_renderer
from cornet.synth.textures import random_texture

K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.9, 270.0], [0.0, 0.0, 1.0]])
CAMERA = Camera(K, 720, 540)


def _grey_disc_on_a_checkerboard(centre=(60, 50), radius=25) -> tuple[np.ndarray, np.ndarray]:
    """A (100, 120, 3) window: a grey disc on a red and green checkerboard, and the disc's mask."""
    rows, cols = np.mgrid[:100, :120]
    window = np.where(((rows // 8 + cols // 8) % 2 == 0)[..., None], [200, 40, 40], [40, 160, 60]).astype(np.uint8)
    disc = np.zeros((100, 120), np.uint8)
    cv2.circle(disc, centre, radius, 1, -1)
    window[disc.astype(bool)] = (128, 128, 128)
    return window, disc.astype(bool)


def test_the_bands_lie_either_side_of_the_outline_within_their_width():
    silhouette = np.zeros((40, 40), bool)
    silhouette[10:30, 10:30] = True
    inner, outer = band_masks(silhouette, 3)
    assert inner.sum() == 20 * 20 - 14 * 14  # the square less its core 3 px in
    assert not (outer & silhouette).any() and (inner & silhouette).sum() == inner.sum()
    distance = cv2.distanceTransform((~silhouette).astype(np.uint8), cv2.DIST_L2, 5)
    assert distance[outer].max() <= 3.5 and outer[7, 20] and not outer[6, 20]


def test_the_true_outline_separates_the_colours_and_one_crossing_the_object_does_not():
    window, disc = _grey_disc_on_a_checkerboard()
    _, crossing = _grey_disc_on_a_checkerboard(centre=(85, 50))  # its outline runs through the disc
    assert colour_separation(window, disc) > 0.9
    assert colour_separation(window, crossing) < 0.3


def test_an_image_of_one_colour_or_a_silhouette_too_small_separates_nothing():
    window, disc = _grey_disc_on_a_checkerboard()
    assert colour_separation(np.full_like(window, 90), disc) == 0.0
    speck = np.zeros_like(disc)
    speck[50, 60] = True
    assert band_masks(speck, 3)[0].sum() < MIN_BAND_PIXELS
    assert colour_separation(window, speck) == 0.0


def test_the_rendered_object_at_its_pose_separates_better_than_when_shifted_across_itself(tless_models):
    model = tless_models[8]
    rng = np.random.default_rng(4)
    pose = Pose(np.eye(3), np.array([10.0, -5.0, 700.0]))
    plane = TexturedPlane(random_texture(rng, 256), Pose(np.eye(3), [0.0, 0.0, 1000.0]), size=(3000, 3000), repeat=4)
    image = get_renderer().render([RenderObject(model, pose)], CAMERA, plane=plane).rgb
    shifted = [Pose(pose.R, pose.t + offset) for offset in ([25.0, 0, 0], [0, -25.0, 0], [0, 0, 150.0])]
    crop = (160, 120)
    _, masks, windows = score_poses(model, [pose, *shifted], image, CAMERA, crop)
    values = separations(image, masks, windows, crop)
    assert values.shape == (4,) and np.all((values >= 0) & (values <= 1))
    assert values[0] > 0.6 and values[0] > 2 * values[1:].max()


def test_a_negative_separation_exponent_is_refused():
    with pytest.raises(CornetError, match="separation_exponent"):
        PoseSettings(separation_exponent=-1.0)
