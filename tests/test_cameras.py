"""Cameras: look-at poses, rigs, projection against kornia, JSON files and input checks."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from kornia.geometry.camera import project_points

from fitting.cameras import (
    camera_image_size,
    camera_ring,
    camera_sphere,
    check_cameras_match,
    check_in_front,
    intrinsics_from_fov,
    load_cameras,
    look_at,
    pinhole_cameras,
    project,
    save_cameras,
)


def _camera_centres(cams) -> torch.Tensor:
    R = cams.rotation_matrix
    t = cams.translation_vector[..., 0]
    return -(R.transpose(1, 2) @ t[..., None])[..., 0]


# -------------------------------------------------------------------------------- look_at


def test_look_at_gives_a_rotation_that_puts_the_target_on_the_optical_axis():
    eye = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    target = torch.tensor([0.2, 0.3, -0.1], dtype=torch.float64)
    R, t = look_at(eye, target)
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-12)
    assert torch.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert torch.allclose(R @ eye + t, torch.zeros(3, dtype=R.dtype), atol=1e-12)
    target_cam = R @ target + t
    assert torch.allclose(target_cam[:2], torch.zeros(2, dtype=R.dtype), atol=1e-12)
    assert float(target_cam[2]) == pytest.approx(float((target - eye).norm()))


def test_look_at_keeps_world_up_pointing_up_in_the_image():
    R, _ = look_at((3.0, 1.0, 0.7), (0.0, 0.0, 0.0), up=(0.0, 0.0, 2.0))
    up_cam = R @ torch.tensor([0.0, 0.0, 1.0], dtype=R.dtype)
    assert abs(float(up_cam[0])) < 1e-12  # no roll: up stays in the image's vertical plane
    assert float(up_cam[1]) < 0  # image y points down, so up has negative y


def test_look_at_is_opencv_x_right_y_down_z_forward():
    # Looking along +y with z up: image right is world +x, image down is world -z.
    R, t = look_at((0.0, -3.0, 0.0), (0.0, 0.0, 0.0))
    expected = torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=R.dtype)
    assert torch.equal(R, expected)
    assert torch.allclose(t, torch.tensor([0.0, 0.0, 3.0], dtype=t.dtype))


def test_look_at_batches_and_follows_tensor_dtype():
    eyes = torch.tensor([[0.0, -3.0, 1.0], [2.0, 2.0, 0.0]], dtype=torch.float32)
    R, t = look_at(eyes, (0.0, 0.0, 0.0))
    assert R.shape == (2, 3, 3) and t.shape == (2, 3) and R.dtype == torch.float32
    R1, t1 = look_at(eyes[1], (0.0, 0.0, 0.0))
    assert torch.allclose(R[1], R1) and torch.allclose(t[1], t1)
    R_np, _ = look_at(np.array([0.0, -3.0, 1.0]), [0, 0, 0])
    assert R_np.dtype == torch.float64


def test_look_at_rejects_eye_at_target_and_up_along_the_view():
    with pytest.raises(ValueError, match="eye equals target"):
        look_at((1.0, 2.0, 3.0), (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="up is parallel to the view direction"):
        look_at((0.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"index \(1,\)"):
        look_at(torch.tensor([[0.0, -3.0, 0.0], [0.0, 0.0, -2.0]]), (0.0, 0.0, 0.0))


# ------------------------------------------------------------------------ intrinsics, rigs


def test_intrinsics_from_fov_maps_the_fov_edge_to_the_image_edge():
    height, width = 30, 40
    K = intrinsics_from_fov(60.0, height, width)
    half = math.tan(math.radians(30.0))
    # A ray at the horizontal half-angle lands on the outer edge of the last pixel column.
    edge = K @ torch.tensor([half, 0.0, 1.0], dtype=K.dtype)
    assert float(edge[0]) == pytest.approx(width - 0.5)
    centre = K @ torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype)
    assert centre[:2].tolist() == [(width - 1) / 2, (height - 1) / 2]
    assert K[0, 0] == K[1, 1]


def test_camera_ring_places_cameras_on_the_circle_looking_at_the_target():
    target = torch.tensor([0.5, -0.2, 0.3], dtype=torch.float64)
    cams = camera_ring(6, 4.0, elevation_deg=30.0, target=target, image_size=(48, 64))
    assert cams.batch_size == 6 and camera_image_size(cams) == (48, 64)
    centres = _camera_centres(cams)
    offsets = centres - target
    assert torch.allclose(offsets.norm(dim=1), torch.full((6,), 4.0, dtype=torch.float64))
    elevation = torch.rad2deg(torch.asin(offsets[:, 2] / 4.0))
    assert torch.allclose(elevation, torch.full((6,), 30.0, dtype=torch.float64))
    azimuth = torch.rad2deg(torch.atan2(offsets[:, 1], offsets[:, 0]))
    steps = torch.remainder(azimuth.diff(), 360.0)
    assert torch.allclose(steps, torch.full((5,), 60.0, dtype=torch.float64))
    assert float(azimuth[0]) == pytest.approx(0.0, abs=1e-9)  # phase 0 on the +x side
    pixels, depth = project(cams, target[None])
    assert torch.allclose(pixels[:, 0], torch.tensor([31.5, 23.5], dtype=torch.float64))
    assert torch.allclose(depth[:, 0], torch.full((6,), 4.0, dtype=torch.float64))


def test_camera_ring_phase_rotates_the_ring():
    a = _camera_centres(camera_ring(4, 2.0, phase_deg=90.0, elevation_deg=0.0))
    assert torch.allclose(a[0], torch.tensor([0.0, 2.0, 0.0], dtype=a.dtype), atol=1e-12)


def test_camera_sphere_is_deterministic_and_avoids_the_poles():
    a = camera_sphere(50, 3.0, image_size=(16, 16))
    b = camera_sphere(50, 3.0, image_size=(16, 16))
    assert torch.equal(a.extrinsics, b.extrinsics)
    c = camera_sphere(50, 3.0, image_size=(16, 16), seed=1)
    assert torch.equal(c.extrinsics, camera_sphere(50, 3.0, image_size=(16, 16), seed=1).extrinsics)
    assert not torch.equal(a.extrinsics, c.extrinsics)
    centres = _camera_centres(a)
    assert torch.allclose(centres.norm(dim=1), torch.full((50,), 3.0, dtype=torch.float64))
    assert float(centres[:, 2].abs().max()) < 3.0 * (1 - 1e-3)
    # Nearly uniform: mean height ~ 0, and both hemispheres equally populated.
    assert abs(float(centres[:, 2].mean())) < 1e-9
    pixels, _ = project(a, torch.zeros(1, 3, dtype=torch.float64))
    assert torch.allclose(pixels[:, 0], torch.full((50, 2), 7.5, dtype=torch.float64))


# ------------------------------------------------------------------------------ projection


def test_project_matches_kornia_on_the_same_cameras():
    torch.manual_seed(0)
    cams = camera_sphere(5, 4.0, image_size=(40, 50), fov_deg=50.0)
    pts = torch.randn(7, 3, dtype=torch.float64)
    pixels, depth = project(cams, pts)
    assert pixels.shape == (5, 7, 2) and depth.shape == (5, 7)
    kornia_pixels = cams.project(pts.expand(5, 7, 3))
    assert torch.allclose(pixels, kornia_pixels, atol=1e-10)
    # The functional API on camera-frame points gives the same pixels and z is the depth.
    cam_pts = (cams.rotation_matrix @ pts.T).transpose(1, 2) + cams.translation_vector[..., 0][
        :, None
    ]
    assert torch.allclose(depth, cam_pts[..., 2])
    K = cams.intrinsics[:, None, :3, :3].expand(5, 7, 3, 3)
    assert torch.allclose(pixels, project_points(cam_pts, K), atol=1e-10)


def test_project_accepts_one_point_set_per_view_and_is_differentiable():
    cams = camera_ring(3, 3.0, image_size=(20, 20))
    pts = (0.1 * torch.randn(3, 4, 3, dtype=torch.float64)).requires_grad_(True)
    pixels, depth = project(cams, pts)
    for n in range(3):
        alone, alone_depth = project(cams, pts[n])
        assert torch.equal(pixels[n], alone[n]) and torch.equal(depth[n], alone_depth[n])
    assert torch.autograd.gradcheck(lambda p: project(cams, p)[0], (pts,))
    with pytest.raises(ValueError, match=r"\(P, 3\) or \(N, P, 3\) with N = 3"):
        project(cams, torch.zeros(2, 4, 3))


def test_pinhole_cameras_builds_kornia_matrices():
    K = intrinsics_from_fov(40.0, 24, 32)
    R, t = look_at(torch.tensor([[0.0, -3.0, 0.5], [3.0, 0.0, 0.5]]).double(), (0.0, 0.0, 0.0))
    cams = pinhole_cameras(K, R, t, 24, 32)
    assert cams.intrinsics.shape == (2, 4, 4) and cams.extrinsics.shape == (2, 4, 4)
    assert torch.equal(cams.intrinsics[1, :3, :3], K)
    assert torch.equal(cams.extrinsics[0, :3, :3], R[0])
    assert torch.equal(cams.extrinsics[0, :3, 3], t[0])
    assert cams.extrinsics[:, 3].tolist() == [[0.0, 0, 0, 1]] * 2
    assert cams.height.tolist() == [24.0, 24.0] and cams.width.tolist() == [32.0, 32.0]
    with pytest.raises(ValueError, match="R holds 2 cameras, expected 1 or 3"):
        pinhole_cameras(K, R, torch.zeros(3, 3), 24, 32)


# --------------------------------------------------------------------------------- checks


def test_check_cameras_match_says_expected_and_got():
    cams = camera_ring(4, 3.0, image_size=(30, 40))
    check_cameras_match(cams, (4, 30, 40))
    with pytest.raises(ValueError, match=r"expected 4 masks .* got 3"):
        check_cameras_match(cams, (3, 30, 40))
    with pytest.raises(ValueError, match=r"mask size \(40, 30\) .* \(H, W\) = \(30, 40\)"):
        check_cameras_match(cams, torch.Size([4, 40, 30]))
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        check_cameras_match(cams, (30, 40))


def test_check_in_front_names_the_camera_that_sees_points_behind_it():
    cams = camera_ring(4, 3.0, elevation_deg=0.0, image_size=(8, 8))  # camera 0 on +x
    pts = torch.tensor([[0.0, 0.0, 0.0], [3.5, 0.0, 0.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"camera 0: 1 of 2 points are not in front"):
        check_in_front(cams, pts)
    check_in_front(cams, pts[:1])


# ---------------------------------------------------------------------------------- files


def test_save_and_load_cameras_round_trip_exactly(tmp_path):
    cams = camera_sphere(7, 2.5, image_size=(33, 45), fov_deg=35.0, seed=3)
    path = save_cameras(cams, tmp_path / "cams.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cams.json"]  # no temporary left
    doc = json.loads(path.read_text())
    assert set(doc["cameras"][0]) == {"K", "R", "t", "height", "width"}
    back = load_cameras(path)
    assert torch.equal(back.intrinsics, cams.intrinsics)
    assert torch.equal(back.extrinsics, cams.extrinsics)
    assert camera_image_size(back) == (33, 45)


def _write(tmp_path, doc) -> str:
    path = tmp_path / "cams.json"
    path.write_text(json.dumps(doc))
    return str(path)


def test_load_cameras_names_the_file_and_the_bad_field(tmp_path):
    save_cameras(camera_ring(2, 3.0, image_size=(8, 8)), tmp_path / "cams.json")
    good = json.loads((tmp_path / "cams.json").read_text())

    bad = json.loads(json.dumps(good))
    bad["cameras"][1]["R"][0][0] = 2.0
    with pytest.raises(ValueError, match=r"cams\.json: cameras\[1\]\.R: not a rotation"):
        load_cameras(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    del bad["cameras"][0]["t"]
    with pytest.raises(ValueError, match=r"cams\.json: cameras\[0\]\.t: missing"):
        load_cameras(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["cameras"][0]["K"] = [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match=r"cameras\[0\]\.K: expected shape \(3, 3\)"):
        load_cameras(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["cameras"][1]["width"] = 9
    with pytest.raises(ValueError, match="all cameras must share one size"):
        load_cameras(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["cameras"][0]["height"] = 8.5
    with pytest.raises(ValueError, match=r"cameras\[0\]\.height: expected a positive integer"):
        load_cameras(_write(tmp_path, bad))
    (tmp_path / "cams.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"cams\.json: not valid JSON"):
        load_cameras(tmp_path / "cams.json")
    with pytest.raises(FileNotFoundError, match=r"missing\.json"):
        load_cameras(tmp_path / "missing.json")
