"""Initial control meshes from points (fitting.init.initial_mesh) and from the user.

Oracles are independent of the code under test: the Euler characteristic from counting unique
edges, closedness from loopdiff's own validation, distances to analytic surfaces (sphere, torus)
and, for the real bunny scan, exact point-to-mesh distances from trimesh.  Tests marked ``data``
use ``../shared/data/bunny-scans`` and skip cleanly when it is absent.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

import loopdiff
from fitting.init import _quadric_collapse, initial_mesh, mesh_from_user
from loopdiff import MeshTopology, TopologyError

BUNNY_CONF = Path(__file__).resolve().parents[2] / "shared" / "data" / "bunny-scans" / "bun.conf"
BUNNY_DIAGONAL = 0.2502  # of the Stanford reconstruction, ../shared/data/README.md


# ------------------------------------------------------------------------------------ helpers
def sphere_points(n: int, rng: np.random.Generator) -> np.ndarray:
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def torus_points(n: int, big: float, small: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform by area: accept the tube angle v with probability (R + r cos v) / (R + r)."""
    out: list[np.ndarray] = []
    while sum(len(o) for o in out) < n:
        u, v = rng.uniform(0, 2 * np.pi, (2, n))
        keep = rng.uniform(0, big + small, n) < big + small * np.cos(v)
        u, v = u[keep], v[keep]
        ring = big + small * np.cos(v)
        out.append(np.stack([ring * np.cos(u), ring * np.sin(u), small * np.sin(v)], axis=1))
    return np.concatenate(out)[:n]


def torus_distance(x: np.ndarray, big: float, small: float) -> np.ndarray:
    q = np.hypot(x[:, 0], x[:, 1]) - big
    return np.abs(np.hypot(q, x[:, 2]) - small)


def euler_characteristic(faces: np.ndarray) -> int:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(e, axis=1), axis=0)
    return int(np.unique(faces).size - len(edges) + len(faces))


def check_closed_mesh(v: np.ndarray, f: np.ndarray, euler: int, components: int = 1) -> None:
    """Closed, manifold, oriented, valence >= 3, every component outward, no unused vertex,
    given Euler characteristic and number of components."""
    assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3
    assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3
    assert np.isfinite(v).all()
    assert np.array_equal(np.unique(f), np.arange(len(v))), "unused vertices"
    topo = MeshTopology.from_faces(f, len(v))  # raises on boundary / non-manifold / valence
    assert topo.valence.min() >= 3
    loopdiff.LoopSurface(f, len(v))
    assert euler_characteristic(f) == euler
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    parts = mesh.split(only_watertight=False)
    assert len(parts) == components
    for part in parts:
        assert part.volume > 0, "faces must be counter-clockwise seen from outside"


# --------------------------------------------------------------------------- synthetic shapes
def test_sphere_gives_closed_genus_0_mesh_of_the_requested_size():
    pts = sphere_points(20_000, np.random.default_rng(1))
    v, f = initial_mesh(pts, 2000)
    check_closed_mesh(v, f, euler=2)
    assert abs(len(f) - 2000) <= 0.05 * 2000
    deviation = np.abs(np.linalg.norm(v, axis=1) - 1.0)
    assert deviation.max() < 0.02 * 2.0  # diameter 2
    assert deviation.mean() < 0.002 * 2.0


def test_torus_gives_genus_1():
    big, small = 1.0, 0.35
    pts = torus_points(30_000, big, small, np.random.default_rng(2))
    v, f = initial_mesh(pts, 1500, resolution=0.035)  # diagonal / 110
    check_closed_mesh(v, f, euler=0)
    assert abs(len(f) - 1500) <= 0.05 * 1500
    assert torus_distance(v, big, small).max() < 0.02 * 2 * (big + small)


def test_sphere_with_a_hole_is_closed_and_follows_the_data():
    pts = sphere_points(20_000, np.random.default_rng(3))
    pts = pts[pts[:, 2] < 0.7]  # a cap of radius 0.71 removed
    v, f = initial_mesh(pts, 2000, resolution=0.035)  # diagonal / 100, for speed
    check_closed_mesh(v, f, euler=2)
    # Where there are points, the mesh is on the sphere; across the hole it is a cap.
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), pts[::5])
    assert np.sqrt(np.mean(dist**2)) < 0.003 * 2.0
    below = v[:, 2] < 0.6
    assert np.abs(np.linalg.norm(v[below], axis=1) - 1.0).max() < 0.02 * 2.0
    assert v[:, 2].max() < 1.0  # the cap bridges the hole, it does not invent a dome


def test_outliers_do_not_add_components_or_bumps():
    rng = np.random.default_rng(4)
    sphere = sphere_points(20_000, rng)
    pts = np.concatenate([sphere, rng.uniform(-1.0, 1.0, (1000, 3))])  # 5 % outliers
    rng.shuffle(pts)
    v, f = initial_mesh(pts, 2000, resolution=0.035)
    check_closed_mesh(v, f, euler=2)  # includes: a single component
    assert np.abs(np.linalg.norm(v, axis=1) - 1.0).max() < 0.02 * 2.0


def test_few_faces_keep_the_genus():
    pts = torus_points(20_000, 1.0, 0.4, np.random.default_rng(5))
    v, f = initial_mesh(pts, 300, resolution=0.03)
    check_closed_mesh(v, f, euler=0)
    assert abs(len(f) - 300) <= 0.05 * 300


def test_explicit_resolution_and_closing():
    pts = sphere_points(10_000, np.random.default_rng(6))
    pts = pts[pts[:, 2] < 0.8]  # a hole of radius 0.6
    v, f = initial_mesh(pts, 800, resolution=0.04, closing=0.7, refine=0)
    check_closed_mesh(v, f, euler=2)
    # Too small for the hole: surface="closed" refuses; by default the points are meshed as
    # what they then are, a sphere with a hole (tests/test_sheet.py checks such meshes).
    with pytest.raises(ValueError, match="closing"):
        initial_mesh(pts, 800, resolution=0.05, closing=0.1, surface="closed")
    with pytest.warns(RuntimeWarning, match="open surface"):
        v, f = initial_mesh(pts, 800, resolution=0.05, closing=0.1)
    MeshTopology.from_faces(f, len(v), allow_boundary=True)
    assert euler_characteristic(f) == 1  # a disk
    assert np.abs(np.linalg.norm(v, axis=1) - 1.0).max() < 0.05


def test_thin_closed_object_without_a_cavity():
    box = trimesh.creation.box((1.0, 1.0, 0.06))
    pts = trimesh.sample.sample_surface(box, 20_000, seed=9)[0]
    v, f = initial_mesh(pts, 1000, resolution=0.012)  # no cavity at the coarse scale
    check_closed_mesh(v, f, euler=2)
    assert np.abs(v[:, 2]).max() < 0.03 + 0.01
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(0.06, rel=0.1)


@pytest.mark.parametrize("surface", ["auto", "closed"])
def test_a_rod_thinner_than_the_voxels_is_meshed_closed_on_a_finer_grid(surface):
    # Radius 0.05, length 10: at the default voxel size (0.067) the rod's closing vanishes and
    # its shell is no sheet either; a finer grid resolves it.
    rod = trimesh.creation.cylinder(radius=0.05, height=10.0, sections=64)
    pts = np.asarray(trimesh.sample.sample_surface(rod, 20_000, seed=3)[0])
    with pytest.warns(RuntimeWarning, match="thin closed object"):
        v, f = initial_mesh(pts, 1000, surface=surface)
    check_closed_mesh(v, f, euler=2)
    radial = np.linalg.norm(v[:, :2], axis=1)
    assert np.abs(v[:, 2]).max() < 5.05 and radial.max() < 0.07
    volume = trimesh.Trimesh(v, f, process=False).volume
    assert volume == pytest.approx(np.pi * 0.05**2 * 10, rel=0.2)


def test_the_mesh_does_not_depend_on_the_units_or_position_of_the_points():
    """The same points in metres, millimetres and far from the origin give meshes equally close
    to them.  fast_simplification's absolute error thresholds made the mesh of the points at a
    thousandth of their size (diagonal ~0.004) twice as far: 7.6e-3 against 4.1e-3 here."""
    s = trimesh.creation.icosphere(4)
    v = np.asarray(s.vertices)
    v = v * (1 + 0.2 * np.sin(3 * v[:, [0]]) * np.cos(2 * v[:, [1]]))
    pts = np.asarray(trimesh.Trimesh(v, s.faces).sample(20_000, seed=2))
    rms = []
    for scale, offset in [(1.0, 0.0), (1e-3, 0.0), (1e-3, 50.0), (1e3, 1e5)]:
        verts, faces = initial_mesh(pts * scale + offset, faces=300, seed=0)
        mesh = trimesh.Trimesh((verts - offset) / scale, faces, process=False)
        rms.append(float(np.sqrt(np.mean(trimesh.proximity.closest_point(mesh, pts)[1] ** 2))))
    assert max(rms) < 1.05 * min(rms), rms


def test_is_deterministic():
    pts = sphere_points(3000, np.random.default_rng(7))
    a = initial_mesh(pts, 400, seed=3, resolution=0.05)
    b = initial_mesh(pts, 400, seed=3, resolution=0.05)
    assert np.array_equal(a[1], b[1]) and np.allclose(a[0], b[0])


def test_careful_decimator_keeps_topology():
    ico = trimesh.creation.icosphere(subdivisions=2)  # 320 faces
    v, f = _quadric_collapse(np.asarray(ico.vertices), np.asarray(ico.faces, np.int64), 60)
    check_closed_mesh(v, f, euler=2)
    assert len(f) == 60
    assert np.abs(np.linalg.norm(v, axis=1) - 1.0).max() < 0.1
    # A tetrahedron is as far as a sphere can go.
    v, f = _quadric_collapse(np.asarray(ico.vertices), np.asarray(ico.faces, np.int64), 2)
    check_closed_mesh(v, f, euler=2)
    assert len(f) == 4
    # A torus keeps its handle however far it is pushed.
    tor = trimesh.creation.torus(
        major_radius=1.0, minor_radius=0.3, major_sections=24, minor_sections=12
    )
    v, f = _quadric_collapse(np.asarray(tor.vertices), np.asarray(tor.faces, np.int64), 2)
    check_closed_mesh(v, f, euler=0)


def test_careful_decimator_does_not_join_two_boundary_loops():
    # A thin annulus (one ring of faces between its two boundary loops): every inner edge
    # joins a vertex of one loop to one of the other.  Collapsing such an edge passes the link
    # condition of the virtual-vertex closing but pinches the loops together into a bow-tie
    # (the beetle's vertices at 1,000 faces failed so).
    from fitting.sheet import boundary_loops

    n = 40
    angle = 2 * np.pi * np.arange(n) / n
    ring = np.c_[np.cos(angle), np.sin(angle), np.zeros(n)]
    v0 = np.concatenate([ring, 1.1 * ring])
    f0 = np.concatenate(
        [
            np.c_[np.arange(n), (np.arange(n) + 1) % n, n + np.arange(n)],
            np.c_[(np.arange(n) + 1) % n, n + (np.arange(n) + 1) % n, n + np.arange(n)],
        ]
    ).astype(np.int64)
    v, f = _quadric_collapse(v0, f0, 2)  # as far as it goes
    MeshTopology.from_faces(f, len(v), allow_boundary=True)  # no bow-tie
    assert len(boundary_loops(f)) == 2 and len(f) < len(f0) / 4


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("points", "match"),
    [
        (np.zeros((0, 3)), "empty"),
        (np.zeros((100, 2)), r"shape \(N, 3\)"),
        (np.array([[0.0, 0.0, 0.0]] * 50 + [[np.nan, 0.0, 0.0]]), "NaN"),
        (np.array([[0.0, 0.0, np.inf]] * 50), "NaN or Inf"),
        (np.ones((100, 3)), "identical"),
        (np.eye(3), "at least 10"),
        ("not points", "array"),
    ],
)
def test_bad_points_raise_value_error(points, match):
    with pytest.raises(ValueError, match=match):
        initial_mesh(points, 100)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"faces": 10}, "at least 20"),
        ({"faces": 2000.5}, "integer"),
        ({"resolution": -1.0}, "resolution"),
        ({"closing": float("nan")}, "closing"),
        ({"refine": -1}, "refine"),
        ({"surface": "solid"}, "surface"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    pts = sphere_points(1000, np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        initial_mesh(pts, **kwargs)


def test_points_that_enclose_nothing_raise_value_error_when_closed_is_asked_for():
    rng = np.random.default_rng(8)
    plane = np.c_[rng.uniform(-1, 1, (5000, 2)), np.zeros(5000)]
    with pytest.raises(ValueError, match="enclose"):
        initial_mesh(plane, 500, surface="closed")


# ------------------------------------------------------------------------- mesh_from_user
def unmerged_icosphere() -> tuple[np.ndarray, np.ndarray]:
    """An icosphere with its own copy of every vertex for every face (a 'triangle soup')."""
    ico = trimesh.creation.icosphere(subdivisions=1)
    soup = np.asarray(ico.vertices)[np.asarray(ico.faces)].reshape(-1, 3)
    return soup, np.arange(len(soup)).reshape(-1, 3)


def test_mesh_from_user_merges_duplicates_and_drops_degenerate_faces():
    v, f = unmerged_icosphere()
    nf = len(f)
    # A face that collapses once duplicates merge, and one that repeats an index outright.
    v = np.vstack([v, v[f[0, 0]]])
    f = np.vstack([f, [f[0, 0], len(v) - 1, f[0, 1]], [f[1, 0], f[1, 0], f[1, 2]]])
    vv, ff = mesh_from_user(v, f)
    assert len(vv) == 42 and len(ff) == nf
    check_closed_mesh(vv, ff, euler=2)


def test_mesh_from_user_flips_an_inside_out_mesh():
    ico = trimesh.creation.icosphere(subdivisions=1)
    vv, ff = mesh_from_user(ico.vertices, np.asarray(ico.faces)[:, ::-1])
    check_closed_mesh(vv, ff, euler=2)


def test_mesh_from_user_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    ico = trimesh.creation.icosphere(subdivisions=1)
    vv, ff = mesh_from_user(torch.tensor(ico.vertices), torch.tensor(ico.faces))
    check_closed_mesh(vv, ff, euler=2)


def test_mesh_from_user_keeps_an_open_mesh_and_its_orientation():
    ico = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    for faces in (f[1:], f[1:, ::-1]):  # either orientation of an open mesh is legitimate
        vv, ff = mesh_from_user(v, faces)
        assert len(ff) == len(faces)
        np.testing.assert_array_equal(vv[ff], v[faces])


def test_mesh_from_user_errors_name_the_problem():
    ico = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(TopologyError, match="orientation"):
        mesh_from_user(v, flipped)
    with pytest.raises(TopologyError, match="non-manifold"):
        mesh_from_user(v, np.vstack([f, f[:1]]))
    with pytest.raises(TopologyError):
        mesh_from_user(v, f + len(v))  # out of range
    with pytest.raises(TopologyError, match="face 1"):
        mesh_from_user(v, [[0, 1, 2], [0, 1]])  # ragged
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="vertex 3"):
        mesh_from_user(bad, f)
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        mesh_from_user(v[:, :2], f)


# ------------------------------------------------------------------------- the real bunny
def load_bunny_scans(conf: Path) -> np.ndarray:
    """Merged world-space points of the Stanford scans (``p @ R.as_matrix() + t``)."""
    try:
        from fitting.scans import load_registered
    except ImportError:
        load_registered = None
    if load_registered is not None:
        return load_registered(conf)[0]
    clouds = []
    for line in conf.read_text().splitlines():
        tok = line.split()
        if not tok or tok[0] != "bmesh":
            continue
        with open(conf.parent / tok[1], "rb") as fh:
            count = 0
            for raw in fh:
                text = raw.decode("ascii").strip()
                if text.startswith("element vertex"):
                    count = int(text.split()[2])
                if text == "end_header":
                    break
            p = np.loadtxt(fh, max_rows=count, usecols=(0, 1, 2))
        rot = Rotation.from_quat(np.array(tok[5:9], dtype=float)).as_matrix()
        clouds.append(p @ rot + np.array(tok[2:5], dtype=float))
    return np.concatenate(clouds)


@pytest.fixture(scope="module")
def bunny_points() -> np.ndarray:
    if not BUNNY_CONF.exists():
        pytest.skip(f"bunny scans not found at {BUNNY_CONF.parent} (see ../shared/data)")
    pts = load_bunny_scans(BUNNY_CONF)
    assert len(pts) == 362_272
    return pts


@pytest.mark.data
def test_bunny_scan_gives_a_close_closed_genus_0_mesh(bunny_points, record_property):
    pts = bunny_points
    start = time.perf_counter()
    v, f = initial_mesh(pts, 2000)
    seconds = time.perf_counter() - start
    check_closed_mesh(v, f, euler=2)
    assert abs(len(f) - 2000) <= 100
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), pts[::10])
    rms = float(np.sqrt(np.mean(dist**2)) / BUNNY_DIAGONAL)
    record_property("rms_over_diagonal", rms)
    record_property("seconds", seconds)
    print(f"bunny: {len(f)} faces in {seconds:.2f} s, RMS / diagonal = {rms:.3e}")
    assert rms < 2e-3


@pytest.mark.data
def test_bunny_scan_coarse_mesh_stays_manifold(bunny_points):
    # At a few hundred faces the ears are a triangle or two wide: fast_simplification tends to
    # leave non-manifold edges there (it does at this resolution), and the careful decimator
    # has to finish the job.
    v, f = initial_mesh(bunny_points, 300, resolution=0.0025)
    check_closed_mesh(v, f, euler=2)
    assert abs(len(f) - 300) <= 15


def _two_spheres(rng: np.random.Generator, small_radius: float, small_points: int):
    """A unit sphere at the origin and a smaller one centred at (3, 0, 0): points, distance."""
    big = sphere_points(12_000, rng)
    small = small_radius * sphere_points(small_points, rng) + [3.0, 0.0, 0.0]

    def distance(x: np.ndarray) -> np.ndarray:
        to_big = np.abs(np.linalg.norm(x, axis=1) - 1.0)
        to_small = np.abs(np.linalg.norm(x - [3.0, 0.0, 0.0], axis=1) - small_radius)
        return np.minimum(to_big, to_small)

    return np.concatenate([big, small]), distance


def test_separate_parts_each_get_a_closed_component():
    # Two spheres far apart, the smaller (radius 0.6, 36 % of the larger's area) with 40 % of
    # the points: both are meshed, each closed and outward, the faces shared by area.
    import warnings

    pts, distance = _two_spheres(np.random.default_rng(9), 0.6, 8_000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # in particular no coverage warning
        v, f = initial_mesh(pts, 1000)
    check_closed_mesh(v, f, euler=4, components=2)
    on_small = v[f[:, 0], 0] > 1.5
    assert 0.15 < on_small.mean() < 0.4  # area share 0.36 / 1.36 = 0.26
    assert distance(v).max() < 0.02 * 2.0


def test_separate_parts_are_fitted_together():
    import torch

    import fitting

    pts, distance = _two_spheres(np.random.default_rng(11), 0.6, 8_000)
    res = fitting.fit_points(pts, faces=1000, iterations=4)
    limit = res.surface.tessellation(2)
    x = res.surface(
        torch.from_numpy(res.vertices), torch.from_numpy(limit.face), torch.from_numpy(limit.uv)
    ).numpy()
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    # Every part of the limit surface lies on one of the spheres, and the data-to-surface RMS
    # is small: the small sphere is not left unexplained.
    assert np.sqrt(np.mean(distance(x) ** 2)) < 5e-4 * diag
    assert res.metrics["rms"] < 5e-4


def test_a_tiny_separate_part_is_dropped_with_a_warning():
    # A part with under 1 % of the largest one's area (radius 0.07: 0.5 %) is not meshed, and
    # the warning says how much of the data that leaves out (6,000 of 18,000 points).
    pts, _ = _two_spheres(np.random.default_rng(12), 0.07, 6_000)
    with pytest.warns(RuntimeWarning, match=r"within .* of only 6\d% of the points.*small"):
        v, f = initial_mesh(pts, 1000)
    check_closed_mesh(v, f, euler=2)
    assert v[:, 0].max() < 2.0  # nothing near the tiny sphere at x = 3


def test_one_part_does_not_warn_about_coverage():
    import warnings

    pts = sphere_points(20_000, np.random.default_rng(10))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        initial_mesh(pts, 1000)


def _mesh_samples(name: str, count: int) -> np.ndarray:
    """``count`` points sampled (seed 0) on ``../shared/data/meshes/<name>.obj``; skips the test
    where the data is absent."""
    path = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes" / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not found (see ../shared/data)")
    mesh = trimesh.load(path, process=False, force="mesh")
    return np.asarray(trimesh.sample.sample_surface(mesh, count, seed=0)[0])


def test_open_shell_of_many_parts_is_not_meshed_as_a_pocket():
    # Sutherland's beetle: 33 open parts (a car body with open windows and floor).  At some
    # radius the parts enclose a 14-voxel pocket between them, which used to be taken for the
    # inside of the shape: 88 s of refinement passes for a small closed surface within three
    # voxels of 0 % of the points.  Such pockets are not a cavity; the data encloses no volume.
    # By default it is meshed as what it is, open sheets (one side of the shell of each part).
    pts = _mesh_samples("beetle", 100_000)
    with pytest.raises(ValueError, match="enclose no volume"):
        initial_mesh(pts, 2000, surface="closed")
    with pytest.warns(RuntimeWarning, match="open surface"):
        v, f = initial_mesh(pts, 500)
    MeshTopology.from_faces(f, len(v), allow_boundary=True)
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), pts[::20])
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    assert np.mean(dist < 0.01 * diag) > 0.95


def test_flat_data_gets_no_fans_and_foot_points_converge():
    # Jacobson's alligator is a flat outline (z = 0): every quadric collapse inside it costs
    # nothing, and the decimation left fans of up to 66 faces around a vertex.  At such a vertex
    # Loop's parametrization is so uneven that foot-point iterations crawl: 9 % of 30,000 points
    # were unconverged after 16 rounds.  With the valence flips (fitting.flips) both are gone.
    import torch

    from fitting import foot_points

    pts = _mesh_samples("alligator", 30_000)
    with pytest.warns(RuntimeWarning, match="open surface"):
        v, f = initial_mesh(pts, 2000)
    assert np.bincount(f.ravel()).max() <= 12
    surf = loopdiff.LoopSurface(f, num_vertices=len(v))
    foot = foot_points(surf, torch.from_numpy(v), torch.from_numpy(pts), tolerance=1e-7)
    assert float(foot.converged.double().mean()) > 0.99
