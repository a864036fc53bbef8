"""Camera frames: the two routes to the gravity frame agree, projection inverts back-projection, uv."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.geometry.camera import (
    backproject,
    camera_from_pose,
    camera_to_gravity,
    object_to_gravity,
    padded_size,
    project_to_pixels,
    uv_for_grid_sample,
)

angles = st.floats(-np.pi, np.pi)
pitches = st.floats(-0.6, 0.6)
coords = st.floats(-3, 3)


@settings(max_examples=40, deadline=None)
@given(yaw=angles, pitch=pitches, cx=coords, cy=st.floats(0.5, 2.5), cz=coords, seed=st.integers(0, 2**16))
def test_pixel_route_and_object_route_agree(yaw, pitch, cx, cy, cz, seed):
    """A world point seen at pixel (r, c) with depth d back-projects to wrd2cam_rect * p_world."""
    K, w2r, rect_inv, ext = camera_from_pose([cx, cy, cz], yaw, pitch, 100.0, 60, 80)
    rng = np.random.default_rng(seed)
    rows, cols, d = rng.uniform(0, 59, 50), rng.uniform(0, 79, 50), rng.uniform(0.5, 8, 50)
    p_cv = backproject(K, rows, cols, d)  # (50, 3)
    p_world = (p_cv - ext[:3, 3]) @ ext[:3, :3]  # invert the OpenCV extrinsic
    via_pixels = camera_to_gravity(p_cv, w2r, rect_inv)
    via_objects = object_to_gravity(p_world, np.eye(4), w2r)
    np.testing.assert_allclose(via_pixels, via_objects, atol=1e-9)
    pix, z = project_to_pixels(via_pixels, K, w2r, rect_inv)
    np.testing.assert_allclose(pix, np.stack([rows, cols], 1), atol=1e-8)
    np.testing.assert_allclose(z, d, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(yaw=angles, pitch=pitches)
def test_gravity_frame_has_world_up_as_y_and_no_pitch(yaw, pitch):
    K, w2r, rect_inv, ext = camera_from_pose([1.0, 1.5, -2.0], yaw, pitch, 100.0, 60, 80)
    np.testing.assert_allclose(w2r[:3, :3] @ [0, 1, 0], [0, 1, 0], atol=1e-12)  # world up -> gravity +Y
    # the optical axis in the gravity frame points forward (+Z) and down by the pitch
    axis = camera_to_gravity(np.array([[0, 0, 1.0]]), w2r, rect_inv) - camera_to_gravity(np.zeros((1, 3)), w2r, rect_inv)
    np.testing.assert_allclose(axis[0], [0, -np.sin(pitch), np.cos(pitch)], atol=1e-12)
    # image right (+x in OpenCV) is gravity -X (the gravity frame's X points left)
    right = camera_to_gravity(np.array([[1.0, 0, 0]]), w2r, rect_inv) - camera_to_gravity(np.zeros((1, 3)), w2r, rect_inv)
    np.testing.assert_allclose(right[0], [-1, 0, 0], atol=1e-12)


def test_hand_worked_camera_without_pitch():
    """Camera at (0, 1.5, 0) looking along +Z: a point 2 m ahead, 0.5 m up projects above the centre."""
    K, w2r, rect_inv, _ = camera_from_pose([0, 1.5, 0], 0.0, 0.0, 100.0, 61, 81)
    np.testing.assert_allclose(rect_inv, np.eye(3))
    np.testing.assert_allclose(w2r[:3, 3], [0, -1.5, 0])
    pix, z = project_to_pixels(object_to_gravity([[0.0, 2.0, 2.0]], np.eye(4), w2r), K, w2r, rect_inv)
    np.testing.assert_allclose(pix[0], [30 - 100 * 0.5 / 2, 40])  # row = cy - f * 0.5 / 2 = 5
    np.testing.assert_allclose(z, [2.0])


def test_uv_for_grid_sample_on_the_padded_image():
    assert padded_size(484, 648) == (504, 672)
    uv = uv_for_grid_sample(np.array([[0, 0], [483, 647], [251.5, 335.5]]), 484, 648)
    np.testing.assert_allclose(uv[0], [0.5 / 672 * 2 - 1, 0.5 / 504 * 2 - 1], rtol=1e-6)
    np.testing.assert_allclose(uv[1], [647.5 / 672 * 2 - 1, 483.5 / 504 * 2 - 1], rtol=1e-6)
    np.testing.assert_allclose(uv[2], [0.0, 0.0], atol=1e-6)  # the centre of the padded 504 x 672 image
