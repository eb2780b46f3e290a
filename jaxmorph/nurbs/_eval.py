"""Vectorised NURBS evaluation kernels (curves and surfaces, any derivative order).

Rational geometry is evaluated in homogeneous coordinates and the
quotient-rule recurrences of The NURBS Book (A4.2 for curves, A4.4 for
surfaces) give exact rational derivatives.

Surfaces have two kernels, chosen statically (`_use_power_form`):

* Power form (large batches).  On every pair of knot spans the homogeneous
  surface is a polynomial in centred local coordinates ``x, y`` in
  ``[-1/2, 1/2]``; its coefficients, and those of its partial derivatives,
  are built from the control points by a small einsum with static per-span
  basis matrices (`_power_table`).  Each homogeneous sum ``H[k][l][c]`` is
  then a Horner evaluation of a few gathered table rows, computed by its own
  XLA loop behind a fusion barrier (`_fusion_barrier`), and the rational
  quotient and the output assembly read the materialised sums.  XLA:CPU has
  no multi-output fusion, so without the barrier every output element
  recomputed the basis functions and all the gathers its rational formula
  needs (order 1 was ~2.5x slower, order 2 ~3x).
* Cox--de Boor (small batches, where building the tables would dominate):
  the weighted sums are written out as explicit loops over the span's local
  indices, gathering one scalar per control-point coordinate; on the CPU
  this fused into one XLA loop and ran several times faster than gathering
  blocks of control points and contracting them with ``einsum``.

Curves use the Cox--de Boor kernel.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array

from ._knots import (
    KnotVector,
    _power_table,
    basis_value_derivatives,
    basis_values,
    binomial,
    clamp_to_domain,
    find_span_static,
)


def _basis(u: Array, kv: KnotVector, order: int) -> tuple[Array, list[list[Array]]]:
    u = clamp_to_domain(u, kv)
    span = find_span_static(u, kv)
    if order == 0:
        return span, [basis_values(u, span, kv)]
    return span, basis_value_derivatives(u, span, kv, order)


def _columns(control_points: Array, weights: Array | None) -> list[Array]:
    """Flattened coordinate columns, homogeneous (w x, w y, [w z,] w) if rational."""
    d = control_points.shape[-1]
    pts = control_points.reshape(-1, d)
    if weights is None:
        return [pts[:, c] for c in range(d)]
    w = weights.reshape(-1)
    return [pts[:, c] * w for c in range(d)] + [w]


def _rational_curve(h: list[list[Array]], d: int) -> list[list[Array]]:
    """Curve derivatives from homogeneous ones (The NURBS Book A4.2)."""
    order = len(h) - 1
    w = [h[k][d] for k in range(order + 1)]
    inv_w0 = 1.0 / w[0]
    out: list[list[Array]] = []
    for k in range(order + 1):
        v = list(h[k][:d])
        for i in range(1, k + 1):
            c = binomial(k, i)
            v = [v[a] - c * w[i] * out[k - i][a] for a in range(d)]
        out.append([x * inv_w0 for x in v])
    return out


def _rational_surface(h: list[list[list[Array]]], order: int) -> list[list[list[Array]]]:
    """Surface derivatives [k][l] from homogeneous ones (The NURBS Book A4.4).

    All ``k, l <= order`` are formed (not only ``k + l <= order``).
    """
    w = [[h[k][l][3] for l in range(order + 1)] for k in range(order + 1)]
    inv_w0 = 1.0 / w[0][0]
    out = [[None] * (order + 1) for _ in range(order + 1)]
    for k in range(order + 1):
        for l in range(order + 1):
            v = list(h[k][l][:3])
            for j in range(1, l + 1):
                c = binomial(l, j)
                v = [v[a] - c * w[0][j] * out[k][l - j][a] for a in range(3)]
            for i in range(1, k + 1):
                c = binomial(k, i)
                v = [v[a] - c * w[i][0] * out[k - i][l][a] for a in range(3)]
                for j in range(1, l + 1):
                    c2 = c * binomial(l, j)
                    v = [v[a] - c2 * w[i][j] * out[k - i][l - j][a] for a in range(3)]
            out[k][l] = [x * inv_w0 for x in v]
    return out


@functools.partial(jax.jit, static_argnames=("kv", "order"))
def curve_derivatives(
    control_points: Array, weights: Array | None, u: Array, kv: KnotVector, order: int
) -> Array:
    """``(..., order + 1, d)`` derivatives of a (rational) B-spline curve."""
    shape = u.shape
    u = u.reshape(-1)
    d = control_points.shape[-1]
    cols = _columns(control_points, weights)
    span, ders = _basis(u, kv, order)
    base = span - kv.degree
    acc = [[0.0] * len(cols) for _ in range(order + 1)]
    for i in range(kv.degree + 1):
        idx = base + i
        g = [col.at[idx].get(mode="promise_in_bounds") for col in cols]
        for k in range(order + 1):
            acc[k] = [acc[k][c] + ders[k][i] * g[c] for c in range(len(cols))]
    if weights is not None:
        acc = _rational_curve(acc, d)
    out = jnp.stack([jnp.stack(row[:d], axis=-1) for row in acc], axis=-2)
    return out.reshape(shape + (order + 1, d))


#: Kernel choice for surfaces: None picks by batch size (see
#: `_use_power_form`), True/False force the power-form/Cox--de Boor kernel
#: (for tests; read at trace time).
POWER_FORM: bool | None = None


def _falling(a: int, k: int) -> int:
    out = 1
    for i in range(k):
        out *= a - i
    return out


def _local_coords(u: Array, kv: KnotVector) -> tuple[Array, Array, Array]:
    """Row of the span table (uint32), local coordinate and 1/h per parameter."""
    mid, inv_h, _ = _power_table(kv)
    u = clamp_to_domain(u, kv)
    local = (find_span_static(u, kv) - kv.degree).astype(jnp.uint32)
    m = jnp.asarray(mid).at[local].get(mode="promise_in_bounds")
    ih = jnp.asarray(inv_h).at[local].get(mode="promise_in_bounds")
    return local, (u - m) * ih, ih


def _surface_power_coefficients(cols: Array, kv_u: KnotVector, kv_v: KnotVector) -> Array:
    """Per-span-pair power coefficients, flat: [su, sv, a, b, c] (row-major)."""
    p, q = kv_u.degree, kv_v.degree
    _, _, mu = _power_table(kv_u)
    _, _, mv = _power_table(kv_v)
    su, sv = mu.shape[0], mv.shape[0]
    iu = np.arange(su)[:, None] + np.arange(p + 1)  # (su, p+1)
    iv = np.arange(sv)[:, None] + np.arange(q + 1)  # (sv, q+1)
    blocks = cols[iu[:, :, None, None], iv[None, None, :, :]]  # (su, i, sv, j, c)
    t = jnp.einsum("sai,sitjc->satjc", jnp.asarray(mu), blocks)
    coef = jnp.einsum("tbj,satjc->stabc", jnp.asarray(mv), t)
    return coef.reshape(-1)


def _derivative_tables(coef: Array, p: int, q: int, nc: int, order: int) -> dict:
    """Tables of d^k/dx^k d^l/dy^l coefficients (falling factorials folded in).

    ``tables[k, l][c]`` is a ``(spans * (p + 1 - k), q + 1 - l)`` array: row
    ``span * (p + 1 - k) + a`` holds the coefficients of ``x**a y**b``,
    ``b = 0..q-l``.  Every (k, l, c) has its own table so that no gather is
    shared between outputs (XLA materialised shared gathers), and rows are
    gathered whole (a row gather of width 2-8 cost about half as much as
    the same number of scalar gathers).
    """
    c5 = coef.reshape(-1, p + 1, q + 1, nc)
    tables = {}
    for k in range(min(order, p) + 1):
        fa = np.array([_falling(a, k) for a in range(k, p + 1)], dtype=np.float64)
        for l in range(min(order, q) + 1):
            fb = np.array([_falling(b, l) for b in range(l, q + 1)], dtype=np.float64)
            t = c5[:, k:, l:, :] * jnp.asarray(fa[:, None, None] * fb[None, :, None])
            nb = q + 1 - l
            tables[k, l] = [t[..., c].reshape(-1, nb) for c in range(nc)]
    return tables


_ROW = lax.GatherDimensionNumbers(offset_dims=(1,), collapsed_slice_dims=(0,), start_index_map=(0,))


def _power_sum(table: Array, spans: Array, x: Array, y: Array, na: int) -> Array:
    """Horner evaluation of one (k, l, c) table at local coordinates (x, y)."""
    nb = table.shape[1]
    acc_x = None
    for a in range(na - 1, -1, -1):
        idx = spans * jnp.uint32(na) + jnp.uint32(a) if na > 1 else spans
        row = lax.gather(table, idx[:, None], _ROW, (1, nb),
                         mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS)
        acc_y = row[:, nb - 1]
        for b in range(nb - 2, -1, -1):
            acc_y = acc_y * y + row[:, b]
        acc_x = acc_y if acc_x is None else acc_x * x + acc_y
    return acc_x


def _table_entries(kvs: tuple[KnotVector, ...], order: int, nc: int) -> int:
    """Number of power-form coefficients the kernels would build."""
    total = nc
    for kv in kvs:
        p = kv.degree
        spans = kv.n - p
        total *= spans * sum(p + 1 - k for k in range(min(order, p) + 1))
    return total


def _use_power_form(n_points: int, kvs: tuple[KnotVector, ...], order: int, nc: int) -> bool:
    """Static choice of kernel: power form when its tables are small against N.

    Building the per-span tables costs about as much as evaluating a few
    points per table entry, so small batches (and very large control nets)
    keep the direct Cox--de Boor kernel.
    """
    if POWER_FORM is not None:
        return POWER_FORM
    return n_points >= max(4096, _table_entries(kvs, order, nc))


def _fusion_barrier(fn, pred_source: Array, *args):
    """``fn(*args)``, evaluated inside a ``lax.cond`` whose branches are equal.

    XLA:CPU fuses every consumer of a cheap value into one loop and
    recomputes the value's whole producer cone for each output (it has no
    multi-output fusion, and optimization_barrier is removed before
    fusion).  A conditional is a hard fusion boundary: the outputs of ``fn``
    are computed by one vectorised loop each and materialised.  Both
    branches are ``fn``, so the (runtime) predicate does not matter; under
    ``vmap`` with a batched predicate JAX turns it into a select of two
    identical values, which is still correct.
    """
    pred = pred_source == pred_source
    return lax.cond(pred, fn, fn, *args)


def _surface_power(control_points, weights, u, v, kv_u, kv_v, order):
    """Power-form surface kernel: returns [k][l] lists of 3 (N,) arrays."""
    p, q = kv_u.degree, kv_v.degree
    nu, nv = kv_u.n, kv_v.n
    pts = control_points.reshape(nu, nv, 3)
    # Work relative to one pole: the tables then hold differences of nearby
    # points, so rounding scales with the surface size, not its offset.
    p0 = pts[0, 0]
    rel = pts - p0
    if weights is None:
        cols = rel
    else:
        w = weights.reshape(nu, nv)
        cols = jnp.concatenate([rel * w[..., None], w[..., None]], axis=-1)
    nc = cols.shape[-1]
    coef = _surface_power_coefficients(cols, kv_u, kv_v)
    tables = _derivative_tables(coef, p, q, nc, order)
    lu, x, ihu = _local_coords(u, kv_u)
    lv, y, ihv = _local_coords(v, kv_v)
    spans = lu * jnp.uint32(kv_v.n - q) + lv
    kls = [(k, l) for k in range(min(order, p) + 1) for l in range(min(order, q) + 1)]

    def homogeneous(tables, spans, x, y):
        return tuple(_power_sum(tables[k, l][c], spans, x, y, p + 1 - k)
                     for (k, l) in kls for c in range(nc))

    vals = _fusion_barrier(homogeneous, coef[0], tables, spans, x, y)
    zero = jnp.zeros_like(x)
    h = [[[zero] * nc for _ in range(order + 1)] for _ in range(order + 1)]
    it = iter(vals)
    for (k, l) in kls:
        for c in range(nc):
            h[k][l][c] = next(it)
    out = h if weights is None else _rational_surface(h, order)
    res = [[None] * (order + 1) for _ in range(order + 1)]
    for k in range(order + 1):
        for l in range(order + 1):
            if k == 0 and l == 0:
                res[k][l] = [out[0][0][c] + p0[c] for c in range(3)]
            elif weights is None and (k > p or l > q):
                res[k][l] = [zero] * 3  # polynomial: exact zeros
            else:
                scale = (ihu ** k if k else 1.0) * (ihv ** l if l else 1.0)
                res[k][l] = [out[k][l][c] * scale for c in range(3)]
    return res


@functools.partial(jax.jit, static_argnames=("kv_u", "kv_v", "order"))
def surface_derivatives(
    control_points: Array,
    weights: Array | None,
    u: Array,
    v: Array,
    kv_u: KnotVector,
    kv_v: KnotVector,
    order: int,
) -> Array:
    """``(..., order + 1, order + 1, 3)`` partial derivatives of a surface."""
    u, v = jnp.broadcast_arrays(u, v)
    shape = u.shape
    u, v = u.reshape(-1), v.reshape(-1)
    nv = kv_v.n
    p, q = kv_u.degree, kv_v.degree
    nc0 = 3 if weights is None else 4
    if _use_power_form(u.shape[0], (kv_u, kv_v), order, nc0):
        acc = _surface_power(control_points, weights, u, v, kv_u, kv_v, order)
        out = jnp.stack(
            [jnp.stack([jnp.stack(acc[k][l], axis=-1) for l in range(order + 1)], axis=-2)
             for k in range(order + 1)],
            axis=-3,
        )
        return out.reshape(shape + (order + 1, order + 1, 3))
    cols = _columns(control_points, weights)
    nc = len(cols)
    span_u, du = _basis(u, kv_u, order)
    span_v, dv = _basis(v, kv_v, order)
    base = (span_u - p) * nv + (span_v - q)
    acc = [[[0.0] * nc for _ in range(order + 1)] for _ in range(order + 1)]
    for i in range(p + 1):
        row = [[0.0] * nc for _ in range(order + 1)]
        for j in range(q + 1):
            idx = base + (i * nv + j)
            g = [col.at[idx].get(mode="promise_in_bounds") for col in cols]
            for l in range(order + 1):
                row[l] = [row[l][c] + dv[l][j] * g[c] for c in range(nc)]
        for k in range(order + 1):
            for l in range(order + 1):
                acc[k][l] = [acc[k][l][c] + du[k][i] * row[l][c] for c in range(nc)]
    if weights is not None:
        acc = _rational_surface(acc, order)
    out = jnp.stack(
        [jnp.stack([jnp.stack(acc[k][l][:3], axis=-1) for l in range(order + 1)], axis=-2)
         for k in range(order + 1)],
        axis=-3,
    )
    return out.reshape(shape + (order + 1, order + 1, 3))
