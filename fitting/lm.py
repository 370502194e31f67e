"""Second-order inner solve with optimistix: Levenberg–Marquardt / Gauss–Newton in JAX.

For fixed foot points the objective is a sum of squares of residuals linear in the control
vertices (:mod:`fitting.objective`).  The residual is written in JAX from the sparse rows, in
dense blocks of rows that share a patch (:mod:`fitting.blocks`: a gather, dense products, and a
scatter-add when transposed), so JAX can linearize *and transpose* it; a torch
function behind ``jax.pure_callback`` could not be transposed (DESIGN.md §5).  The linear
solves are matrix-free: LSMR on the Jacobian (``lx.LSMR``), never a dense Jacobian (the dense
QR default took 46 s on a 6000×900 toy problem here, a Krylov solve 0.05 s), preconditioned by
a change of variables that whitens every vertex's 3×3 block of ``JᵀJ`` (:func:`_block_jacobi`).

Block counts are padded, and kept from one solve to the next where the rows fit
(:func:`pack_terms`), so that repeated outer iterations reuse the compiled solve.
"""

from __future__ import annotations

import os
import weakref
from dataclasses import dataclass
from functools import cache, partial
from pathlib import Path
from typing import Any

import numpy as np

from .blocks import block_rows, take_rows
from .ell import BUCKET_WIDTHS
from .objective import LinearTerms, vertex_sums

__all__ = [
    "CACHE_ENV",
    "LMResult",
    "compilation_cache_dir",
    "load_solver",
    "pack_terms",
    "solve_lm",
]


#: A group's layout in a compiled solve: rows per block and ``(width, blocks)`` per bucket.
Layout = tuple[int, tuple[tuple[int, int], ...]]


@dataclass
class LMResult:
    """Outcome of one inner solve: new vertices, optimistix status and step count, and the
    padded block counts of the solve's layout (:func:`pack_terms`; pass them to the next
    solve as ``blocks``)."""

    vertices: np.ndarray
    result: str  # "successful", "max_steps_reached" (a Gauss–Newton solve's one step) or "failed"
    steps: int
    loss: float
    blocks: tuple[Layout, ...] = ()


#: Environment variable naming the directory of JAX's persistent compilation cache; empty or
#: ``off`` disables it.  Default: ``$XDG_CACHE_HOME/loopdiff/jax`` (``~/.cache/loopdiff/jax``).
CACHE_ENV = "LOOPDIFF_JAX_CACHE"


def compilation_cache_dir() -> Path | None:
    """Where compiled solves are kept between processes (:data:`CACHE_ENV`), or None."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off") else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "loopdiff" / "jax"


def _enable_compilation_cache(jax: Any) -> None:
    """Keep compiled solves on disk, unless the user configured JAX's cache already.

    Compiling the Gauss–Newton solve takes 2–3 s of a fit's first outer iteration (bunny scan,
    2,000 faces: ~2.6 s of a ~15 s fit); shapes are padded (:func:`pack_terms`) so that the same
    data and face count compile to the same programs, which later processes then load.  A
    directory that cannot be created leaves the cache off."""
    if jax.config.jax_compilation_cache_dir:
        return
    path = compilation_cache_dir()
    if path is None:
        return
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _jax() -> tuple[Any, Any, Any, Any]:
    import jax

    jax.config.update("jax_enable_x64", True)
    _enable_compilation_cache(jax)
    import jax.numpy as jnp
    import lineax as lx
    import optimistix as optx

    return jax, jnp, lx, optx


def load_solver() -> None:
    """Import JAX, optimistix and lineax, enable float64 and start JAX's CPU backend (1.5–2 s,
    and 0.05–0.25 s for the backend, on this project's 2-core machine); :func:`fitting.fit_points`
    does it before its clock starts, as torch is imported and initialized before it."""
    jax, _, _, _ = _jax()
    jax.devices()  # the backend starts on first use otherwise: inside the first solve


def _residual(x: Any, args: Any) -> Any:
    """Stacked weighted residuals (module level, so JAX's compilation cache is reused).

    ``packed`` (:func:`pack_terms`) groups terms that share their rows of ``A`` (the tangent and
    point terms at the same foot points), each group's rows stacked in blocks of one support
    (:mod:`fitting.blocks`), bucketed by width: ``A X`` (:func:`_patch_rows`) is one gather of
    every block's control points and a dense product per block, once per group.
    """
    import jax.numpy as jnp

    packed, diag = args
    out = []
    for g in packed:
        ax = _patch_rows(g, x)
        for t in g["parts"]:
            diff = (ax - t["target"]) / diag
            if "normal" in t:
                diff = jnp.sum(diff * t["normal"], axis=2, keepdims=True)
            out.append((t["sqrt_w"][:, :, None] * diff).reshape(-1))
    return jnp.concatenate(out)


def _patch_rows(group: dict[str, Any], x: Any) -> Any:
    """``A X`` of one group, ``(B, P, 3)`` over its buckets' blocks, for ``x (V, 3)``.

    A linear map with its transpose given (``jax.custom_derivatives.linear_call``): JAX's own
    transpose of the per-block product contracts over the block's rows, the middle axis of
    ``value (B, P, w)``, and XLA's CPU dot copies the operand to do so on every call.  The
    transpose here uses ``value_t (B, w, P)``, stored once per solve: on the bunny scan at 2,000
    faces one transposed product of the widest bucket took 0.5 ms instead of 2.1 ms.
    """
    from jax.custom_derivatives import linear_call

    residual = (group["support"], group["value"], group["value_t"])
    transpose = partial(_patch_rows_transpose, num_vertices=x.shape[0])
    return linear_call(_patch_rows_forward, transpose, residual, x)


def _patch_rows_forward(residual: Any, x: Any) -> Any:
    import jax.numpy as jnp

    support, value, _ = residual
    parts = [jnp.einsum("bpk,bkc->bpc", v, x[s]) for s, v in zip(support, value, strict=True)]
    return jnp.concatenate(parts)


def _patch_rows_transpose(residual: Any, cotangent: Any, *, num_vertices: int) -> Any:
    """``Aᵀ C`` for ``C (B, P, 3)``: per bucket ``value_t @ C`` on its blocks, scatter-added
    into ``(V, 3)`` at the blocks' supports."""
    import jax.numpy as jnp

    support, _, value_t = residual
    out = jnp.zeros((num_vertices, cotangent.shape[-1]), cotangent.dtype)
    start = 0
    for s, vt in zip(support, value_t, strict=True):
        c = cotangent[start : start + len(s)]
        out = out.at[s].add(jnp.einsum("bkp,bpc->bkc", vt, c))
        start += len(s)
    return out


def pack_terms(
    terms: LinearTerms, layout: tuple[Layout, ...] = ()
) -> tuple[list[dict[str, Any]], tuple[Layout, ...]]:
    """The terms as JAX arrays for :func:`_residual`, and their layout.

    Per group of terms sharing rows (:meth:`LinearTerms.groups`): the rows stacked in blocks of
    one support (:func:`fitting.blocks.block_rows`), the blocks bucketed by their nonzero
    width (:data:`fitting.ell.BUCKET_WIDTHS` and the rows' own: a regular patch has 12 control
    points, rows are as wide as the widest patch), per bucket ``support (B, w)`` and
    ``value (B, P, w)``, and per term its ``target``, ``sqrt_w`` and ``normal`` in block
    order.  On the bunny scan at 2,000 faces (rows 28 wide) the foot points' buckets held 0.59M
    values, blocks of one width 1.38M; in a fit there the optimistix solve took 0.18 s per
    outer iteration (0.46 s with the rows' own padded layout, one gather and scatter per row).

    Compiled solves are specialized to these shapes, and a new shape costs a compilation
    (1–2 s), so the previous solve's ``layout`` (:attr:`LMResult.blocks`) is kept where the
    rows fit, with zero blocks appended (zero weight).  Otherwise ``P`` is the one of
    :data:`_ROWS_PER_BLOCK` with the least padded work and each bucket gets 1/16 more blocks
    than it needs, rounded up to one of a few sizes (:func:`_headroom`): foot points move
    between faces from one outer iteration to the next, and the blocks needed with them (bunny
    scan, 2,000 faces: by up to ~2 %), and fits of similar data share the compiled solve.
    """
    # device_put, not jnp.asarray: that stages a conversion, which XLA compiles once per new
    # shape, ~24 of them in a fit's first solve (0.5-0.7 s of it on the bunny scan).
    from jax import device_put as put

    packed: list[dict[str, Any]] = []
    used: list[Layout] = []
    for k, group in enumerate(terms.groups()):
        index, value = group[0]["index"], group[0]["value"]
        widths = (*(w for w in BUCKET_WIDTHS if w < index.shape[1]), index.shape[1])
        previous = None
        if k < len(layout) and tuple(w for w, _ in layout[k][1]) == widths:
            previous = layout[k]
        rows, entry, order = _grouped_rows(index, value, widths, previous)
        used.append(entry)
        parts = []
        for t in group:
            part = {
                "target": put(take_rows(order, t["target"])),
                "sqrt_w": put(take_rows(order, np.sqrt(t["weight"]))),
            }
            if "normal" in t:
                part["normal"] = put(take_rows(order, t["normal"]))
            parts.append(part)
        packed.append({**rows, "parts": parts})
    return packed, tuple(used)


#: The blocked rows of the last few groups (:func:`_grouped_rows`), by the identity of their
#: ``index`` and ``value`` arrays: a fit passes the same thin-plate rows to every solve.
_GROUPED: dict[tuple, tuple[Any, Any, dict[str, list[Any]], Layout, np.ndarray]] = {}


def _grouped_rows(
    index: np.ndarray, value: np.ndarray, widths: tuple[int, ...], previous: Layout | None
) -> tuple[dict[str, list[Any]], Layout, np.ndarray]:
    """One group's rows for :func:`_residual`, blocked and bucketed (:func:`pack_terms`): the
    per-bucket ``support``, ``value`` and ``value_t`` device arrays, the group's layout and its
    block-row order ``(B, P)`` (-1 in padded rows).  ``previous`` is the layout to keep.

    Rows that a solve of this process blocked already (the same arrays; a fit's thin-plate rows
    never change) are not blocked again: 10–15 ms of every solve at 2,000 faces."""
    from jax import device_put as put

    key = (id(index), id(value), widths, previous)
    hit = _GROUPED.get(key)
    if hit is not None and hit[0]() is index and hit[1]() is value:
        return hit[2], hit[3], hit[4]
    if previous is not None:
        p, counts = previous[0], dict(previous[1])
        rows = block_rows(index, value, p)
    else:
        rows = block_rows(index, value, _ROWS_PER_BLOCK)
        p, counts = rows.value.shape[1], {}
    buckets = []
    for w, b in zip(widths, rows.split(widths), strict=True):
        total = counts.get(w, -1)
        buckets.append(b.padded(total if total >= b.num_blocks else _headroom(b.num_blocks)))
    entry = (p, tuple((w, b.num_blocks) for w, b in zip(widths, buckets, strict=True)))
    order = np.concatenate([b.row for b in buckets])
    arrays = {
        "support": [put(b.support) for b in buckets],
        "value": [put(b.value) for b in buckets],
        "value_t": [put(b.value.transpose(0, 2, 1).copy()) for b in buckets],
    }
    while len(_GROUPED) >= 4:
        _GROUPED.pop(next(iter(_GROUPED)))
    _GROUPED[key] = (weakref.ref(index), weakref.ref(value), arrays, entry, order)
    return arrays, entry, order


#: Rows per block to choose from (:func:`pack_terms`, :data:`fitting.blocks.BLOCK_OVERHEAD`):
#: the foot points of a 2,000-face fit of the bunny scan number ~15 per control face, the
#: thin-plate rows exactly 12, the proximal rows one per vertex (each its own support).
_ROWS_PER_BLOCK = (1, 4, 8, 12, 16)


def _headroom(needed: int) -> int:
    """A padded block count: at least 1/16 more than ``needed`` (at least 32 more: a bucket of
    a few dozen blocks varies by more than 1/16), then the next of a few sizes, multiples of 64
    about 2^¼ apart (:func:`_size_class`)."""
    return _size_class(needed + max(needed // 16, 32))


def _size_class(n: int) -> int:
    """The smallest multiple of 64 of the form ``⌈64·2^(k/4)⌉₆₄`` that is at least ``n``.

    The shapes of a compiled solve are rounded to these, so that the fits of other data of a
    similar size (another scan, another decimation of the initial mesh) find it in the
    compilation cache (:func:`compilation_cache_dir`) instead of compiling their own (~3 s on
    this project's 2-core machine).  Padding costs up to ~19 % more rows, ~9 % on average, in
    every linear-solve iteration: ~0.02 s per outer iteration at 2,000 faces.
    """
    size = 64.0
    while -(-int(np.ceil(size)) // 64) * 64 < n:
        size *= 2.0**0.25
    return -(-int(np.ceil(size)) // 64) * 64


def solve_lm(
    terms: LinearTerms,
    vertices: np.ndarray,
    *,
    method: str = "gn",
    rtol: float = 1e-6,
    atol: float = 1e-9,
    max_steps: int = 2,
    lsmr_steps: int = 400,
    lsmr_tol: float = 1e-6,
    blocks: tuple[Layout, ...] = (),
) -> LMResult:
    """Minimise ``Σ_t Σ_rows w (A X − b)²`` over ``X`` with optimistix.

    The unknowns are changed to ``y_v = M_v^½ x_v`` with ``M_v`` the vertex's 3×3 diagonal block
    of ``JᵀJ`` (block-Jacobi preconditioning: vertices seen by many points and vertices only
    held by the smoothness term get comparable scales, and so do the stiff normal and the soft
    tangential directions of each vertex), and each linear solve is LSMR on the Jacobian itself
    (better conditioned than CG on the normal equations).  On the bunny scan (2,000 faces) a
    scalar scale per vertex left the truncated solves short of the inner minimum and the
    shortfall piled up in the outer loop's tail (RMS 7.32e-4 of the diagonal after 16 outer
    iterations); whitened, the default solve gives what a 3,000-step solve to 1e-10 gives, and
    7.17e-4 after 16.

    The residual is linear in ``X``, so one Gauss–Newton step from the current vertices solves
    it.  optimistix evaluates a step's point only in the following step, which also linearizes
    there and solves for the step after; for ``"gn"`` the solve therefore runs one step and
    returns its proposed point (``state.y_eval``): one LSMR solve instead of two.

    Args:
        terms: the linear terms for the current foot points.
        vertices: ``(V, 3)`` starting control points.
        method: ``"gn"`` (Gauss–Newton, default) or ``"lm"`` (Levenberg–Marquardt).
        rtol, atol: optimistix tolerances on the (scaled) vertices.
        max_steps: nonlinear steps for ``"lm"`` (``"gn"`` takes the one exact step).
        lsmr_steps: LSMR iterations per linear solve at most.
        lsmr_tol: LSMR relative tolerance (the outer iterations correct what is left).
        blocks: the previous solve's layout (:attr:`LMResult.blocks`), kept where the rows fit
            so that the compiled solve is reused (:func:`pack_terms`).
    """
    jax, _, _, _ = _jax()
    diag = terms.diag
    packed, layout = pack_terms(terms, blocks)
    # Vertices padded to a multiple of 64, so that meshes of about one size share a compiled
    # solve; no row touches the padding, and LSMR, starting at zero, leaves it there.
    num_vertices = len(vertices)
    padded = -(-num_vertices // 64) * 64
    root, inverse_root = (
        np.concatenate([m, np.broadcast_to(np.eye(3), (padded - num_vertices, 3, 3))])
        for m in _block_jacobi(terms, num_vertices)
    )
    vertices = np.concatenate([vertices, np.zeros((padded - num_vertices, 3))])
    if method not in ("gn", "lm"):
        raise ValueError(f"method must be 'gn' or 'lm', got {method!r}")
    config = (method, rtol, atol, 1 if method == "gn" else max_steps, lsmr_steps, lsmr_tol)
    args = (packed, diag, jax.device_put(inverse_root))
    y0 = jax.device_put(np.einsum("vij,vj->vi", root, vertices))
    y, steps, code, loss = _run_solve(config, y0, args)
    x = np.einsum("vij,vj->vi", inverse_root, np.asarray(y))[:num_vertices]
    return LMResult(
        vertices=x,
        result=("successful", "max_steps_reached", "failed")[int(code)],
        steps=int(steps),
        loss=float(loss),
        blocks=layout,
    )


def _solve(config: tuple, y0: Any, args: Any) -> tuple[Any, Any, Any, Any]:
    """The optimistix solve: ``(y, steps, result code, loss at y)`` from ``y0`` (``config``:
    method, rtol, atol, steps, LSMR steps and tolerance; see :func:`solve_lm`).

    The loss is one more residual evaluation inside the compiled program: alternating 15
    solves with and without it (bunny scan, 2,000 faces), their medians were within this VM's
    noise (< 10 ms apart), where the torch objective after the solve took 40 ms (it builds its
    own row layout of the new terms first).  Alternating whole fits, this and the blocked-rows
    cache of :func:`pack_terms` took 30-45 ms off each Gauss-Newton iteration."""
    _, jnp, lx, optx = _jax()
    method, rtol, atol, steps, lsmr_steps, lsmr_tol = config
    linear = lx.LSMR(rtol=lsmr_tol, atol=lsmr_tol, max_steps=lsmr_steps)
    if method == "lm":
        solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=linear)
    else:
        solver = optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=linear)
    sol = optx.least_squares(_scaled_residual, solver, y0, args=args, max_steps=steps, throw=False)
    y = sol.state.y_eval if method == "gn" else sol.value
    # 0: converged, 1: stopped at max_steps (a Gauss–Newton solve's one step, by design), 2: other
    code = jnp.where(
        sol.result == optx.RESULTS.successful,
        0,
        jnp.where(sol.result == optx.RESULTS.nonlinear_max_steps_reached, 1, 2),
    )
    loss = jnp.sum(_scaled_residual(y, args) ** 2)
    return y, sol.stats["num_steps"], code, loss


#: Solves of this process, by :func:`_export_key`: the exported program, compiled.
_SOLVES: dict[str, Any] = {}


def _run_solve(config: tuple, y0: Any, args: Any) -> tuple[Any, Any, Any, Any]:
    """:func:`_solve`, traced once per machine for each configuration and shapes.

    JAX's persistent cache keeps the compiled program, but a new process still traces and
    lowers the solve before it can look it up (~1.1 s at 2,000 faces: optimistix, lineax and
    the residual make a large program).  So the traced solve is exported (``jax.export``: the
    serialized StableHLO) into the cache directory and later processes deserialize it: on the
    bunny scan at 2,000 faces the first solve of a process took 0.47 s instead of 3.9 s (no
    cache) and ~1.4 s (the compiled program only).  The key holds the versions of JAX and the
    solver libraries and this module's source, so a changed solve is exported anew; a file
    that cannot be read is replaced.  With the cache off the solve is only jitted.
    """
    import jax

    key = _export_key(config, (y0, args))
    call = _SOLVES.get(key)
    if call is None:
        directory = compilation_cache_dir()
        if directory is not None and _can_serialize():
            path = directory / "exported" / f"{key}.bin"
            call = jax.jit(_exported(path, config, y0, args).call)
        else:
            call = jax.jit(partial(_solve, config))
        _SOLVES[key] = call
    return call(y0, args)


def _exported(path: Path, config: tuple, y0: Any, args: Any) -> Any:
    """The exported solve at ``path``, or exported now (and written there, atomically)."""
    import jax
    from jax import export

    try:
        return export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # absent, truncated, or from another program: export anew
        pass
    exported = export.export(jax.jit(lambda y, a: _solve(config, y, a)))(y0, args)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(exported.serialize())
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache: this process keeps its export in memory
    return exported


def _can_serialize() -> bool:
    """Whether ``jax.export`` can serialize here (it needs the flatbuffers package)."""
    try:
        import flatbuffers  # noqa: F401
    except ImportError:
        return False
    return True


@cache
def _source_digest() -> str:
    """SHA-256 of this module's source (the residual and the solve are written here) and the
    versions of the libraries the solve is traced with (once per process: reading packages'
    metadata took 20 ms)."""
    import hashlib
    from importlib.metadata import version

    versions = [version(p) for p in ("jax", "jaxlib", "optimistix", "lineax", "equinox")]
    return hashlib.sha256(Path(__file__).read_bytes() + repr(versions).encode()).hexdigest()


def _export_key(config: tuple, operands: Any) -> str:
    """A digest of what the exported solve depends on: the software, this module's source, the
    configuration and the operands' tree, shapes and dtypes."""
    import hashlib

    import jax

    leaves, tree = jax.tree.flatten(operands)
    text = repr(
        (
            _source_digest(),
            config,
            str(tree),
            [(np.shape(leaf), str(getattr(leaf, "dtype", type(leaf).__name__))) for leaf in leaves],
        )
    )
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _scaled_residual(y: Any, args: Any) -> Any:
    import jax.numpy as jnp

    packed, diag, inverse_root = args
    return _residual(jnp.einsum("vij,vj->vi", inverse_root, y), (packed, diag))


#: The entries ``(i, j)``, ``i <= j``, of a symmetric 3×3 block.
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _block_jacobi(terms: LinearTerms, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """``(M^½, M^-½)``, each ``(V, 3, 3)``, of the 3×3 diagonal blocks ``M_v`` of ``JᵀJ``.

    A point-to-plane row constrains a vertex only along the foot point's normal, so a vertex's
    block is strongly anisotropic: stiff across the surface, soft along it (only the small
    point-to-point weight and the smoothness hold it there).  A scalar scale per vertex leaves
    that anisotropy (a condition number of ~1/point-weight) to the Krylov solver, whose
    truncated solves then made every outer iteration fall short of the inner minimum; with the
    variables changed to ``y_v = M_v^½ x_v`` every block of the scaled normal matrix is ``I``.
    """
    blocks = np.zeros((num_vertices, 3, 3))
    for group in terms.groups():
        # One sum over the group's rows for all its terms: a normal term's six n_i n_j products
        # (times its weight) as six columns, another term's weight as one.
        columns = []
        for t in group:
            w = t["weight"] / terms.diag**2
            if "normal" in t:
                n = t["normal"]
                columns += [w * n[:, i] * n[:, j] for i, j in _UPPER]
            else:
                columns.append(w)
        sums = vertex_sums(
            group[0]["index"], group[0]["value"], np.stack(columns, axis=1), num_vertices
        )  # (V, columns)
        c = 0
        for t in group:
            if "normal" in t:
                for m, (i, j) in enumerate(_UPPER):
                    blocks[:, i, j] += sums[:, c + m]
                    if i != j:
                        blocks[:, j, i] += sums[:, c + m]
                c += len(_UPPER)
            else:
                blocks[:, [0, 1, 2], [0, 1, 2]] += sums[:, c : c + 1]
                c += 1
    lam, q = np.linalg.eigh(blocks)
    lam = np.maximum(lam, max(float(lam.max()), 1e-300) * 1e-12)
    root = np.einsum("vij,vj,vkj->vik", q, np.sqrt(lam), q)
    inverse_root = np.einsum("vij,vj,vkj->vik", q, 1.0 / np.sqrt(lam), q)
    return root, inverse_root
