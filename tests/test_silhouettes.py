"""fit_silhouettes and its losses: a sphere's radius from masks, unbiased soft contours, inputs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
import trimesh
from scipy.ndimage import binary_erosion

import fitting
from fitting.cameras import camera_sphere, project
from fitting.raster import hard_silhouettes, soft_silhouettes
from fitting.silhouette_losses import (
    adjacent_triangles,
    distance_transforms,
    hull_loss,
    mask_pyramid,
    normal_consistency,
    scale_cameras,
    sigma_schedule,
    soft_iou_loss,
)


@pytest.fixture(scope="module")
def sphere_views():
    ico = trimesh.creation.icosphere(subdivisions=4)
    truth = torch.tensor(ico.vertices * 0.3)
    faces = torch.tensor(ico.faces)
    cams = camera_sphere(8, 2.0, fov_deg=35, image_size=(96, 96))
    return truth, faces, cams, hard_silhouettes(truth, faces, cams)


@pytest.mark.parametrize(("margin", "radius_range"), [(1.0, (0.297, 0.303)), (0.5, (0.294, 0.3))])
def test_fit_recovers_a_spheres_radius_from_its_masks(sphere_views, margin, radius_range):
    # With the hull term's default ½ px margin the fit is pulled inward by a fraction of a pixel
    # (0.4 px here: the trade-off documented in SilhouetteWeights); with 1 px it is within a
    # third of a pixel (0.003) of the truth.
    _, _, cams, masks = sphere_views
    start = trimesh.creation.icosphere(subdivisions=2)
    res = fitting.fit_silhouettes(
        masks,
        cams,
        init=(np.asarray(start.vertices) * 0.4, np.asarray(start.faces)),
        # 120 steps: the hull term's ramp-in slows a start this far outside (IoU 0.975 after
        # 80 steps, 0.989 without the term)
        stages=((1, 120),),
        eval_every=10,
        learning_rate=3e-3,  # far start: larger steps than the visual-hull default
        weights=fitting.SilhouetteWeights(hull_margin=margin),
    )
    pts, _ = res.surface.tessellate(torch.from_numpy(res.vertices), 2)
    radius = pts.norm(dim=1)
    assert radius_range[0] < float(radius.mean()) < radius_range[1]
    assert float(radius.std()) < 0.006
    assert res.metrics["iou"] > 0.98
    measured = [h["iou"] for h in res.history if "iou" in h]
    assert measured[0] < 0.8 < measured[-1]


def test_contour_soft_silhouette_is_unbiased_and_full_inside(sphere_views):
    truth, faces, cams, masks = sphere_views
    soft = soft_silhouettes(truth, faces, cams, sigma=0.5, backface="contour")
    # S = 1/2 on the contour, symmetric about it: the soft area equals the hard one.
    assert abs(float(soft.sum() / masks.sum()) - 1.0) < 0.01
    assert float(soft[masks].min()) >= 0.5 - 1e-9
    inner = torch.from_numpy(np.stack([binary_erosion(m, iterations=3) for m in masks.numpy()]))
    assert bool((soft[inner] == 1.0).all())


def test_soft_iou_loss_is_smallest_at_the_true_size(sphere_views):
    truth, faces, cams, masks = sphere_views
    losses = [
        float(
            soft_iou_loss(
                soft_silhouettes(truth * s, faces, cams, sigma=0.5, backface="contour"),
                masks.double(),
            )
        )
        for s in (0.98, 1.0, 1.02)
    ]
    assert losses[1] < losses[0] and losses[1] < losses[2]


def test_contour_gradients_match_finite_differences():
    ico = trimesh.creation.icosphere(subdivisions=1)
    v = torch.tensor(ico.vertices, dtype=torch.float64, requires_grad=True)
    f = torch.tensor(ico.faces)
    cams = camera_sphere(2, 4.0, fov_deg=30, image_size=(16, 16))

    def render(x):
        return soft_silhouettes(x, f, cams, sigma=2.0, backface="contour", eps=1e-9)

    assert torch.autograd.gradcheck(render, (v,), eps=1e-6, atol=1e-5)


def test_hull_loss_measures_how_far_points_project_outside():
    mask = torch.zeros(1, 32, 32, dtype=torch.float64)
    mask[0, 8:24, 8:24] = 1.0  # pixel centres 8..23: the contour is at 7.5 and 23.5
    outside, _ = distance_transforms(mask)
    # inside, just beyond the last inside centre (within the margin), 4 pixels right of it,
    # between two centres
    pix = torch.tensor(
        [[[15.0, 15.0], [23.25, 15.0], [27.0, 15.0], [27.5, 15.0]]], dtype=torch.float64
    )
    pix.requires_grad_(True)
    loss = hull_loss(pix, outside, 32.0)
    # margin ½ px, pseudo-Huber 2(√(1 + r²) − 1) beyond it: r = 4 − ½ and 4.5 − ½
    rho = [2 * (np.sqrt(1 + r * r) - 1) for r in (3.5, 4.0)]
    assert float(loss.detach()) == pytest.approx(sum(rho) / 4 / 32**2, rel=1e-12)
    loss.backward()
    assert pix.grad is not None
    assert float(pix.grad[0, :2].abs().max()) == 0.0  # no force on points already inside
    # descent moves the outside points left, towards the square
    assert float(pix.grad[0, 2, 0]) > 0 and float(pix.grad[0, 3, 0]) > 0


def test_hull_loss_is_near_zero_on_the_true_surface(sphere_views):
    truth, _, cams, masks = sphere_views
    outside, _ = distance_transforms(masks.double())
    scales = (0.98, 1.0, 1.05, 1.10)
    losses = [float(hull_loss(project(cams, truth * s)[0], outside, 96.0)) for s in scales]
    # the truth projects within a pixel of the masks' edges, mostly within the ½ px margin: it
    # costs 1 % of what a 5 % larger sphere (~1.2 px beyond the masks) does; a smaller one nothing
    assert losses[0] == 0.0
    assert 0.0 < losses[1] < 0.02 * losses[2] < losses[3]


def test_normal_consistency_of_folds_planes_and_spheres():
    # two triangles sharing the edge (0, 1): in a plane, at a right angle, folded flat
    tris = np.array([[0, 1, 2], [1, 0, 3]])
    pairs = torch.from_numpy(adjacent_triangles(tris))
    assert pairs.tolist() == [[0, 1]]
    t = torch.from_numpy(tris)

    def cost(p3):
        pts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], p3], dtype=torch.float64)
        return float(normal_consistency(pts, t, pairs))

    assert cost([0.5, -1, 0]) == pytest.approx(0.0, abs=1e-15)  # coplanar, consistent
    assert cost([0.5, 0, 1]) == pytest.approx(1.0)  # a right angle
    assert cost([0.5, 1, 0]) == pytest.approx(2.0)  # folded back onto the first
    # a finer sphere is smoother; every edge of a closed mesh is shared once
    costs = []
    for k in (1, 3):
        ico = trimesh.creation.icosphere(subdivisions=k)
        pr = adjacent_triangles(ico.faces)
        assert len(pr) == len(ico.edges_unique)
        pts = torch.tensor(ico.vertices)
        costs.append(float(normal_consistency(pts, torch.tensor(ico.faces), torch.from_numpy(pr))))
    assert costs[1] < costs[0] / 10
    pts = torch.tensor(
        ico.vertices * (1 + 0.05 * np.random.default_rng(0).random((len(ico.vertices), 1)))
    )
    pts.requires_grad_(True)
    f = torch.tensor(ico.faces)
    assert torch.autograd.gradcheck(
        lambda p: normal_consistency(p, f, torch.from_numpy(pr)), (pts,)
    )


def test_pyramid_cameras_see_the_downsampled_masks(sphere_views):
    truth, faces, cams, masks = sphere_views
    coarse = mask_pyramid(masks.double(), 1)[1]
    small = hard_silhouettes(truth, faces, scale_cameras(cams, 48, 48))
    agree = ((coarse >= 0.5) == small).double().mean()
    assert coarse.shape == (8, 48, 48) and float(agree) > 0.98


def test_sigma_schedule_narrows_then_holds():
    values = [sigma_schedule(k, 10, 4.0, 0.5) for k in range(10)]
    assert values[0] == 4.0 and values[-1] == pytest.approx(0.5)
    assert all(a >= b for a, b in itertools.pairwise(values))


def test_bad_inputs_name_the_problem(sphere_views):
    _, _, cams, masks = sphere_views
    with pytest.raises(ValueError, match="expected 8 masks"):
        fitting.fit_silhouettes(masks[:5], cams)
    empty = masks.clone()
    empty[3] = False
    with pytest.raises(ValueError, match="mask 3 is empty"):
        fitting.fit_silhouettes(empty, cams)
    with pytest.raises(ValueError, match="one size"):
        fitting.load_masks([np.ones((4, 4)), np.ones((5, 4))])
    with pytest.raises(ValueError, match="method"):
        fitting.fit_silhouettes(masks, cams, method="sgd")
    # An open control mesh (an icosphere without its top cap): the contour silhouette assumes
    # a closed surface, so the fit refuses it and names a boundary edge.
    ico = trimesh.creation.icosphere(subdivisions=2)
    bowl = trimesh.Trimesh(ico.vertices * 0.3, ico.faces[ico.triangles_center[:, 2] < 0.5])
    bowl.remove_unreferenced_vertices()
    with pytest.raises(ValueError, match=r"closed control mesh: edge \(\d+, \d+\) of face \d+"):
        fitting.fit_silhouettes(masks, cams, init=(bowl.vertices, bowl.faces))


def test_interrupt_keeps_the_best_mesh_on_disk(sphere_views, tmp_path, monkeypatch):
    _, _, cams, masks = sphere_views
    from fitting import silhouettes as module

    calls = {"n": 0}
    real = module._loss

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 30:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "_loss", flaky)
    start = trimesh.creation.icosphere(subdivisions=2)
    res = fitting.fit_silhouettes(
        masks,
        cams,
        init=(np.asarray(start.vertices) * 0.4, np.asarray(start.faces)),
        stages=((1, 60),),
        eval_every=5,
        checkpoint_every=5,
        outdir=tmp_path,
    )
    assert res.metrics["status"] == "interrupted"
    saved = np.load(tmp_path / "checkpoint.npz")
    assert np.array_equal(saved["vertices"], res.vertices)
    for name in ("control.obj", "limit.ply", "metrics.json", "overlays.png", "convergence.png"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_default_schedule_follows_how_close_the_start_is(sphere_views, monkeypatch):
    _, _, cams, masks = sphere_views
    from fitting import silhouettes as module

    monkeypatch.setattr(module, "FAR_STAGES", ((2, 4), (1, 3)))
    monkeypatch.setattr(module, "DEFAULT_STAGES", ((1, 5),))
    far = trimesh.creation.icosphere(subdivisions=2)
    res = fitting.fit_silhouettes(
        masks, cams, init=(np.asarray(far.vertices) * 0.6, np.asarray(far.faces))
    )
    assert [h["stage"] for h in res.history] == [0] * 4 + [1] * 3
    near = fitting.fit_silhouettes(masks, cams)  # the visual hull: already close
    assert [h["stage"] for h in near.history] == [0] * 5
