"""Pictures of limit surfaces with matplotlib (optional dependency, imported lazily).

Everything here draws with an orthographic :class:`mpl_toolkits.mplot3d.Axes3D`: triangles go
into one :class:`~mpl_toolkits.mplot3d.art3d.Poly3DCollection` whose face colours are shaded
with a Lambert light attached to the camera, so shapes read well without matplotlib's own
(flat, view-independent) shading.  Back-facing triangles are culled (the surfaces are closed,
so they are never visible).  matplotlib has no depth buffer, so lines drawn over a surface
(control net, isoparameter lines, patch boundaries) would show through it; :class:`DepthBuffer`
rasterizes the surface's depth in numpy and splits the lines into visible parts (drawn on top)
and hidden parts (left out or drawn faintly).

``import loopdiff`` does not import matplotlib; the functions here do (lazily).  They work with
any backend; scripts that must run headless (:mod:`loopdiff.demo`) select ``Agg`` first.

Arrays may be numpy arrays or torch tensors (detached and moved to the CPU here).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.axes3d import Axes3D

__all__ = [
    "DEFAULT_VIEW",
    "DepthBuffer",
    "camera_frame",
    "new_figure",
    "plot_curvature",
    "plot_height_field",
    "plot_isolines",
    "plot_limit_surface",
    "robust_limit",
    "save_figure",
    "shade",
    "symmetric_norm",
]

#: ``(elevation, azimuth)`` in degrees of the default camera.
DEFAULT_VIEW: tuple[float, float] = (22.0, -58.0)
_SURFACE_RGB = (0.74, 0.80, 0.88)


def _np(x: Any, dtype: type = np.float64) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _pyplot() -> Any:
    import matplotlib.pyplot as plt

    return plt


def camera_frame(view: tuple[float, float] = DEFAULT_VIEW) -> tuple[np.ndarray, ...]:
    """``(eye, right, up)`` unit vectors in data coordinates for matplotlib's ``(elev, azim)``.

    ``eye`` points from the scene towards the (orthographic) camera.
    """
    elev, azim = np.radians(view[0]), np.radians(view[1])
    eye = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    right = np.array([-np.sin(azim), np.cos(azim), 0.0])
    up = np.cross(eye, right)
    return eye, right, up


def _light(view: tuple[float, float]) -> np.ndarray:
    eye, right, up = camera_frame(view)
    light = eye + 0.75 * up - 0.55 * right
    return light / np.linalg.norm(light)


def shade(
    normals: np.ndarray,
    rgb: np.ndarray | Sequence[float],
    view: tuple[float, float] = DEFAULT_VIEW,
    ambient: float = 0.38,
    specular: float = 0.18,
) -> np.ndarray:
    """Lambert + a little Blinn–Phong shading with a light above-left of the camera.

    Args:
        normals: ``(T, 3)`` unit normals (pointing outwards, towards the viewer when visible).
        rgb: ``(T, 3)`` or ``(3,)`` base colours in ``[0, 1]``.
        view: camera ``(elev, azim)`` in degrees.

    Returns:
        ``(T, 4)`` RGBA colours.
    """
    n = _np(normals)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    base = np.broadcast_to(_np(rgb), n.shape)
    light = _light(view)
    eye = camera_frame(view)[0]
    half = (light + eye) / np.linalg.norm(light + eye)
    diffuse = np.clip(n @ light, 0.0, 1.0)[:, None]
    spec = np.clip(n @ half, 0.0, 1.0)[:, None] ** 40
    col = base * (ambient + (1 - ambient) * diffuse) + specular * spec
    return np.concatenate([np.clip(col, 0.0, 1.0), np.ones((len(n), 1))], axis=1)


def new_figure(
    ncols: int = 1, nrows: int = 1, size: tuple[float, float] = (8.0, 8.0), dpi: int = 125
) -> tuple[Figure, list[Axes3D]]:
    """A figure of ``nrows × ncols`` orthographic 3-D axes (``size`` in inches at ``dpi``)."""
    plt = _pyplot()
    fig = plt.figure(figsize=size, dpi=dpi)
    axes = [
        fig.add_subplot(nrows, ncols, i + 1, projection="3d", computed_zorder=False)
        for i in range(nrows * ncols)
    ]
    return fig, axes


def _setup_axes(
    ax: Axes3D, points: np.ndarray, view: tuple[float, float], zoom: float = 1.25
) -> None:
    """Orthographic camera, equal aspect, tight limits around ``points``, no axes."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    mid, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-9)
    ax.set_proj_type("ortho")
    ax.view_init(elev=view[0], azim=view[1])
    ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
    ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
    ax.set_zlim(mid[2] - half[2], mid[2] + half[2])
    ax.set_box_aspect(tuple(2 * half), zoom=zoom)
    ax.set_axis_off()


def _triangle_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    p = points[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


class DepthBuffer:
    """Orthographic depth image of a triangle mesh, for hidden-line removal.

    The triangles are sampled densely (finer than a pixel) and each pixel keeps the largest
    depth ``p · eye`` (nearest to the camera) of its samples.

    Args:
        points: ``(P, 3)``, triangles ``(T, 3)``: the occluding surface (open or closed).
        view: camera ``(elev, azim)`` in degrees.
        resolution: pixels across the larger side of the projected bounding box.
        extent: optional ``(E, 3)`` extra points that the image must cover (e.g. the lines).
    """

    def __init__(
        self,
        points: Any,
        triangles: Any,
        view: tuple[float, float] = DEFAULT_VIEW,
        resolution: int = 700,
        extent: Any | None = None,
    ) -> None:
        pts = _np(points)
        tris = _np(triangles, np.int64)
        self.eye, self.right, self.up = camera_frame(view)
        cover = pts if extent is None else np.concatenate([pts, _np(extent).reshape(-1, 3)])
        xy = cover @ np.stack([self.right, self.up], 1)
        self.lo = xy.min(axis=0)
        self.pixel = float(np.max(xy.max(axis=0) - self.lo)) / (resolution - 1) * 1.0001
        self.shape = (resolution + 2, resolution + 2)
        self.depth = np.full(self.shape[0] * self.shape[1], -np.inf)
        tri_xy = (pts @ np.stack([self.right, self.up], 1))[tris] / self.pixel  # (T, 3, 2)
        longest = np.max(np.linalg.norm(tri_xy - np.roll(tri_xy, 1, axis=1), axis=2), axis=1)
        steps = np.clip(np.ceil(1.5 * longest).astype(np.int64) + 1, 1, 96)
        for m in np.unique(steps):
            sel = np.flatnonzero(steps == m)
            i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
            keep = i + j <= m
            w = np.stack([m - i[keep] - j[keep], i[keep], j[keep]], 1) / m  # (k, 3)
            for chunk in np.array_split(sel, max(1, len(sel) * len(w) // 2_000_000 + 1)):
                samples = np.einsum("kc,tcd->tkd", w, pts[tris[chunk]]).reshape(-1, 3)
                np.maximum.at(self.depth, self._index(samples), samples @ self.eye)

    def _index(self, q: np.ndarray) -> np.ndarray:
        ij = np.rint((q @ np.stack([self.right, self.up], 1) - self.lo) / self.pixel).astype(
            np.int64
        )
        ij = np.clip(ij + 1, 0, np.array(self.shape) - 1)
        return ij[:, 0] * self.shape[1] + ij[:, 1]

    def visible(self, q: Any, normals: Any | None = None, tolerance: float = 1.5) -> np.ndarray:
        """``(Q,)`` bool: points ``q`` ``(Q, 3)`` not behind the surface.

        Points on the surface itself pass ``normals`` ``(Q, 3)``: the tolerance then grows with
        the slope of the surface in the image (``tolerance`` pixels times ``1 + tan θ``), so
        that they are not hidden by their own neighbourhood.
        """
        q = _np(q).reshape(-1, 3)
        tol = np.full(len(q), tolerance * self.pixel)
        if normals is not None:
            c = np.abs(_np(normals).reshape(-1, 3) @ self.eye)
            tan = np.sqrt(np.maximum(1 - c * c, 0)) / np.maximum(c, 0.1)
            tol = tol * (1 + 2 * tan)
        return q @ self.eye >= self.depth[self._index(q)] - tol


def _split_segments(seg: np.ndarray, pieces: int) -> np.ndarray:
    """``(E, 2, 3)`` segments -> ``(E * pieces, 2, 3)``."""
    t = np.linspace(0.0, 1.0, pieces + 1)[None, :, None]
    pts = seg[:, :1] + t * (seg[:, 1:] - seg[:, :1])  # (E, pieces + 1, 3)
    return np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)


def _segment_visibility(
    depth: DepthBuffer, seg: np.ndarray, normals: np.ndarray | None = None
) -> np.ndarray:
    """``(..., 2, 3)`` segments -> ``(...)`` bool: both ends and the middle visible."""
    shape = seg.shape[:-2]
    ends = seg.reshape(-1, 2, 3)
    mid = ends.mean(axis=1)
    if normals is None:
        vis = depth.visible(ends[:, 0]) & depth.visible(ends[:, 1]) & depth.visible(mid)
    else:
        n = normals.reshape(-1, 2, 3)
        vis = (
            depth.visible(ends[:, 0], n[:, 0])
            & depth.visible(ends[:, 1], n[:, 1])
            & depth.visible(mid, n.mean(axis=1))
        )
    return vis.reshape(shape)


def plot_limit_surface(
    points: Any,
    triangles: Any,
    ax: Axes3D | None = None,
    color_by: Any | None = None,
    cmap: str = "RdBu_r",
    vmin: float | None = None,
    vmax: float | None = None,
    norm: Any | None = None,
    control: tuple[Any, Any] | None = None,
    normals: Any | None = None,
    view: tuple[float, float] = DEFAULT_VIEW,
    title: str | None = None,
    colorbar_label: str | None = None,
    cull: bool = True,
    zoom: float = 1.25,
    valence_legend: bool = True,
) -> Axes3D:
    """Draw a shaded triangle mesh (a limit tessellation), optionally coloured and with the
    control net on top.

    Args:
        points: ``(P, 3)`` vertex positions.
        triangles: ``(T, 3)`` counter-clockwise vertex indices (outward normals).
        ax: a 3-D axes (made by :func:`new_figure` if None).
        color_by: ``(T,)`` per-triangle or ``(P,)`` per-vertex values mapped through ``cmap``
            with ``[vmin, vmax]`` (default: the data range) or with ``norm`` (a matplotlib
            ``Normalize``, e.g. from :func:`symmetric_norm`); None for a plain light blue.
        control: ``(vertices (V, 3), faces (F, 3))``: the control mesh, drawn as a wireframe
            (solid where in front of the surface, faint where hidden behind it) with its
            visible vertices coloured by valence.
        normals: ``(P, 3)`` vertex normals (e.g. the exact limit normals); the shading uses their
            per-triangle mean.  Default: geometric triangle normals.
        view: camera ``(elev, azim)`` in degrees.
        cull: leave out triangles turned away from the camera (right for closed surfaces).

    Returns:
        The axes.
    """
    from matplotlib import cm, colors
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    pts = _np(points)
    tris = _np(triangles, np.int64)
    if ax is None:
        _, (ax,) = new_figure()
    eye = camera_frame(view)[0]
    tri_n = _triangle_normals(pts, tris)
    if normals is not None:
        nv = _np(normals)[tris].mean(axis=1)
        shade_n = nv / np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-300)
    else:
        shade_n = tri_n
    keep = (tri_n @ eye > -1e-3) if cull else np.ones(len(tris), dtype=bool)

    mappable = None
    if color_by is None:
        base = np.broadcast_to(np.array(_SURFACE_RGB), (len(tris), 3))
    else:
        values = _np(color_by)
        if values.shape[0] == pts.shape[0] and values.shape[0] != tris.shape[0]:
            values = values[tris].mean(axis=1)
        finite = np.isfinite(values)
        lo = float(np.min(values[finite])) if vmin is None else vmin
        hi = float(np.max(values[finite])) if vmax is None else vmax
        if norm is None:
            norm = colors.Normalize(vmin=lo, vmax=hi)
        mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
        base = mappable.to_rgba(np.clip(np.where(finite, values, 0.0), norm.vmin, norm.vmax))
        base = base[:, :3]
        base[~finite] = 0.5
    rgba = shade(shade_n[keep], base[keep], view)
    poly = Poly3DCollection(
        pts[tris[keep]], facecolors=rgba, edgecolors=rgba, linewidths=0.25, zorder=1
    )
    ax.add_collection3d(poly)

    all_pts = pts
    if control is not None:
        cv, cf = _np(control[0]), _np(control[1], np.int64)
        all_pts = np.concatenate([pts, cv])
        depth = DepthBuffer(pts, tris, view, extent=cv)
        edges = np.unique(
            np.sort(np.concatenate([cf[:, [0, 1]], cf[:, [1, 2]], cf[:, [2, 0]]]), axis=1), axis=0
        )
        seg = _split_segments(cv[edges], 24)
        vis = _segment_visibility(depth, seg)
        ax.add_collection3d(
            Line3DCollection(seg[~vis], colors=[(0.1, 0.1, 0.2, 0.3)], linewidths=0.8, zorder=2)
        )
        ax.add_collection3d(
            Line3DCollection(seg[vis], colors=[(0.05, 0.05, 0.1, 0.95)], linewidths=1.2, zorder=3)
        )
        valence = np.bincount(cf.reshape(-1), minlength=len(cv))
        vis_v = depth.visible(cv) & (valence > 0)
        vals = sorted({int(k) for k in valence[vis_v]})
        palette = _valence_colors()
        for k in vals:
            sel = vis_v & (valence == k)
            ax.scatter(
                cv[sel, 0],
                cv[sel, 1],
                cv[sel, 2],
                s=46 if k != 6 else 14,
                color=palette.get(k, (0.3, 0.3, 0.3)),
                edgecolors="black",
                linewidths=0.6,
                depthshade=False,
                zorder=4,
                label=f"valence {k}" + (" (regular)" if k == 6 else ""),
            )
        if valence_legend and vals:
            ax.legend(
                loc="lower center",
                ncol=min(len(vals), 6),
                fontsize=9,
                frameon=False,
                title="control vertices",
                handletextpad=0.2,
                columnspacing=1.0,
            )
    _setup_axes(ax, all_pts, view, zoom)
    if mappable is not None:
        fig = ax.get_figure()
        assert fig is not None
        cb = fig.colorbar(mappable, ax=ax, shrink=0.55, pad=0.0, fraction=0.04)
        if colorbar_label:
            cb.set_label(colorbar_label)
    if title:
        ax.set_title(title, fontsize=12)
    return ax


def _valence_colors() -> dict[int, tuple[float, float, float]]:
    return {
        3: (0.85, 0.10, 0.10),
        4: (1.00, 0.55, 0.00),
        5: (0.95, 0.85, 0.10),
        6: (0.92, 0.92, 0.92),
        7: (0.20, 0.70, 0.30),
        8: (0.15, 0.45, 0.95),
        9: (0.55, 0.25, 0.80),
    }


def plot_isolines(
    points: Any,
    triangles: Any,
    lines: Any,
    line_class: Any,
    ax: Axes3D | None = None,
    line_normals: Any | None = None,
    boundaries: Any | None = None,
    boundary_normals: Any | None = None,
    normals: Any | None = None,
    view: tuple[float, float] = DEFAULT_VIEW,
    title: str | None = None,
    palette: str = "tab10",
    zoom: float = 1.25,
) -> Axes3D:
    """Isoparameter lines drawn on a shaded limit surface, hidden parts removed.

    Args:
        points, triangles, normals: the surface, as in :func:`plot_limit_surface`.
        lines: ``(L, S, 3)`` polylines on the surface (``S`` samples each).
        line_class: ``(L,)`` integer colour class of each line (e.g. a colouring of the control
            faces in which neighbours differ), mapped through ``palette``.
        line_normals: optional ``(L, S, 3)`` unit surface normals at the samples; they make the
            visibility test of points on the surface robust where it is seen at a grazing angle.
        boundaries: optional ``(M, S, 3)`` polylines (face boundaries) drawn dark, with optional
            ``boundary_normals`` ``(M, S, 3)``.

    Returns:
        The axes.
    """
    from matplotlib import colormaps
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    ax = plot_limit_surface(points, triangles, ax=ax, normals=normals, view=view, zoom=zoom)
    depth = DepthBuffer(points, triangles, view)

    def segments(polys: Any, nrm: Any | None) -> tuple[np.ndarray, np.ndarray]:
        p = _np(polys)
        seg = np.stack([p[:, :-1], p[:, 1:]], axis=2)  # (L, S-1, 2, 3)
        n = None
        if nrm is not None:
            nn = _np(nrm)
            n = np.stack([nn[:, :-1], nn[:, 1:]], axis=2)
        return seg, _segment_visibility(depth, seg, n)

    seg, vis = segments(lines, line_normals)
    cls = _np(line_class, np.int64)
    cmap = colormaps[palette]
    col = np.asarray(cmap(cls % cmap.N))
    col = np.repeat(col[:, None, :], seg.shape[1], axis=1)
    ax.add_collection3d(Line3DCollection(seg[vis], colors=col[vis], linewidths=1.0, zorder=3))
    if boundaries is not None:
        bseg, bvis = segments(boundaries, boundary_normals)
        ax.add_collection3d(
            Line3DCollection(bseg[bvis], colors=[(0.08, 0.08, 0.08, 1.0)], linewidths=1.4, zorder=4)
        )
    if title:
        ax.set_title(title, fontsize=12)
    return ax


def symmetric_norm(limit: float, gamma: float = 1.0) -> Any:
    """A colour normalization of ``[-limit, limit]`` symmetric about 0, linear for
    ``gamma = 1``, else ``sign(x) |x / limit|**gamma`` (``gamma < 1`` spreads the colours of
    small values, so that both signs stay readable when one sign has much larger values)."""
    from matplotlib import colors

    if gamma == 1.0:
        return colors.Normalize(vmin=-limit, vmax=limit)

    def forward(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.sign(x) * np.abs(x) ** gamma

    def inverse(y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=float)
        return np.sign(y) * np.abs(y) ** (1.0 / gamma)

    return colors.FuncNorm((forward, inverse), vmin=-limit, vmax=limit)


def robust_limit(values: Any, percentile: float = 98.0) -> float:
    """Symmetric colour limit: the ``percentile`` of ``|values|`` over the finite ones."""
    v = np.abs(_np(values))
    v = v[np.isfinite(v)]
    lim = float(np.percentile(v, percentile)) if v.size else 1.0
    return lim if lim > 0 else 1.0


def plot_curvature(
    points: Any,
    triangles: Any,
    mean: Any,
    gaussian: Any,
    normals: Any | None = None,
    view: tuple[float, float] = DEFAULT_VIEW,
    percentile: float = 98.0,
    gamma: float = 0.5,
    title: str | None = None,
    cmap: str = "RdBu_r",
) -> Figure:
    """Two panels: the limit surface coloured by mean and by Gaussian curvature.

    Args:
        points: ``(P, 3)``, triangles ``(T, 3)``: the limit tessellation.
        mean, gaussian: ``(T,)`` per-triangle (or ``(P,)`` per-vertex) curvature values.
        percentile: each colour map is symmetric about zero with limit the ``percentile`` of
            the absolute values (robust against the few extreme samples near extraordinary
            vertices); values beyond are clipped.
        gamma: exponent of :func:`symmetric_norm` (1 for a linear map).

    Returns:
        The figure.
    """
    fig, (ax_h, ax_k) = new_figure(ncols=2, size=(13.5, 6.6), dpi=100)
    lim_h, lim_k = robust_limit(mean, percentile), robust_limit(gaussian, percentile)
    scale = "" if gamma == 1.0 else f", colour ∝ sign·|x|^{gamma:g}"
    panels = (
        (ax_h, mean, lim_h, "H", "mean curvature H\n(red: concave, blue: convex; sphere H = −1/r)"),
        (ax_k, gaussian, lim_k, "K", "Gaussian curvature K\n(red: elliptic, blue: hyperbolic)"),
    )
    for ax, values, lim, name, panel_title in panels:
        plot_limit_surface(
            points,
            triangles,
            ax=ax,
            color_by=values,
            cmap=cmap,
            norm=symmetric_norm(lim, gamma),
            normals=normals,
            view=view,
            title=panel_title,
            colorbar_label=f"{name}  (clipped at ±{lim:.3g} = {percentile:g}th pct of |{name}|"
            f"{scale})",
            zoom=1.3,
        )
    if title:
        fig.suptitle(title, fontsize=13)
    fig.subplots_adjust(left=0.0, right=0.955, bottom=0.02, top=0.88, wspace=0.08)
    return fig


def plot_height_field(
    points: Any,
    triangles: Any,
    ax: Axes3D,
    scale: float | None = None,
    normals: Any | None = None,
    view: tuple[float, float] = (32.0, -60.0),
    title: str | None = None,
    cmap: str = "RdBu_r",
    outline: Any | None = None,
    outline_normals: Any | None = None,
    zoom: float = 1.35,
) -> Axes3D:
    """A height field ``z(x, y)`` (an open surface), coloured by height, nothing culled.

    Args:
        points: ``(P, 3)`` with ``z`` the height.
        triangles: ``(T, 3)``.
        ax: a 3-D axes.
        scale: the colour limit ``±scale`` and the vertical extent shown (default ``max |z|``).
        outline: optional ``(M, S, 3)`` polylines on the surface (e.g. the patch boundaries),
            drawn where not hidden by the surface; ``outline_normals`` ``(M, S, 3)`` (the
            surface normals there) make that test robust at grazing angles.

    Returns:
        The axes.
    """
    from matplotlib import colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    pts = _np(points)
    tris = _np(triangles, np.int64)
    z = pts[:, 2]
    s = float(np.max(np.abs(z))) if scale is None else scale
    s = s if s > 0 else 1.0
    tri_n = _triangle_normals(pts, tris)
    if normals is not None:
        nv = _np(normals)[tris].mean(axis=1)
        tri_n = nv / np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-300)
    eye = camera_frame(view)[0]
    tri_n = np.where((tri_n @ eye < 0)[:, None], -tri_n, tri_n)  # two-sided lighting
    from matplotlib import colormaps

    norm = colors.Normalize(vmin=-s, vmax=s)
    base = np.asarray(colormaps[cmap](norm(z[tris].mean(axis=1))))[:, :3]
    base = 0.15 + 0.85 * base  # keep the white middle of the map visible under shading
    rgba = shade(tri_n, base, view, ambient=0.45)
    ax.add_collection3d(
        Poly3DCollection(pts[tris], facecolors=rgba, edgecolors=rgba, linewidths=0.2, zorder=1)
    )
    box = pts.copy()
    r = float(np.max(np.abs(pts[:, :2])))
    corners = np.array([[-r, -r, -s], [r, r, s]])
    if outline is not None:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        ol = _np(outline)
        seg = np.stack([ol[:, :-1], ol[:, 1:]], axis=2).reshape(-1, 2, 3)
        seg_n = None
        if outline_normals is not None:
            on = _np(outline_normals)
            seg_n = np.stack([on[:, :-1], on[:, 1:]], axis=2).reshape(-1, 2, 3)
        vis = _segment_visibility(DepthBuffer(pts, tris, view), seg, seg_n)
        ax.add_collection3d(
            Line3DCollection(seg[vis], colors=[(0.1, 0.1, 0.1, 0.85)], linewidths=0.8, zorder=2)
        )
    _setup_axes(ax, np.concatenate([box, corners]), view, zoom)
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int | None = None) -> Path:
    """Write ``fig`` as PNG atomically (:func:`loopdiff.io.write_atomic`) and close it."""
    from .io import write_atomic

    resolution = dpi if dpi is not None else fig.dpi
    try:
        return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=resolution))
    finally:
        _pyplot().close(fig)
