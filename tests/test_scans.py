"""fitting.scans: readers (every format, exactly), Stanford .conf registration, voxel
downsampling, PCA normals and input validation.

Tests marked ``data`` use the real Stanford bunny scans in ``../shared/data`` and are skipped when
that folder is absent.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from fitting import scans
from fitting.scans import (
    AUTO_MESH_SAMPLES,
    ScanPose,
    bounding_box_diagonal,
    check_points,
    estimate_normals,
    load_points,
    load_registered,
    load_scan,
    read_stanford_conf,
    sample_mesh_surface,
    voxel_downsample,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BUNNY_SCANS = DATA / "bunny-scans"
BUNNY_MESH = DATA / "meshes" / "stanford-bunny.obj"


def cloud(n: int = 50, seed: int = 0, float32: bool = False) -> np.ndarray:
    """Random points with awkward digits (and negative values); float32-exact if asked."""
    p = np.random.default_rng(seed).normal(size=(n, 3)) * [1.0, 1e-3, 123.0]
    return p.astype(np.float32).astype(np.float64) if float32 else p


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.5]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def rows(p: np.ndarray) -> str:
    return "".join(" ".join(repr(float(x)) for x in r) + "\n" for r in p)


# --------------------------------------------------------------------------------------------
# readers
# --------------------------------------------------------------------------------------------


def write_binary_ply(path, vertices, faces=None, endian="<", double=False, extra=True):
    """A binary PLY with optional extra vertex properties and a face list element."""
    ftype, fcode = ("double", "d") if double else ("float", "f")
    head = [
        "ply",
        f"format binary_{'little' if endian == '<' else 'big'}_endian 1.0",
        "comment written by test_scans",
        f"element vertex {len(vertices)}",
    ]
    head += [f"property {ftype} {c}" for c in "xyz"]
    if extra:
        head += ["property uchar red", "property float confidence"]
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    body = b""
    for r in vertices:
        body += struct.pack(endian + 3 * fcode, *r)
        if extra:
            body += struct.pack(endian + "Bf", 200, 0.5)
    for f in faces if faces is not None else []:
        body += struct.pack(endian + "B3i", 3, *f)
    path.write_bytes(("\n".join(head) + "\n").encode() + body)


def test_ply_ascii_point_cloud_exact(tmp_path):
    p = cloud()
    path = tmp_path / "c.ply"
    header = f"ply\nformat ascii 1.0\ncomment x\nelement vertex {len(p)}\n"
    header += "property double x\nproperty double y\nproperty double z\nproperty uchar red\n"
    body = "".join(" ".join(repr(float(x)) for x in r) + " 7\n" for r in p)
    path.write_text(header + "end_header\n" + body)
    np.testing.assert_array_equal(load_points(path), p)


def test_ply_ascii_mesh_and_element_before_vertex(tmp_path):
    v, f = tetrahedron()
    faces = "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    path = tmp_path / "m.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement face 4\nproperty list uchar int vertex_indices\n"
        "element vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n" + faces + rows(v)
    )
    np.testing.assert_array_equal(load_points(path), v)


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize("with_faces", [False, True])
def test_ply_binary_exact(tmp_path, endian, double, with_faces):
    p = cloud(40, float32=not double)
    faces = np.array([[0, 1, 2], [2, 3, 4]]) if with_faces else None
    path = tmp_path / "b.ply"
    write_binary_ply(path, p, faces, endian=endian, double=double)
    got = load_points(path)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, p)


def test_ply_binary_unusual_layout_goes_through_trimesh(tmp_path):
    v, f = tetrahedron()
    head = (
        "ply\nformat binary_little_endian 1.0\nelement face 4\n"
        "property list uchar int vertex_indices\nelement vertex 4\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    body = b"".join(struct.pack("<B3i", 3, *t) for t in f) + v.astype("<f4").tobytes()
    path = tmp_path / "odd.ply"
    path.write_bytes(head.encode() + body)
    np.testing.assert_array_equal(load_points(path), v)


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_ply_written_by_trimesh(tmp_path, encoding):
    mesh = trimesh.creation.icosphere(subdivisions=1)
    path = tmp_path / "ico.ply"
    mesh.export(path, encoding=encoding)
    expected = trimesh.load(path, process=False).vertices
    np.testing.assert_allclose(load_points(path), expected, rtol=0, atol=1e-7)
    assert load_points(path).shape == (42, 3)


def test_obj_all_v_lines_in_order(tmp_path):
    v = np.vstack([tetrahedron()[0], [[5.0, -6.25, 7e-9]]])  # the last vertex is unused
    path = tmp_path / "m.obj"
    path.write_text(
        "# comment\nmtllib none.mtl\no thing\n"
        + "".join(f"v {a} {b} {c} 0.5 0.5 0.5\n" for a, b, c in v[:2].tolist())
        + "".join(f"v\t{a} {b} {c}\n" for a, b, c in v[2:].tolist())
        + "vt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/2/1 3/1/1 4/3/1\n"
    )
    np.testing.assert_array_equal(load_points(path), v)


@pytest.mark.parametrize("with_faces", [False, True])
def test_off(tmp_path, with_faces):
    v, f = tetrahedron()
    path = tmp_path / "m.off"
    faces = "".join(f"3 {a} {b} {c}\n" for a, b, c in f) if with_faces else ""
    path.write_text(f"OFF\n4 {4 if with_faces else 0} 0\n" + rows(v) + faces)
    np.testing.assert_array_equal(load_points(path), v)


@pytest.mark.parametrize("ascii_stl", [False, True])
def test_stl_merges_corner_copies(tmp_path, ascii_stl):
    v, f = tetrahedron()
    path = tmp_path / "m.stl"
    mesh = trimesh.Trimesh(v, f, process=False)
    if ascii_stl:
        path.write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
    else:
        path.write_bytes(trimesh.exchange.stl.export_stl(mesh))
    got = load_points(path)
    assert got.shape == (4, 3)
    np.testing.assert_array_equal(np.unique(got, axis=0), np.unique(v, axis=0))


@pytest.mark.parametrize("ext", [".xyz", ".txt", ".csv", ".pts"])
def test_text_formats_exact(tmp_path, ext):
    p = cloud(30)
    sep = "," if ext == ".csv" else " "
    lines = [sep.join(repr(float(x)) for x in r) + f"{sep}0.5{sep}255" for r in p]
    lines[3] = "  " + lines[3].replace(sep, sep + "\t") + "  "  # ragged whitespace
    text = "# scanner export\n\n" + "\n".join(lines[:10]) + "\n# mid comment\n"
    text += "\n".join(lines[10:]) + "\n"
    if ext == ".pts":
        text = f"{len(p)}\n" + text
    if ext == ".csv":
        text = "x,y,z,intensity,r\n" + text
    path = tmp_path / f"c{ext}"
    path.write_text(text)
    np.testing.assert_array_equal(load_points(path), p)


def test_semicolon_columns_and_asc(tmp_path):
    # Semicolon-separated exports (CSV in locales whose decimal mark is the comma, here with a
    # point) and CloudCompare's .asc: the first three columns are the point.
    p = cloud(12)
    rows = [";".join(repr(float(x)) for x in r) + ";7" for r in p]
    (tmp_path / "s.csv").write_text("x;y;z;label\n" + "\n".join(rows) + "\n")
    np.testing.assert_array_equal(load_points(tmp_path / "s.csv"), p)
    (tmp_path / "c.asc").write_text("\n".join(" ".join(repr(float(x)) for x in r) for r in p))
    np.testing.assert_array_equal(load_points(tmp_path / "c.asc"), p)


def test_xyz_mixed_separators_and_uppercase_extension(tmp_path):
    path = tmp_path / "c.XYZ"
    path.write_text("1, 2, 3\n4 5 6\n7,8,9,10\n")
    np.testing.assert_array_equal(load_points(path), [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


def test_missing_file_names_it(tmp_path):
    path = tmp_path / "nope.ply"
    with pytest.raises(FileNotFoundError, match=r"nope\.ply"):
        load_points(path)


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("empty.xyz", "", "no points"),
        ("comments.xyz", "# only\n# comments\n", "no points"),
        ("short.xyz", "1 2 3\n4 5\n", "line 2 has 2 column"),
        ("word.txt", "1 2 3\n4 five 6\n", "line 2 has a non-numeric"),
        ("nan.xyz", "1 2 3\nnan 2 3\n", "non-finite"),
        ("empty.obj", "# nothing\n", "no points"),
        ("bad.obj", "v 1 2 3\nv 1 2\n", "line 2"),
        ("novertex.ply", "ply\nformat ascii 1.0\nelement face 0\nend_header\n", "no 'vertex'"),
        ("zero.ply", "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
         "property float y\nproperty float z\nend_header\n", "no points"),
        ("trunc.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
         "property float y\nproperty float z\nend_header\n1 2 3\n", "truncated"),
        ("noheader.ply", "ply\nformat ascii 1.0\nelement vertex 3\n", "end_header"),
        ("notply.ply", "hello\n", "not a PLY"),
        ("junk.off", "this is not an OFF file\n", "junk.off"),
        ("points.foo", "1 2 3\n", "unsupported"),
    ],
)  # fmt: skip
def test_unreadable_files_raise_value_error_naming_the_file(tmp_path, name, content, needle):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(ValueError, match=needle) as info:
        load_points(path)
    assert name in str(info.value)


def test_truncated_binary_ply(tmp_path):
    path = tmp_path / "t.ply"
    write_binary_ply(path, cloud(10, float32=True))
    path.write_bytes(path.read_bytes()[:-20])
    with pytest.raises(ValueError, match=r"t\.ply.*truncated"):
        load_points(path)


# --------------------------------------------------------------------------------------------
# Stanford .conf
# --------------------------------------------------------------------------------------------

S = float(np.sqrt(0.5))


def write_conf(folder: Path) -> Path:
    """Two scans with hand-checkable poses, plus lines to ignore."""
    (folder / "scans").mkdir()
    (folder / "scans" / "a.xyz").write_text("1 0 0\n0 1 0\n")
    (folder / "scans" / "b.xyz").write_text("1 0 0\n0 1 0\n0 0 1\n")
    conf = folder / "scans" / "set.conf"
    conf.write_text(
        "camera 0 0 -1 0 0 0 1\n"
        "# 90 degrees about z, then shifted\n"
        f"bmesh a.xyz 10 20 30 0 0 {S!r} {S!r}\n"
        "\n"
        "bmesh b.xyz 0 0 0 1 0 0 0\n"  # 180 degrees about x
    )
    return conf


def test_read_stanford_conf(tmp_path, monkeypatch):
    write_conf(tmp_path)
    monkeypatch.chdir(tmp_path)  # files resolve relative to the conf, not the working directory
    poses = read_stanford_conf(Path("scans") / "set.conf")
    assert [p.file for p in poses] == [
        (tmp_path / "scans" / "a.xyz").resolve(),
        (tmp_path / "scans" / "b.xyz").resolve(),
    ]
    assert isinstance(poses[0], ScanPose)
    np.testing.assert_array_equal(poses[0].translation, [10, 20, 30])
    np.testing.assert_array_equal(poses[0].quaternion, [0, 0, S, S])
    # By hand: R = Rz(90°) = [[0,-1,0],[1,0,0],[0,0,1]]; the row (1,0,0) @ R is R's first row.
    np.testing.assert_allclose(poses[0].to_world(np.array([[1.0, 0, 0]])), [[10, 19, 30]])
    rz90 = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    np.testing.assert_allclose(poses[0].rotation_matrix(), rz90, atol=1e-15)


def test_load_registered_applies_poses_and_labels_scans(tmp_path):
    conf = write_conf(tmp_path)
    points, scan = load_registered(conf)
    expected = [[10, 19, 30], [11, 20, 30], [1, 0, 0], [0, -1, 0], [0, 0, -1]]
    np.testing.assert_allclose(points, expected, atol=1e-12)
    assert scan.dtype == np.int64
    np.testing.assert_array_equal(scan, [0, 0, 1, 1, 1])
    # The documented convention, spelled out with SciPy for arbitrary poses.
    q = Rotation.random(random_state=3).as_quat()
    t = np.array([1.0, 2, 3])
    pose = ScanPose(Path("x"), t, q)
    p = cloud(5)
    np.testing.assert_allclose(pose.to_world(p), Rotation.from_quat(q).inv().apply(p) + t)


def test_load_scan_front_end(tmp_path):
    conf = write_conf(tmp_path)
    a, b = tmp_path / "scans" / "a.xyz", tmp_path / "scans" / "b.xyz"
    assert load_scan(a).shape == (2, 3)
    np.testing.assert_array_equal(
        load_scan([a, str(b)]), np.vstack([load_points(a), load_points(b)])
    )
    np.testing.assert_array_equal(load_scan(conf), load_registered(conf)[0])
    np.testing.assert_array_equal(load_scan(conf=conf), load_registered(conf)[0])
    # "auto" (the command line's default) adds no samples to registered scans
    merged, is_sample = load_scan(conf=conf, mesh_samples="auto", return_samples=True)
    np.testing.assert_array_equal(merged, load_registered(conf)[0])
    assert not is_sample.any()
    with pytest.raises(ValueError, match="needs mesh files"):
        load_scan(conf=conf, mesh_samples=10)
    with pytest.raises(ValueError, match="not both"):
        load_scan([a], conf=conf)
    with pytest.raises(ValueError, match="no point file"):
        load_scan([])


def test_numpy_point_files(tmp_path):
    pts = np.random.default_rng(4).normal(size=(50, 6))
    np.save(tmp_path / "a.npy", pts)
    np.testing.assert_array_equal(load_points(tmp_path / "a.npy"), pts[:, :3])
    np.savez(tmp_path / "b.npz", points=pts[:, :3], colours=pts[:, 3:])
    np.testing.assert_array_equal(load_points(tmp_path / "b.npz"), pts[:, :3])
    np.savez(tmp_path / "c.npz", pts[:, :4])
    np.testing.assert_array_equal(load_points(tmp_path / "c.npz"), pts[:, :3])
    np.savez(tmp_path / "d.npz", a=pts, b=pts)
    with pytest.raises(ValueError, match="name the points 'points'"):
        load_points(tmp_path / "d.npz")
    np.save(tmp_path / "e.npy", pts[:, :2])
    with pytest.raises(ValueError, match=r"e.npy: expected a numeric \(N, 3\) array"):
        load_points(tmp_path / "e.npy")
    np.save(tmp_path / "f.npy", np.array([{"x": 1}], dtype=object))
    with pytest.raises(ValueError, match=r"f\.npy: Object arrays"):  # no unpickling
        load_points(tmp_path / "f.npy")


def test_mesh_surface_samples(tmp_path):
    mesh = trimesh.creation.box(extents=(2.0, 1.0, 0.5))  # 8 vertices, all at corners
    path = tmp_path / "box.obj"
    mesh.export(path)
    pts = sample_mesh_surface(path, 4000, seed=3)
    assert pts.shape == (4000, 3)
    np.testing.assert_array_equal(pts, sample_mesh_surface(path, 4000, seed=3))
    half = np.array([1.0, 0.5, 0.25])
    on_face = np.isclose(np.abs(pts), half, atol=1e-9).any(axis=1)
    assert on_face.all() and (np.abs(pts) <= half + 1e-9).all()
    # area-uniform: the two 2 x 1 faces hold 2 / 3.5 of the area
    top = np.isclose(np.abs(pts[:, 2]), 0.25).mean()
    assert abs(top - 2.0 / 3.5) < 0.03
    both = load_scan(path, mesh_samples=100, seed=3)
    assert both.shape == (108, 3)
    np.testing.assert_array_equal(both[:8], load_points(path))
    cloud_path = tmp_path / "c.xyz"
    np.savetxt(cloud_path, pts[:20])
    assert load_scan([cloud_path, path], mesh_samples=5).shape == (20 + 8 + 5, 3)
    with pytest.raises(ValueError, match="no file has faces"):
        load_scan(cloud_path, mesh_samples=5)
    with pytest.raises(ValueError, match="has no faces"):
        sample_mesh_surface(cloud_path, 5)
    with pytest.raises(ValueError, match="mesh_samples must be >= 0"):
        load_scan(path, mesh_samples=-1)
    with pytest.raises(ValueError, match="'auto' or a non-negative integer"):
        load_scan(path, mesh_samples="all")
    # "auto": AUTO_MESH_SAMPLES per mesh file, none (and no error) for point clouds
    auto, is_sample = load_scan([cloud_path, path], mesh_samples="auto", return_samples=True)
    assert auto.shape == (20 + 8 + AUTO_MESH_SAMPLES, 3)
    np.testing.assert_array_equal(np.flatnonzero(~is_sample), np.arange(28))
    np.testing.assert_array_equal(auto[~is_sample][20:], load_points(path))
    np.testing.assert_array_equal(load_scan(cloud_path, mesh_samples="auto"), pts[:20])


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("bmesh a.xyz 0 0 0 0 0 0\n", "9 fields"),
        ("bmesh a.xyz 0 0 zero 0 0 0 1\n", "non-numeric"),
        ("bmesh a.xyz 0 0 0 0 0 0 0\n", "quaternion"),
        ("bmesh a.xyz 0 0 inf 0 0 0 1\n", "non-finite"),
        ("mesh a.xyz 0 0 0 0 0 0 1\n", "unknown keyword 'mesh'"),
        ("camera 0 0 0 0 0 0 1\n", "no 'bmesh"),
    ],
)
def test_bad_conf_lines(tmp_path, line, needle):
    conf = tmp_path / "bad.conf"
    conf.write_text("# header\n" + line)
    with pytest.raises(ValueError, match=needle) as info:
        read_stanford_conf(conf)
    assert "bad.conf" in str(info.value)
    if "fields" in needle:
        assert "line 2" in str(info.value)


def test_conf_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"gone\.conf"):
        read_stanford_conf(tmp_path / "gone.conf")
    conf = tmp_path / "c.conf"
    conf.write_text("bmesh lost.ply 0 0 0 0 0 0 1\n")
    with pytest.raises(FileNotFoundError, match=r"lost\.ply.*c\.conf"):
        load_registered(conf)


# --------------------------------------------------------------------------------------------
# real data: the Stanford bunny scans
# --------------------------------------------------------------------------------------------


def require_bunny() -> None:
    if not BUNNY_SCANS.is_dir() or not BUNNY_MESH.is_file():
        pytest.skip(f"Stanford bunny data not found at {BUNNY_SCANS} / {BUNNY_MESH}")


@pytest.fixture(scope="module")
def bunny():
    require_bunny()
    conf = BUNNY_SCANS / "bun.conf"
    poses = read_stanford_conf(conf)
    raw = [load_points(p.file) for p in poses]
    reference = cKDTree(trimesh.load(BUNNY_MESH, process=False).vertices)
    return conf, poses, raw, reference


def median_distances(poses, raw, reference, quaternion_order=(0, 1, 2, 3), stride=1):
    """Median distance (m) from each registered scan to the reconstruction's vertices.

    Distances beyond 5 cm count as infinite (far queries are slow and need no exact value).
    """
    out = []
    for pose, p in zip(poses, raw, strict=True):
        rot = Rotation.from_quat(pose.quaternion[list(quaternion_order)]).as_matrix()
        world = p[::stride] @ rot + pose.translation
        out.append(np.median(reference.query(world, distance_upper_bound=0.05, workers=-1)[0]))
    return np.array(out)


@pytest.mark.data
def test_bunny_scans_load(bunny):
    conf, poses, raw, _ = bunny
    assert len(poses) == 10
    assert sum(len(p) for p in raw) == 362_272
    points, scan = load_registered(conf)
    assert points.shape == (362_272, 3)
    np.testing.assert_array_equal(np.bincount(scan), [len(p) for p in raw])
    np.testing.assert_array_equal(points[scan == 3], poses[3].to_world(raw[3]))


@pytest.mark.data
def test_bunny_registration_matches_the_reconstruction(bunny):
    conf, poses, raw, reference = bunny
    points, scan = load_registered(conf)
    dist = reference.query(points, workers=-1)[0]
    medians = np.array([np.median(dist[scan == i]) for i in range(len(poses))])
    assert (medians < 1e-3).all(), dict(zip([p.file.name for p in poses], medians, strict=True))
    # A (w, x, y, z) reading of the same numbers puts scans centimetres away: the check can fail.
    wrong = median_distances(poses, raw, reference, quaternion_order=(3, 0, 1, 2), stride=10)
    assert wrong.max() > 1e-2


# --------------------------------------------------------------------------------------------
# voxel downsampling
# --------------------------------------------------------------------------------------------


def test_voxel_downsample_hand_example():
    p = np.array(
        [
            [0.1, 0.1, 0.1],
            [1.5, 0.5, 0.5],
            [0.3, 0.2, 0.1],
            [-0.5, 0.5, 0.5],  # voxel (-1, 0, 0)
            [0.9, 0.9, 0.4],
        ]
    )
    c, index = voxel_downsample(p, 1.0, return_index=True)
    np.testing.assert_allclose(c, [[-0.5, 0.5, 0.5], [13 / 30, 0.4, 0.2], [1.5, 0.5, 0.5]])
    np.testing.assert_array_equal(index, [1, 2, 1, 0, 1])


def test_voxel_downsample_counts_and_centroids():
    p = np.random.default_rng(1).normal(size=(20_000, 3))
    voxel = 0.3
    c, index = voxel_downsample(p, voxel, return_index=True)
    occupied = {tuple(k) for k in np.floor(p / voxel).astype(int)}
    assert len(c) == len(occupied)
    np.testing.assert_array_equal(np.floor(c / voxel).astype(int)[index], np.floor(p / voxel))
    for k in (0, 7, len(c) - 1):
        np.testing.assert_allclose(c[k], p[index == k].mean(axis=0), rtol=1e-12)
    # Deterministic and independent of input order.
    perm = np.random.default_rng(2).permutation(len(p))
    np.testing.assert_allclose(voxel_downsample(p[perm], voxel), c, rtol=1e-12, atol=1e-15)
    assert not isinstance(voxel_downsample(p, voxel), tuple)


def test_voxel_downsample_one_million_points_occupies_each_voxel_once():
    p = np.random.default_rng(3).uniform(-1, 1, size=(1_000_000, 3))
    c, index = voxel_downsample(p, 0.02, return_index=True)
    keys = np.floor(p / 0.02).astype(np.int64)
    assert len(c) == len(np.unique(keys, axis=0))
    assert np.array_equal(np.unique(index), np.arange(len(c)))


def test_voxel_downsample_errors():
    with pytest.raises(ValueError, match="voxel"):
        voxel_downsample(cloud(), 0.0)
    with pytest.raises(ValueError, match="voxel"):
        voxel_downsample(cloud(), float("nan"))
    with pytest.raises(ValueError, match="row 1"):
        voxel_downsample([[0, 0, 0], [0, np.inf, 0]], 1.0)


# --------------------------------------------------------------------------------------------
# normals
# --------------------------------------------------------------------------------------------


def sphere(n: int = 2000, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).normal(size=(n, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_normals_on_a_sphere_point_outward():
    x = sphere() * 2.0 + [5.0, -1.0, 3.0]  # off-centre, so the centroid is not the origin
    n = estimate_normals(x)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.mean(np.sum(n * (x - [5.0, -1.0, 3.0]) / 2.0, axis=1) > 0.99) >= 0.99


def test_normals_on_a_torus_are_consistent_where_centroid_rule_fails():
    rng = np.random.default_rng(4)
    u, v = rng.uniform(0, 2 * np.pi, (2, 4000))
    centre = np.stack([np.cos(u), np.sin(u), 0 * u], axis=1)
    x = centre + 0.4 * np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    n = estimate_normals(x)
    outward = np.sum(n * (x - centre) / 0.4, axis=1)
    assert np.mean(outward > 0.95) >= 0.99
    # The inner ring's normals point towards the centroid: a per-point rule would flip them.
    assert np.mean(np.sum(n * x, axis=1) < 0) > 0.2


def test_normals_on_a_plane():
    xy = np.random.default_rng(5).uniform(-1, 1, (1000, 2))
    x = np.c_[xy, np.full(1000, 0.25)]
    n = estimate_normals(x)
    assert np.all(np.abs(n[:, 2]) > 0.999999)
    assert np.all(n[:, 2] > 0) or np.all(n[:, 2] < 0)
    np.testing.assert_allclose(estimate_normals(x, orient=[0.0, 0.0, 5.0])[:, 2], 1.0)
    np.testing.assert_allclose(estimate_normals(x, orient=np.array([0.0, 0, -5]))[:, 2], -1.0)
    unoriented = estimate_normals(x, k=8, orient=None)
    np.testing.assert_allclose(np.abs(unoriented[:, 2]), 1.0)


def test_normals_on_separate_pieces_each_point_outward():
    x = np.vstack([sphere(800, 1) - [3.0, 0, 0], sphere(800, 2) * 0.5 + [3.0, 0, 0]])
    n = estimate_normals(x, k=12)
    centres = np.repeat([[-3.0, 0, 0], [3.0, 0, 0]], 800, axis=0)
    radial = (x - centres) / np.linalg.norm(x - centres, axis=1, keepdims=True)
    assert np.mean(np.sum(n * radial, axis=1) > 0.99) >= 0.99


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"k": 2}, "k must be"),
        ({"k": 10_000}, "k must be"),
        ({"k": 4.5}, "k must be"),
        ({"orient": "inward"}, "orient"),
        ({"orient": [0.0, 1.0]}, "viewpoint"),
    ],
)
def test_normals_argument_errors(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        estimate_normals(sphere(100), **kwargs)


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        (np.zeros((5, 2)), r"shape \(N, 3\), got shape \(5, 2\)"),
        (np.zeros(12), r"shape \(12,\)"),
        (np.zeros((0, 3)), "empty"),
        ([], "empty"),
        ([[0, 0, 0], [1, 1, 1], [np.nan, 0, 0], [0, 1, 0], [1, 0, np.nan]], "2 row.*row 2"),
        ([[0, 0, 0], [1, 1, 1], [2, 2, 2], [0, -np.inf, 0]], "row 3"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "at least 4 points, got 3"),
        ([["a", "b", "c"]] * 4, "float64"),
    ],
)
def test_check_points_errors(value, needle):
    with pytest.raises(ValueError, match=needle) as info:
        check_points(value, name="scan")
    assert str(info.value).startswith("scan")


def test_check_points_converts():
    p = check_points([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert p.dtype == np.float64 and p.shape == (4, 3) and p.flags.c_contiguous
    q = cloud()
    assert check_points(q) is q
    torch = pytest.importorskip("torch")
    t = torch.ones(5, 3, requires_grad=True)
    np.testing.assert_array_equal(check_points(t), np.ones((5, 3)))


def test_bounding_box_diagonal():
    corners = np.array([[0, 0, 0], [1, 2, 2], [0.5, 0.5, 0.5]])
    assert bounding_box_diagonal(corners) == pytest.approx(3.0)
    assert bounding_box_diagonal([[1.0, 2.0, 3.0]]) == 0.0
    with pytest.raises(ValueError, match="shape"):
        bounding_box_diagonal(np.zeros((3, 4)))


def test_public_names():
    for name in scans.__all__:
        assert hasattr(scans, name)
    assert set(scans.POINT_FORMATS) >= {".ply", ".obj", ".off", ".stl", ".xyz", ".csv"}
