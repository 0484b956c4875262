"""Pictures for people (``cornet.draw``)."""

from __future__ import annotations

import cv2
import numpy as np

from cornet.draw import label


def test_a_label_is_dark_around_every_stroke_of_its_text_however_long_the_line():
    image = np.full((40, 600, 3), 128, np.uint8)
    label(image, "green: ground truth   blue: cornet's estimate   lines: detected corners", (8, 20))
    strokes = image.min(axis=2) >= 200
    darkest_nearby = cv2.erode(image.min(axis=2), np.ones((5, 5), np.uint8))
    assert strokes.sum() > 300  # the text was drawn
    # A thick dark copy beneath the text as its outline runs off the strokes along the line.
    assert (darkest_nearby[strokes] <= 40).all()


def _two_poses():
    from types import SimpleNamespace

    from cornet.geometry import Camera, look_at
    from cornet.mesh import box_mesh

    camera = Camera(np.array([[800.0, 0, 160], [0, 800.0, 120], [0, 0, 1]]), 320, 240)
    box = box_mesh((60, 40, 30))
    best = look_at(np.array([250.0, -300.0, 280.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    other = look_at(np.array([250.0, -300.0, 280.0]), np.array([-70.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    poses = [SimpleNamespace(pose=p, score=s, confidence=c, inliers=n)
             for p, s, c, n in ((best, 0.71, 0.42, 9), (other, 0.40, 0.0, 5))]  # fmt: skip
    return np.full((240, 320, 3), 90, np.uint8), box, camera, poses


def test_the_estimate_overlay_draws_the_best_pose_in_its_colour_and_the_others_faint_only_when_asked():
    from cornet.draw import ESTIMATE_COLOR, draw_estimates, outline

    image, box, camera, poses = _two_poses()
    ring = cv2.dilate(outline(box, poses[1].pose, camera).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    ring &= ~cv2.dilate(outline(box, poses[0].pose, camera).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    ring[:40] = False  # away from the best pose's tag

    drawn = draw_estimates(image, box, camera, poses)
    assert (np.abs(drawn.astype(int) - ESTIMATE_COLOR).sum(axis=2) < 30).sum() > 200  # the best, in its colour
    assert (drawn[ring] == image[ring]).all()  # the other pose is left out
    assert (drawn[:40].min(axis=2) >= 200).sum() > 50  # the tag's text, score and confidence

    with_others = draw_estimates(image, box, camera, poses, others=True)
    changed = with_others[ring].astype(int) - image[ring]
    assert changed.max() > 40 and with_others[ring].max() < 255 * 0.6 + 90 * 0.4 + 2  # drawn, faint
    assert (image == 90).all()  # the input is not drawn on


def test_the_estimate_overlay_says_when_no_pose_was_found():
    from cornet.draw import draw_estimates

    image, box, camera, _ = _two_poses()
    drawn = draw_estimates(image, box, camera, [])
    assert (drawn[:30].min(axis=2) >= 200).sum() > 50 and (drawn[60:] == 90).all()
