"""Silhouette rasterizers: hard coverage against exact shapes, soft against the dense reference,
gradients against finite differences, determinism, dtypes, back faces and input checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from kornia.geometry.camera import PinholeCamera
from meshes import icosahedron

import loopdiff
from fitting.cameras import camera_ring, look_at, pinhole_cameras
from fitting.raster import (
    SoftSilhouetteRenderer,
    cull_radius,
    dense_soft_silhouettes,
    hard_silhouettes,
    iou,
    soft_silhouettes,
)


def _frontal_camera(f: float, cx: float, cy: float, height: int, width: int) -> PinholeCamera:
    """Camera at the origin looking along +z (R = I, t = 0)."""
    K = torch.tensor([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return pinhole_cameras(K, torch.eye(3, dtype=torch.float64), torch.zeros(3), height, width)


def _on_plane(pixels: list[tuple[float, float]], z: float, f: float, cx: float, cy: float):
    """World points at depth ``z`` that project to the given ``(x, y)`` pixels."""
    return torch.tensor([[(x - cx) * z / f, (y - cy) * z / f, z] for x, y in pixels])


@pytest.fixture(scope="module")
def ball():
    """An 80-face icosphere seen by two cameras on 24×32 images (small enough for dense)."""
    ico = trimesh.creation.icosphere(subdivisions=1)
    v = torch.tensor(ico.vertices, dtype=torch.float64)
    f = torch.tensor(ico.faces, dtype=torch.int64)
    cams = camera_ring(2, 4.0, elevation_deg=25.0, fov_deg=35.0, image_size=(24, 32))
    return v, f, cams


# ------------------------------------------------------------------------- hard coverage


def test_hard_square_covers_exactly_the_pixel_centres_inside_it():
    f, cx, cy, z = 16.0, 7.3, 6.1, 2.0
    cam = _frontal_camera(f, cx, cy, height=14, width=17)
    corners = [(2.5, 4.5), (12.5, 4.5), (12.5, 9.5), (2.5, 9.5)]
    v = _on_plane(corners, z, f, cx, cy)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    mask = hard_silhouettes(v, faces, cam)[0]
    expected = torch.zeros(14, 17, dtype=torch.bool)
    expected[5:10, 3:13] = True  # rows 5..9 (y), columns 3..12 (x)
    assert torch.equal(mask, expected)


def test_hard_triangle_counts_centres_on_its_edges_as_inside():
    # Vertices on pixel centres (0, 0), (10, 0), (0, 4) with exact arithmetic: the centres
    # covered are the (row i, col j) with 4 j + 10 i <= 40 (edge included).
    cam = _frontal_camera(2.0, 0.0, 0.0, height=7, width=13)
    v = _on_plane([(0.0, 0.0), (10.0, 0.0), (0.0, 4.0)], 2.0, 2.0, 0.0, 0.0)
    mask = hard_silhouettes(v, torch.tensor([[0, 1, 2]]), cam)[0]
    i, j = np.mgrid[0:7, 0:13]
    expected = (4 * j + 10 * i <= 40) & (i >= 0) & (j >= 0)
    assert mask.sum() == 29
    assert np.array_equal(mask.numpy(), expected)


def _sphere_mask(K: np.ndarray, centre_cam: np.ndarray, radius: float, shape, shift=0.0):
    """Analytic silhouette of a sphere: pixel rays d = K⁻¹ (x, y, 1) with
    (d·c)² >= |d|² (|c|² - ρ²) and d·c > 0, at pixel centres x = j + shift, y = i."""
    i, j = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    rays = np.stack([j + shift, i, np.ones_like(i)], axis=-1) @ np.linalg.inv(K).T
    dc = rays @ centre_cam
    return (dc > 0) & (dc**2 >= (rays**2).sum(-1) * (centre_cam @ centre_cam - radius**2))


def test_hard_icosphere_silhouette_matches_the_analytic_ellipse():
    ico = trimesh.creation.icosphere(subdivisions=4)  # vertices on the unit sphere
    radius, centre = 0.8, np.array([0.3, -0.2, 0.4])
    v = torch.tensor(ico.vertices * radius + centre)
    # Non-square pixels and image, off-centre principal point, sphere off the optical axis:
    # a transposed axis, a swapped fx/fy or a half-pixel shift all break the match.
    K = np.array([[160.0, 0.0, 58.3], [0.0, 130.0, 44.7], [0.0, 0.0, 1.0]])
    eyes = torch.tensor([[3.0, -4.0, 1.5], [-2.5, 1.0, -3.0]], dtype=torch.float64)
    R, t = look_at(eyes, torch.zeros(3, dtype=torch.float64))
    cams = pinhole_cameras(torch.from_numpy(K), R, t, 90, 120)
    masks = hard_silhouettes(v, torch.tensor(ico.faces), cams).numpy()
    for n in range(2):
        c = R[n].numpy() @ centre + t[n].numpy()
        exact = _sphere_mask(K, c, radius, (90, 120))
        # The inscribed polyhedron's silhouette lies inside the sphere's (sagitta ~0.01 px).
        assert not (masks[n] & ~exact).any()
        assert (exact & ~masks[n]).sum() <= 3
        shifted = _sphere_mask(K, c, radius, (90, 120), shift=0.5)
        assert (shifted ^ masks[n]).sum() > 20  # the test would catch half a pixel
        assert 1000 < exact.sum() < 90 * 120 - 1000
        assert exact[0].sum() == exact[-1].sum() == exact[:, 0].sum() == exact[:, -1].sum() == 0


def test_hard_silhouette_of_a_closed_mesh_is_the_union_of_its_front_faces(ball):
    v, f, cams = ball
    keep = hard_silhouettes(v, f, cams)
    assert torch.equal(keep, hard_silhouettes(v, f, cams, backface="cull"))
    assert torch.equal(keep, hard_silhouettes(v, f.flip(1), cams))  # orientation-free
    assert keep.dtype == torch.bool and keep.shape == (2, 24, 32) and keep.any()


# ----------------------------------------------------------------------- soft vs reference


@pytest.mark.parametrize("backface", ["cull", "keep"])
def test_culled_soft_equals_dense_reference_for_small_eps(ball, backface):
    v, f, cams = ball
    x = v.clone().requires_grad_(True)
    w = torch.rand(2, 24, 32, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    culled = soft_silhouettes(x, f, cams, sigma=1.5, eps=1e-12, backface=backface)
    (g_culled,) = torch.autograd.grad((culled * w).sum(), x)
    dense = dense_soft_silhouettes(x, f, cams, sigma=1.5, backface=backface, chunk_pairs=5000)
    (g_dense,) = torch.autograd.grad((dense * w).sum(), x)
    assert (culled - dense).abs().max() < 1e-9
    assert torch.allclose(g_culled, g_dense, rtol=1e-7, atol=1e-9 * g_dense.abs().max())


def test_culling_error_is_of_the_order_of_eps(ball):
    v, f, cams = ball
    dense = dense_soft_silhouettes(v, f, cams)
    for eps in (1e-3, 1e-4):
        err = (soft_silhouettes(v, f, cams, eps=eps) - dense).abs().max()
        assert 0 < err < 10 * eps


@pytest.mark.parametrize("backface", ["cull", "keep"])
def test_soft_is_at_least_one_half_on_covered_centres_and_zero_far_away(ball, backface):
    v, f, cams = ball
    soft = soft_silhouettes(v, f, cams, backface=backface)
    hard = hard_silhouettes(v, f, cams, backface=backface)
    assert soft[hard].min() >= 0.5
    assert soft.min() >= 0 and soft.max() <= 1
    # Beyond the cull radius of every covered centre (a superset of the faces), exactly 0.
    r = cull_radius(1.0, 1e-4)
    grown = torch.nn.functional.max_pool2d(
        hard[:, None].float(), 2 * int(r) + 5, stride=1, padding=int(r) + 2
    )[:, 0]
    assert torch.all(soft[grown == 0] == 0)


# ------------------------------------------------------------------------------ gradients


def test_soft_gradcheck_on_a_tiny_mesh():
    cam = _frontal_camera(20.0, 5.6, 4.4, height=10, width=12)
    v = torch.tensor(
        [[-0.3, -0.25, 2.0], [0.35, -0.2, 2.1], [0.05, 0.3, 1.9], [0.4, 0.35, 2.2]],
        dtype=torch.float64,
    )
    faces = torch.tensor([[0, 2, 1], [1, 2, 3]])  # both facing the camera
    x = v.clone().requires_grad_(True)
    fn = lambda p: soft_silhouettes(p, faces, cam, sigma=2.0, eps=1e-12, backface="cull")  # noqa: E731
    assert fn(x).max() > 0.8 and fn(x).min() < 1e-2  # inside, edges and outside in view
    assert torch.autograd.gradcheck(fn, (x,), eps=1e-6, atol=1e-6)
    keep = lambda p: soft_silhouettes(p, faces, cam, sigma=2.0, eps=1e-12)  # noqa: E731
    assert torch.autograd.gradcheck(keep, (x,), eps=1e-6, atol=1e-6)


def test_soft_gradient_through_a_loop_tessellation_matches_finite_differences():
    v, f = icosahedron()
    surf = loopdiff.LoopSurface(torch.from_numpy(f))
    cams = camera_ring(2, 3.5, fov_deg=40.0, image_size=(32, 32))
    gen = torch.Generator().manual_seed(1)
    w = torch.rand(2, 32, 32, generator=gen, dtype=torch.float64)

    def loss(x: torch.Tensor) -> torch.Tensor:
        pts, tris = surf.tessellate(x, 2)
        return (soft_silhouettes(pts, tris, cams, eps=1e-12) * w).sum()

    x = torch.from_numpy(v).requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(x), x)
    assert grad.abs().max() > 0 and torch.isfinite(grad).all()
    u = torch.randn(x.shape, generator=gen, dtype=torch.float64)
    h = 1e-6
    with torch.no_grad():
        fd = (loss(x + h * u) - loss(x - h * u)) / (2 * h)
    assert float((grad * u).sum()) == pytest.approx(float(fd), rel=1e-5)


# ------------------------------------------------------------- determinism, dtypes, faces


def test_soft_is_bitwise_deterministic_across_runs_and_thread_counts(ball):
    v, f, cams = ball
    w = torch.rand(2, 24, 32, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    threads = torch.get_num_threads()
    results = []
    try:
        for n in (threads, threads, 1):
            torch.set_num_threads(n)
            x = v.clone().requires_grad_(True)
            s = soft_silhouettes(x, f, cams)
            (g,) = torch.autograd.grad((s * w).sum(), x)
            results.append((s, g))
    finally:
        torch.set_num_threads(threads)
    for s, g in results[1:]:
        assert torch.equal(s, results[0][0]) and torch.equal(g, results[0][1])


def test_soft_follows_the_dtype_of_the_vertices(ball):
    v, f, cams = ball
    s64 = soft_silhouettes(v, f, cams)
    x32 = v.float().requires_grad_(True)
    s32 = soft_silhouettes(x32, f, cams)
    s32.sum().backward()
    assert s64.dtype == torch.float64 and s32.dtype == torch.float32
    assert x32.grad is not None and x32.grad.dtype == torch.float32
    assert (s32.double() - s64).abs().max() < 1e-4
    d32 = dense_soft_silhouettes(v.float(), f, cams)
    assert d32.dtype == torch.float32 and (d32.double() - s64).abs().max() < 1e-3


def test_backface_cull_drops_faces_turned_away_from_the_camera():
    f, cx, cy = 10.0, 7.5, 7.5
    cam = _frontal_camera(f, cx, cy, height=16, width=16)
    v = _on_plane([(3.0, 3.0), (3.0, 12.0), (12.0, 3.0)], 2.0, f, cx, cy)
    front = torch.tensor([[0, 1, 2]])  # counter-clockwise seen from the camera
    back = front.flip(1)
    assert soft_silhouettes(v, front, cam, backface="cull").sum() > 30
    assert soft_silhouettes(v, back, cam, backface="cull").sum() == 0
    assert torch.equal(soft_silhouettes(v, back, cam), soft_silhouettes(v, front, cam))
    assert not hard_silhouettes(v, back, cam, backface="cull").any()


def test_keeping_back_faces_only_adds_coverage(ball):
    v, f, cams = ball
    cull = soft_silhouettes(v, f, cams, backface="cull")
    keep = soft_silhouettes(v, f, cams)
    assert torch.all(keep >= cull) and (keep - cull).max() > 0.01


def test_keeping_back_faces_makes_the_image_continuous_when_faces_flip():
    # A camera turning in 0.05° steps: faces flip between front and back at the contour.
    # With every face the image moves smoothly; culling adds or drops a sliver with D ≈ 1/2.
    ico = trimesh.creation.icosphere(subdivisions=1)
    v, f = torch.tensor(ico.vertices), torch.tensor(ico.faces)
    poses = [camera_ring(1, 3.0, elevation_deg=10.0, image_size=(32, 32), phase_deg=0.05 * k)
             for k in range(60)]  # fmt: skip

    def largest_step(backface: str) -> float:
        images = torch.stack([soft_silhouettes(v, f, cam, backface=backface) for cam in poses])
        return float(images.diff(dim=0).abs().max())

    assert largest_step("keep") < 0.01
    assert largest_step("cull") > 0.1


def test_one_mesh_per_view_equals_rendering_each_view_alone(ball):
    v, f, cams = ball
    shifted = torch.stack([v, v + torch.tensor([0.1, 0.0, -0.1], dtype=v.dtype)])
    both = soft_silhouettes(shifted, f, cams)
    one = soft_silhouettes(shifted[1], f, cams)
    assert torch.allclose(both[1], one[1], rtol=0, atol=1e-12)
    assert (both[0] - one[0]).abs().max() > 0.1


def test_renderer_module_calls_the_function(ball):
    v, f, cams = ball
    render = SoftSilhouetteRenderer(cams, sigma=0.7, eps=1e-5)
    assert torch.equal(render(v, f), soft_silhouettes(v, f, cams, sigma=0.7, eps=1e-5))
    assert "views=2" in repr(render) and "sigma=0.7" in repr(render)


# ---------------------------------------------------------------------------------- iou


def test_iou_of_bool_and_soft_masks():
    a = torch.tensor([[[1, 1, 0, 0]], [[0, 0, 0, 0]]], dtype=torch.bool)
    b = torch.tensor([[[1, 0, 1, 0]], [[0, 0, 0, 0]]], dtype=torch.bool)
    assert iou(a, b).tolist() == pytest.approx([1 / 3, 1.0])
    soft = torch.tensor([[[0.5, 1.0]]], dtype=torch.float64, requires_grad=True)
    value = iou(soft, torch.tensor([[[1.0, 1.0]]], dtype=torch.float64))
    assert float(value.detach()) == pytest.approx(0.75)
    value.sum().backward()
    assert soft.grad is not None and soft.grad[0, 0, 0] > 0


# --------------------------------------------------------------------------------- errors


def test_errors_name_what_is_wrong(ball):
    v, f, cams = ball
    behind = v.clone()
    behind[0] = torch.tensor([-5.0, 0.0, 0.0], dtype=v.dtype)  # behind camera 1 (azimuth 180°)
    with pytest.raises(ValueError, match="camera 1: 1 of 42 points are not in front"):
        soft_silhouettes(behind, f, cams)
    with pytest.raises(ValueError, match="camera 1"):
        hard_silhouettes(behind, f, cams)
    with pytest.raises(ValueError, match=r"faces index vertices 0..41, got indices in \[0, 42\]"):
        soft_silhouettes(v, torch.cat([f, torch.tensor([[0, 1, 42]])]), cams)
    with pytest.raises(ValueError, match="faces must be an integer tensor"):
        soft_silhouettes(v, f.double(), cams)
    with pytest.raises(ValueError, match="sigma must be positive"):
        soft_silhouettes(v, f, cams, sigma=0.0)
    with pytest.raises(ValueError, match=r"eps must lie in \(0, 0.5\)"):
        soft_silhouettes(v, f, cams, eps=0.5)
    with pytest.raises(ValueError, match="backface must be 'cull', 'keep' or 'contour'"):
        soft_silhouettes(v, f, cams, backface="front")  # type: ignore[arg-type]
    mixed = PinholeCamera(
        cams.intrinsics, cams.extrinsics, torch.tensor([24.0, 30.0]), cams.width.clone()
    )
    with pytest.raises(ValueError, match="share one image size"):
        soft_silhouettes(v, f, mixed)
    with pytest.raises(ValueError, match=r"\(V, 3\) or \(N, V, 3\)"):
        soft_silhouettes(v[:, :2], f, cams)
