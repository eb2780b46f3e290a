r"""Differentiable geometric constraints: area, thickness, volume, distance, fixed points.

Every constraint is a pure JAX function of geometry objects (`NurbsCurve`,
`NurbsSurface`, `BRep`), so composed with a parameterization it is
differentiable in the design variables b (``area(param.curves(b))``), under
``jit``, ``grad``, ``jacfwd`` and ``vmap``.

* :func:`area` -- the area enclosed by a closed chain of 2-D curves (an
  airfoil's upper and lower curves; gaps such as a blunt trailing edge are
  closed by straight segments).
* :func:`thickness` -- ``y_upper(x) - y_lower(x)`` where each curve reaches
  the abscissa x (Newton, then one differentiable Newton step).
* :func:`volume` -- the volume enclosed by a closed B-Rep, integrating over
  the trimmed parametric domains of its faces.
* :func:`min_distance` -- the smallest distance between fixed points or a
  :class:`Cylinder` (a fixture hole) and a surface, surfaces or B-Rep faces.
* :func:`point_offset` -- the displacement of a curve or surface point at a
  fixed parameter from its reference position (fixed leading/trailing edges).

Iterative parts (foot points, abscissa parameters) are solved without
derivatives and then differentiated exactly: by one final Newton step from a
``stop_gradient`` start (implicit function theorem) or by the envelope
theorem (the distance at the foot point does not change to first order when
the foot moves).  Those searches run in NumPy on the host through
``jax.pure_callback`` (``vmap`` calls them once per batch element): a JAX
loop per face compiled for seconds, the host iterations take milliseconds.
On an accelerator this means a small device-to-host transfer per call.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from ..brep import BRep
from ..nurbs import NurbsCurve, NurbsSurface, basis_derivatives_numpy

__all__ = [
    "Cylinder",
    "area",
    "min_distance",
    "point_offset",
    "thickness",
    "volume",
    "volume_breakpoints",
]


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _stop(tree):
    """``stop_gradient`` on every array leaf of a pytree (geometry objects)."""
    return jax.tree_util.tree_map(lax.stop_gradient, tree)


def _gauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1] (exact for degree 2n - 1)."""
    return np.polynomial.legendre.leggauss(int(n))


def _spans(knots: tuple[float, ...], degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Non-empty knot spans inside the domain: arrays of starts and ends."""
    k = np.asarray(knots, dtype=np.float64)
    n = k.size - degree - 1
    u = np.unique(k[degree : n + 1])
    return u[:-1], u[1:]


def _interior_knots(knots: tuple[float, ...], degree: int) -> np.ndarray:
    a, b = _spans(knots, degree)
    return b[:-1]


def _segment_nodes(breaks: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss nodes and weights of every interval between consecutive breaks."""
    x, w = _gauss(n)
    a, b = breaks[:-1, None], breaks[1:, None]
    half = 0.5 * (b - a)
    return (a + half * (x + 1.0)).ravel(), (half * w).ravel()


def _curve_d1(curve: NurbsCurve, t: np.ndarray) -> tuple[Array, Array]:
    """Points and first derivatives ``(N, d)`` at static parameters t.

    The basis functions at fixed t are constants (NumPy), so this is a small
    gather-and-sum in the control points and weights: much cheaper to
    compile than the general evaluator, and exact.
    """
    span, ders = _basis_ders_np(t, curve.knots, curve.degree, 1)
    idx = jnp.asarray(span[:, None] - curve.degree + np.arange(curve.degree + 1))
    return _curve_rows(curve, idx, ders[:, 0], ders[:, 1])


def _curve_rows(curve, idx: Array, n0: Array, n1: Array) -> tuple[Array, Array]:
    """Points and first derivatives of ``curve`` from basis rows found on the host: control
    points ``idx`` (N, p+1) with basis values ``n0`` and first derivatives ``n1``."""
    pts = curve.control_points[idx]  # (N, p+1, d)
    if curve.weights is None:
        return jnp.einsum("ka,kad->kd", n0, pts), jnp.einsum("ka,kad->kd", n1, pts)
    w = curve.weights[idx]
    a, da = jnp.einsum("ka,kad->kd", n0 * w, pts), jnp.einsum("ka,kad->kd", n1 * w, pts)
    wt, dwt = jnp.sum(n0 * w, axis=1)[:, None], jnp.sum(n1 * w, axis=1)[:, None]
    c = a / wt
    return c, (da - dwt * c) / wt


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _safe_norm(x: Array) -> Array:
    """Euclidean norm over the last axis, with a zero (not NaN) gradient at 0."""
    sq = jnp.sum(x * x, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def _curves(curves, name: str, dim: int | None = None) -> tuple[NurbsCurve, ...]:
    if isinstance(curves, NurbsCurve):
        curves = (curves,)
    try:
        curves = tuple(curves)
    except TypeError as exc:
        raise ValueError(f"{name} must be a NurbsCurve or a sequence of them, got {type(curves)}") from exc
    if not curves:
        raise ValueError(f"{name} is empty")
    for i, c in enumerate(curves):
        if not isinstance(c, NurbsCurve):
            raise ValueError(f"{name}[{i}] must be a NurbsCurve, got {type(c).__name__}")
        if dim is not None and c.dimension != dim:
            raise ValueError(f"{name}[{i}] must be a {dim}-D curve, got dimension {c.dimension}")
    return curves


# ---------------------------------------------------------------------------
# NumPy evaluation on the host (for the derivative-free searches)
# ---------------------------------------------------------------------------
#
# Searches that need no derivative (foot points, abscissa parameters) run on
# the host through `jax.pure_callback`: a JAX Newton loop per face and
# p-curve cost seconds of XLA compile time each (a 4-face wing took ~30 s),
# the NumPy iterations take milliseconds.  The result is then used with
# ``stop_gradient`` and differentiated exactly (see the module docstring).


def _basis_ders_np(t: np.ndarray, knots, p: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Span index ``(N,)`` and the derivatives ``(N, order + 1, p + 1)`` of the non-zero
    basis functions there (`jaxmorph.nurbs.basis_derivatives_numpy`; parameters clamped)."""
    return basis_derivatives_numpy(t, knots, p, order)


def _rational_np(h: np.ndarray, order: int) -> np.ndarray:
    """Derivatives ``[..., k, l, :3]`` of A/w from homogeneous ones ``h[..., k, l, :4]``."""
    a, w = h[..., :3], h[..., 3]
    out = np.zeros(a.shape)
    for k in range(order + 1):
        for l in range(order + 1):
            val = a[..., k, l, :].copy()
            for i in range(k + 1):
                for j in range(l + 1):
                    if i or j:
                        c = math.comb(k, i) * math.comb(l, j)
                        val -= c * w[..., i, j, None] * out[..., k - i, l - j, :]
            out[..., k, l, :] = val / w[..., 0, 0, None]
    return out


class _HostSurface:
    """NumPy evaluation of one surface (control points, weights from the callback)."""

    def __init__(self, surface: NurbsSurface, control_points, weights):
        self.ku, self.kv = surface.knots_u, surface.knots_v
        self.p, self.q = surface.degree_u, surface.degree_v
        cp = np.asarray(control_points, dtype=np.float64)
        self.rational = weights is not None
        self.cols = cp if weights is None else np.concatenate(
            [cp * np.asarray(weights)[..., None], np.asarray(weights)[..., None]], axis=-1)
        self.domain = surface.domain

    def ders(self, u, v, order: int) -> np.ndarray:
        """``(N, order + 1, order + 1, 3)``."""
        su, bu = _basis_ders_np(u, self.ku, self.p, order)
        sv, bv = _basis_ders_np(v, self.kv, self.q, order)
        iu = su[:, None] - self.p + np.arange(self.p + 1)
        iv = sv[:, None] - self.q + np.arange(self.q + 1)
        local = self.cols[iu[:, :, None], iv[:, None, :]]  # (N, p+1, q+1, c)
        h = np.einsum("nlb,nkbc->nklc", bv, np.einsum("nka,nabc->nkbc", bu, local))
        return _rational_np(h, order) if self.rational else h

    def points(self, u, v) -> np.ndarray:
        return self.ders(u, v, 0)[:, 0, 0]


class _HostCurve:
    def __init__(self, curve: NurbsCurve, control_points, weights):
        self.knots, self.p = curve.knots, curve.degree
        cp = np.asarray(control_points, dtype=np.float64)
        self.rational = weights is not None
        self.cols = cp if weights is None else np.concatenate(
            [cp * np.asarray(weights)[:, None], np.asarray(weights)[:, None]], axis=-1)
        self.domain = curve.domain

    def ders(self, t, order: int) -> np.ndarray:
        """``(N, order + 1, 2)``."""
        span, b = _basis_ders_np(t, self.knots, self.p, order)
        idx = span[:, None] - self.p + np.arange(self.p + 1)
        h = np.einsum("nka,nac->nkc", b, self.cols[idx])
        if not self.rational:
            return h
        # reuse the surface quotient rule with a trivial second direction
        hh = np.zeros(h.shape[:2] + (order + 1, 4))
        hh[:, :, 0, :2], hh[:, :, 0, 3] = h[..., :2], h[..., 2]
        return _rational_np(hh, order)[:, :, 0, :2]


# ---------------------------------------------------------------------------
# area
# ---------------------------------------------------------------------------


def _rational_points(degree: int) -> int:
    """Gauss points per span for rational integrands (not polynomial): measured
    to give ~1e-15 relative on quarter-circle spans."""
    return 2 * degree + 14


def area(
    curves: NurbsCurve | Sequence[NurbsCurve],
    reversed: Sequence[bool] | None = None,
    *,
    signed: bool = False,
) -> Float[Array, ""]:
    r"""Area enclosed by a closed chain of 2-D curves.

    $$A = \tfrac12 \oint (x\,dy - y\,dx)$$

    The curves are walked in the given order, curve ``i`` backwards when
    ``reversed[i]``; the end of each curve is joined to the start of the
    next (and the last to the first) by a straight segment, whose exact
    contribution is the shoelace term $\tfrac12 (x_a y_b - x_b y_a)$.  So a
    blunt trailing edge needs no curve of its own, and curves that already
    meet add nothing.

    Each curve is integrated span by span with Gauss-Legendre quadrature:
    for a polynomial curve of degree p the integrand has degree 2p - 1 and
    p points per span are exact; rational curves (e.g. exact circles) get
    ``2 p + 14`` points per span, which reaches rounding error on arcs of up
    to a quarter circle per span.  Coordinates are taken relative to the
    first curve's first control point (the area does not depend on it).

    Args:
        curves: one closed 2-D curve, or a chain of 2-D curves.  An airfoil
            given as upper and lower curves both running from the leading
            to the trailing edge is ``area([upper, lower], [False, True])``.
        reversed: which curves to walk backwards (default: none).
        signed: return the signed area (positive when the chain runs
            counter-clockwise) instead of its absolute value.

    Returns:
        The (absolute, or signed) area, a scalar.
    """
    curves = _curves(curves, "curves", dim=2)
    if reversed is None:
        reversed = (False,) * len(curves)
    reversed = tuple(bool(r) for r in reversed)
    if len(reversed) != len(curves):
        raise ValueError(f"reversed must have one entry per curve ({len(curves)}), got {len(reversed)}")
    origin = lax.stop_gradient(curves[0].control_points[0])
    total = jnp.zeros(())
    ends = []
    for curve, rev in zip(curves, reversed):
        a, b = _spans(curve.knots, curve.degree)
        n = _rational_points(curve.degree) if curve.is_rational else max(curve.degree, 1)
        t, w = _segment_nodes(np.append(a, b[-1]), n)
        xy, dxy = _curve_d1(curve, t)
        xy = xy - origin
        part = 0.5 * jnp.sum(jnp.asarray(w) * (xy[:, 0] * dxy[:, 1] - xy[:, 1] * dxy[:, 0]))
        total = total + (-part if rev else part)
        e = _curve_d1(curve, np.asarray(curve.domain))[0] - origin
        ends.append((e[1], e[0]) if rev else (e[0], e[1]))
    for i in range(len(curves)):
        pa = ends[i][1]
        pb = ends[(i + 1) % len(curves)][0]
        total = total + 0.5 * (pa[0] * pb[1] - pb[0] * pa[1])
    return total if signed else jnp.abs(total)


# ---------------------------------------------------------------------------
# thickness
# ---------------------------------------------------------------------------


def _curve_samples(curve: NurbsCurve, per_span: int = 8) -> np.ndarray:
    a, b = _spans(curve.knots, curve.degree)
    s = np.linspace(0.0, 1.0, per_span + 1)[:-1]
    t = (a[:, None] + (b - a)[:, None] * s).ravel()
    return np.append(t, b[-1])


def _host_abscissa(curve: NurbsCurve, axis: int, iterations: int, arrays):
    """Host (NumPy) solve of ``C(t)[axis] = x``: the first sampled interval that brackets
    x, then safeguarded Newton (a step leaving the bracket becomes bisection)."""
    cp, w, x = arrays
    x = np.asarray(x, dtype=np.float64)
    c = _HostCurve(curve, cp, w)
    ts = _curve_samples(curve)
    d = c.ders(ts, 0)[:, 0, axis][None, :] - x[:, None]
    bracket = d[:, :-1] * d[:, 1:] <= 0
    found = np.any(bracket, axis=1)
    i = np.argmax(bracket, axis=1)
    a, b = ts[i], ts[i + 1]
    rows = np.arange(x.size)
    fa, fb = d[rows, i], d[rows, i + 1]
    den = np.where(fa != fb, fa - fb, 1.0)
    t = np.where(fa != fb, a + (b - a) * fa / den, 0.5 * (a + b))
    for _ in range(iterations):
        der = c.ders(t, 1)
        f, df = der[:, 0, axis] - x, der[:, 1, axis]
        same = np.sign(f) == np.sign(fa)
        a, fa, b = np.where(same, t, a), np.where(same, f, fa), np.where(same, b, t)
        tn = t - f / np.where(df != 0, df, 1.0)
        ok = (df != 0) & (tn > np.minimum(a, b)) & (tn < np.maximum(a, b))
        tn = np.where(f == 0, t, np.where(ok, tn, 0.5 * (a + b)))
        if np.array_equal(tn, t):
            break
        t = tn
    return t, found


def _abscissa_parameter(curve: NurbsCurve, x: Array, axis: int, iterations: int = 60):
    """Parameter where the curve's coordinate ``axis`` equals x: (t, found), no derivative
    (solved on the host: a JAX loop here cost more compile time than everything else)."""
    args = lax.stop_gradient((curve.control_points, curve.weights, x))
    shapes = (jax.ShapeDtypeStruct(x.shape, jnp.float64), jax.ShapeDtypeStruct(x.shape, jnp.bool_))
    t, found = jax.pure_callback(lambda a: _host_abscissa(curve, axis, iterations, a), shapes, args,
                                 vmap_method="sequential")
    return lax.stop_gradient(t), found


def thickness(
    upper: NurbsCurve,
    lower: NurbsCurve,
    x: ArrayLike,
    *,
    axis: int = 0,
) -> Float[Array, "..."]:
    r"""Thickness ``y_upper - y_lower`` at abscissae x (airfoil thickness at x/c).

    For each curve the parameter $t^*$ where $x(t^*) = x$ is found by
    sampling and safeguarded Newton, with no derivative (on the host,
    through ``jax.pure_callback``); then one Newton step
    from $t_0 = $ ``stop_gradient``$(t^*)$,
    $t = t_0 - (x(t_0) - x) / x'(t_0)$, carries the exact first derivative
    $dt/dP = -(\partial x/\partial P) / x'$ (implicit function theorem), so
    ``grad`` and ``jacfwd`` with respect to the control points and to x are
    exact.

    Args:
        upper, lower: 2-D curves, each reaching every requested abscissa
            once (e.g. the upper and lower airfoil curves from leading to
            trailing edge).
        x: abscissae, a scalar or an array; in the curves' coordinates (for
            a unit chord from x = 0 this is x/c).
        axis: the coordinate that x measures (0: x, thickness along y; 1: y,
            thickness along x).

    Returns:
        ``upper[1 - axis] - lower[1 - axis]`` at x, with the shape of x.
        An abscissa that a curve does not reach is a run-time error
        (``eqx.error_if``).
    """
    upper = _curves(upper, "upper", dim=2)
    lower = _curves(lower, "lower", dim=2)
    if len(upper) != 1 or len(lower) != 1:
        raise ValueError("upper and lower must be single NurbsCurve objects")
    if axis not in (0, 1):
        raise ValueError(f"axis must be 0 or 1, got {axis!r}")
    x = jnp.asarray(x, dtype=jnp.float64)
    shape = x.shape
    xf = x.reshape(-1)
    other = 1 - axis
    ys = []
    for curve, name in ((upper[0], "upper"), (lower[0], "lower")):
        t0, found = _abscissa_parameter(curve, xf, axis)
        t0 = eqx.error_if(t0, ~found, f"thickness: x outside the range of the {name} curve")
        t0 = lax.stop_gradient(t0)
        der = curve.derivatives(t0, 1)
        t = t0 - (der[:, 0, axis] - xf) / der[:, 1, axis]
        ys.append(curve.evaluate(t)[:, other])
    return (ys[0] - ys[1]).reshape(shape)


# ---------------------------------------------------------------------------
# point offsets
# ---------------------------------------------------------------------------


def point_offset(
    geometry: NurbsCurve | NurbsSurface,
    parameter: ArrayLike,
    reference: ArrayLike,
) -> Float[Array, "... d"]:
    r"""Displacement ``C(t) - reference`` (or ``S(u, v) - reference``) of fixed-parameter points.

    Equality constraints ``point_offset(...) == 0`` hold a leading or
    trailing edge (or any parameter point) where it is.

    Args:
        geometry: a `NurbsCurve` (``parameter`` of shape ``(...)``) or a
            `NurbsSurface` (``parameter`` of shape ``(..., 2)``: (u, v)).
        parameter: the fixed parameters.
        reference: reference positions, shape ``(..., d)`` (broadcast
            against the evaluated points).

    Returns:
        ``(..., d)`` displacements.
    """
    parameter = jnp.asarray(parameter, dtype=jnp.float64)
    reference = jnp.asarray(reference, dtype=jnp.float64)
    if isinstance(geometry, NurbsCurve):
        pts = geometry.evaluate(parameter)
    elif isinstance(geometry, NurbsSurface):
        if parameter.ndim == 0 or parameter.shape[-1] != 2:
            raise ValueError(f"parameter must have shape (..., 2) for a surface, got {parameter.shape}")
        pts = geometry.evaluate(parameter[..., 0], parameter[..., 1])
    else:
        raise ValueError(f"geometry must be a NurbsCurve or NurbsSurface, got {type(geometry).__name__}")
    d = pts.shape[-1]
    if reference.ndim == 0 or reference.shape[-1] != d:
        raise ValueError(f"reference must have shape (..., {d}), got {reference.shape}")
    try:
        np.broadcast_shapes(pts.shape, reference.shape)
    except ValueError as exc:
        raise ValueError(
            f"reference of shape {reference.shape} does not broadcast with the points {pts.shape}"
        ) from exc
    return pts - reference


# ---------------------------------------------------------------------------
# volume
# ---------------------------------------------------------------------------


def _crossings(pcurve: NurbsCurve, knots_u: np.ndarray, knots_v: np.ndarray, scale: float) -> tuple:
    """P-curve parameters where it crosses the lines ``u = knots_u[i]`` and ``v = knots_v[j]``."""
    if knots_u.size == 0 and knots_v.size == 0:
        return ()
    host = _HostCurve(pcurve, pcurve.control_points, pcurve.weights)
    t = _curve_samples(pcurve, per_span=16)
    uv = host.ders(t, 0)[:, 0]
    tol = 1e-12 * scale
    lo_t, hi_t, coord, value = [], [], [], []
    for c, values in ((0, knots_u), (1, knots_v)):
        for k in values:
            g = uv[:, c] - k
            s = np.where(np.abs(g) <= tol, 0.0, np.sign(g))
            nz = np.flatnonzero(s)
            if nz.size < 2:
                continue
            change = np.flatnonzero(s[nz[:-1]] != s[nz[1:]])
            for i in change:
                a, b = nz[i], nz[i + 1]
                if b == a + 1:
                    lo_t.append(t[a]), hi_t.append(t[b]), coord.append(c), value.append(k)
                else:  # the curve runs on the line between samples a+1 .. b-1
                    lo_t.append(t[a + 1]), hi_t.append(t[a + 1]), coord.append(c), value.append(k)
                    lo_t.append(t[b - 1]), hi_t.append(t[b - 1]), coord.append(c), value.append(k)
    if not lo_t:
        return ()
    lo, hi = np.array(lo_t), np.array(hi_t)
    coord, value = np.array(coord), np.array(value)
    rows = np.arange(lo.size)
    s_lo = np.sign(host.ders(lo, 0)[rows, 0, coord] - value)
    for _ in range(64):  # bisection, all crossings at once
        mid = 0.5 * (lo + hi)
        s_mid = np.sign(host.ders(mid, 0)[rows, 0, coord] - value)
        left = s_mid == s_lo
        lo, hi = np.where(left, mid, lo), np.where(left, hi, mid)
    return tuple(float(x) for x in np.unique(0.5 * (lo + hi)))


def volume_breakpoints(brep: BRep) -> tuple[tuple[tuple[tuple[float, ...], ...], ...], ...]:
    """Where each p-curve crosses its surface's interior knot lines (static data for `volume`).

    Returns ``breaks[face][loop][coedge]``: a tuple of p-curve parameters,
    computed in NumPy from the (concrete) p-curves and knot vectors.  The
    integrand of :func:`volume` is piecewise polynomial, with pieces
    separated by these crossings; splitting the quadrature there makes it
    exact for polynomial faces.  A morph that moves only surface control
    points keeps p-curves and knots, hence these breakpoints: compute them
    once on the reference model and pass them to `volume` under ``jit``.
    """
    if not isinstance(brep, BRep):
        raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
    out = []
    for i, face in enumerate(brep.faces):
        s = face.surface
        for loop in face.loops:
            for co in loop.coedges:
                if _is_traced(co.pcurve.control_points) or (
                    co.pcurve.weights is not None and _is_traced(co.pcurve.weights)
                ):
                    raise ValueError(
                        f"volume_breakpoints: face {i} has traced p-curves; call it outside jit "
                        "on the reference model"
                    )
        ku = _interior_knots(s.knots_u, s.degree_u)
        kv = _interior_knots(s.knots_v, s.degree_v)
        (u0, u1), (v0, v1) = s.domain
        scale = max(1.0, abs(u0), abs(u1), abs(v0), abs(v1))
        out.append(tuple(tuple(_crossings(co.pcurve, ku, kv, scale) for co in loop.coedges)
                         for loop in face.loops))
    return tuple(out)


def _default_breaks(brep: BRep):
    """`volume_breakpoints` of ``brep``, or no breaks (with a warning) where its p-curves are traced."""
    try:
        return volume_breakpoints(brep)
    except ValueError:
        warnings.warn(
            "volume: the p-curves are traced, so the quadrature is not split where they cross "
            "knot lines; pass breaks=volume_breakpoints(reference) for exact quadrature",
            stacklevel=3,
        )
        return tuple(tuple(tuple(() for _ in loop.coedges) for loop in f.loops) for f in brep.faces)


def _coedge_breaks(pc, cbreaks) -> np.ndarray:
    """A p-curve's quadrature breaks: its knots and the given crossings inside its domain."""
    ka, kb = _spans(pc.knots, pc.degree)
    lo, hi = pc.domain
    return np.unique(np.concatenate([ka, kb, [b for b in cbreaks if lo < b < hi]]))


def _inner_layout(s):
    """How a face's flux integral runs: inside along the direction with fewer knot spans.
    ``(inner_u, span starts, span ends, inner degree, outer degree, Gauss nodes, weights, inner
    coordinate, outer coordinate)``."""
    su, sv = _spans(s.knots_u, s.degree_u), _spans(s.knots_v, s.degree_v)
    inner_u = su[0].size <= sv[0].size
    ia, ib = su if inner_u else sv
    deg_in, deg_out = (s.degree_u, s.degree_v) if inner_u else (s.degree_v, s.degree_u)
    xi, wi = _gauss(_inner_points(deg_in, s.is_rational))
    c_in, c_out = (0, 1) if inner_u else (1, 0)
    return inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out


def _inner_points(degree: int, rational: bool) -> int:
    n = math.ceil(3 * degree / 2)
    return n + 8 if rational else n


def _outer_points(p: int, q: int, r: int, rational: bool) -> int:
    # F (the inner integral) has degree <= 3p in the inner and 3q - 1 in the
    # outer direction; along a degree-r p-curve times its derivative:
    # (3p + 3q - 1) r + r - 1.  Capped: past ~24 points the error of the
    # smooth integrand is at rounding level anyway.
    n = math.ceil(((3 * p + 3 * q - 1) * r + r) / 2)
    return min(n + (8 if rational else 0), 24)


def _face_flux(face, breaks, origin: Array, subdivide: int) -> Array:
    r"""$\iint_D S \cdot (S_u \times S_v)\,du\,dv$ over the face's trimmed domain D."""
    s = face.surface
    inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out = _inner_layout(s)
    outer_in, outer_out, w_out = [], [], []
    for loop, lbreaks in zip(face.loops, breaks):
        for co, cbreaks in zip(loop.coedges, lbreaks):
            pc = co.pcurve
            brk = _coedge_breaks(pc, cbreaks)
            if subdivide > 1:
                f = np.linspace(0.0, 1.0, subdivide + 1)[:-1]
                brk = np.append((brk[:-1, None] + np.diff(brk)[:, None] * f).ravel(), brk[-1])
            n = _outer_points(deg_in, deg_out, pc.degree, s.is_rational or pc.is_rational)
            t, w = _segment_nodes(brk, n)
            uv, duv = _curve_d1(pc, t)
            sign = -1.0 if co.reversed else 1.0
            outer_in.append(uv[:, c_in])
            outer_out.append(uv[:, c_out])
            w_out.append(sign * jnp.asarray(w) * duv[:, c_out])
    if not outer_in:
        return jnp.zeros(())
    a_in = jnp.concatenate(outer_in)
    a_out = jnp.concatenate(outer_out)
    wgt = jnp.concatenate(w_out)
    ia_, ib_ = jnp.asarray(ia), jnp.asarray(ib)
    c = jnp.clip(a_in[:, None], ia_, ib_)  # (M, K)
    half = 0.5 * (c - ia_)
    x_in = ia_[:, None] + half[..., None] * (jnp.asarray(xi) + 1.0)  # (M, K, n)
    x_out = jnp.broadcast_to(a_out[:, None, None], x_in.shape)
    uu, vv = (x_in, x_out) if inner_u else (x_out, x_in)
    der = s.derivatives(uu, vv, 1)
    pos, d_u, d_v = der[..., 0, 0, :] - origin, der[..., 1, 0, :], der[..., 0, 1, :]
    f = _dot(pos, jnp.cross(d_u, d_v))
    inner = jnp.sum(f * jnp.asarray(wi) * half[..., None], axis=(1, 2))
    # Green: int_D f = oint F dv (inner along u), = -oint G du (inner along v)
    flux = jnp.sum(inner * wgt)
    return flux if inner_u else -flux


def volume(
    brep: BRep,
    *,
    breaks=None,
    origin: ArrayLike | None = None,
    subdivide: int = 1,
    check_closed: bool = True,
) -> Float[Array, ""]:
    r"""Volume enclosed by a closed B-Rep, from its trimmed NURBS faces.

    By the divergence theorem, with the outward normal of face f
    $\pm S_u \times S_v$ (minus when the face is ``reversed``),

    $$V = \frac13 \sum_f \pm \iint_{D_f} (S - o) \cdot (S_u \times S_v)\,du\,dv,$$

    with $D_f$ the face's trimmed parametric domain and o the ``origin``.
    Each domain integral becomes a loop integral in parameter space (Green's
    theorem): $\iint_D f\,du\,dv = \oint_{\partial D} F\,dv$ with
    $F(u, v) = \int_{u_0}^{u} f(s, v)\,ds$.  The inner integral is
    Gauss-Legendre on every knot span of the surface (clipped at u), the
    loop integral Gauss-Legendre along every p-curve of every loop (outer
    and inner), walked in its coedge's direction (OCC's convention: the
    domain lies to the left), on every p-curve knot span, split where the
    p-curve crosses a surface knot line.  The inner direction is the one
    with fewer knot spans (then $-\oint G\,du$, G integrated along v).

    For polynomial (non-rational) faces and p-curves the quadrature is exact
    up to rounding when the crossings are known (``breaks``; the number of
    points per interval is capped at 24, which was at rounding level for
    degree-8 trimming curves); rational faces (cylinders, fillets) get extra
    points (a tube of rational cylinders with holes in its planar faces:
    4e-16 relative to the exact volume).

    Args:
        brep: a B-Rep whose faces bound a closed volume (closed shells).
        breaks: `volume_breakpoints` of this model or of the reference model
            it was morphed from (same p-curves and knots).  None: computed
            here when the p-curves are concrete (also inside ``jit`` when
            they are constants); when they are traced, only the p-curves'
            knots split the quadrature (a warning says so): 8e-5 relative
            error on the lofted wing, whose skin's p-curves cross 188 knot
            lines.
        origin: the point o (default: the coordinate origin).  For a closed
            surface V does not depend on it; with small gaps between faces
            it does, by about gap area times distance.
        subdivide: split every quadrature interval into this many parts
            (for a convergence check).
        check_closed: raise ``ValueError`` when the B-Rep has open shells or
            faces in no shell.

    Returns:
        The enclosed volume (positive for outward-oriented shells).
    """
    if not isinstance(brep, BRep):
        raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
    if check_closed:
        if brep.free_faces:
            raise ValueError(f"brep: faces {brep.free_faces} belong to no shell; the volume is not closed")
        if not brep.shells:
            raise ValueError("brep has no shells; the volume is not closed")
        open_shells = [i for i, sh in enumerate(brep.shells) if not sh.closed]
        if open_shells:
            raise ValueError(f"brep: shells {open_shells} are open; the volume is not closed")
    if not isinstance(subdivide, (int, np.integer)) or subdivide < 1:
        raise ValueError(f"subdivide must be a positive int, got {subdivide!r}")
    if breaks is None:
        breaks = _default_breaks(brep)
    if len(breaks) != len(brep.faces) or any(
        len(b) != len(f.loops) or any(len(bl) != len(lp.coedges) for bl, lp in zip(b, f.loops))
        for b, f in zip(breaks, brep.faces)
    ):
        raise ValueError("breaks do not match the faces, loops and coedges of brep")
    if origin is None:
        origin = jnp.zeros(3)
    origin = jnp.asarray(origin, dtype=jnp.float64)
    if origin.shape != (3,):
        raise ValueError(f"origin must have shape (3,), got {origin.shape}")
    total = jnp.zeros(())
    for face, fbreaks in zip(brep.faces, breaks):
        flux = _face_flux(face, fbreaks, origin, int(subdivide))
        total = total + (-flux if face.reversed else flux)
    return total / 3.0


# ---------------------------------------------------------------------------
# minimum distance
# ---------------------------------------------------------------------------


class Cylinder(eqx.Module):
    r"""A solid finite cylinder (e.g. a fixture hole): axis point, direction, radius, depth.

    The cylinder is $\{a + t d + \rho e : 0 \le t \le h,\ \rho \le r,\ e \perp d\}$
    with ``a = point``, ``d = direction`` (normalised), ``r = radius`` and
    ``h = depth``: it starts at ``point`` and extends ``depth`` along
    ``direction``.  All four are arrays, so a constraint is differentiable
    in them too.
    """

    point: Float[Array, " 3"]
    direction: Float[Array, " 3"]
    radius: Float[Array, ""]
    depth: Float[Array, ""]

    def __init__(self, point: ArrayLike, direction: ArrayLike, radius: ArrayLike, depth: ArrayLike):
        point = jnp.asarray(point, dtype=jnp.float64)
        direction = jnp.asarray(direction, dtype=jnp.float64)
        radius = jnp.asarray(radius, dtype=jnp.float64)
        depth = jnp.asarray(depth, dtype=jnp.float64)
        for name, a, shape in (("point", point, (3,)), ("direction", direction, (3,)),
                               ("radius", radius, ()), ("depth", depth, ())):
            if a.shape != shape:
                raise ValueError(f"Cylinder {name} must have shape {shape}, got {a.shape}")
        # checked in NumPy: inside a jit trace even jnp operations on constants give tracers
        if not _is_traced(direction) and not float(np.linalg.norm(np.asarray(direction))) > 0:
            raise ValueError("Cylinder direction must be non-zero")
        for name, a in (("radius", radius), ("depth", depth)):
            if not _is_traced(a) and not float(a) >= 0:
                raise ValueError(f"Cylinder {name} must be non-negative, got {float(a)}")
        self.point = point
        self.direction = direction / jnp.linalg.norm(direction)
        self.radius = radius
        self.depth = depth

    def project(self, x: ArrayLike) -> Float[Array, "... 3"]:
        """The nearest point of the (solid) cylinder to each x: ``(..., 3) -> (..., 3)``."""
        x = jnp.asarray(x, dtype=jnp.float64)
        y = x - self.point
        t = jnp.sum(y * self.direction, axis=-1, keepdims=True)
        radial = y - t * self.direction
        rho = _safe_norm(radial)[..., None]
        e = jnp.where(rho > 0, radial / jnp.where(rho > 0, rho, 1.0), 0.0)
        return self.point + jnp.clip(t, 0.0, self.depth) * self.direction + jnp.minimum(rho, self.radius) * e

    def distance(self, x: ArrayLike) -> Float[Array, "..."]:
        """Distance from each x to the cylinder (0 inside it)."""
        x = jnp.asarray(x, dtype=jnp.float64)
        return _safe_norm(x - self.project(x))



# -- host-side foot-point search ----------------------------------------------


class _HostTarget:
    """Nearest-point map P of the obstacle and $I - \\nabla P$, in NumPy; rows = targets."""

    def __init__(self, kind: str, arrays):
        self.kind = kind
        self.arrays = [np.asarray(a, dtype=np.float64) for a in arrays]

    @property
    def count(self) -> int:
        return self.arrays[0].shape[0] if self.kind == "points" else 1

    def subset(self, rows: np.ndarray) -> _HostTarget:
        if self.kind != "points":
            return self
        return _HostTarget("points", [self.arrays[0][rows]])

    def _expand(self, a, x):
        return a.reshape((a.shape[0],) + (1,) * (x.ndim - 2) + (3,))

    def _frame(self, x: np.ndarray):
        """Cylinder coordinates of ``x``: axial ``t``, radius ``rho`` and the unit radial direction."""
        a, d = self.arrays[0], self.arrays[1]
        y = x - a
        t = y @ d
        radial = y - t[..., None] * d
        rho = np.linalg.norm(radial, axis=-1)
        e = np.where(rho[..., None] > 0, radial / np.where(rho > 0, rho, 1.0)[..., None], 0.0)
        return t, rho, e

    def project(self, x: np.ndarray) -> np.ndarray:
        """``x (T, ..., 3)`` -> ``(T, ..., 3)``."""
        if self.kind == "points":
            return np.broadcast_to(self._expand(self.arrays[0], x), x.shape)
        a, d, r, h = self.arrays
        t, rho, e = self._frame(x)
        return a + np.clip(t, 0.0, h)[..., None] * d + np.minimum(rho, r)[..., None] * e

    def q(self, x: np.ndarray) -> np.ndarray:
        """$I - \\nabla P(x)$: ``(T, ..., 3, 3)``."""
        eye = np.eye(3)
        if self.kind == "points":
            return np.broadcast_to(eye, x.shape + (3,))
        a, d, r, h = self.arrays
        t, rho, e = self._frame(x)
        dd = np.outer(d, d)
        ee = e[..., :, None] * e[..., None, :]
        along = ((t > 0) & (t < h))[..., None, None] * dd
        outside = rho > r
        scale = np.where(outside, r / np.where(rho > 0, rho, 1.0), 1.0)[..., None, None]
        across = scale * (eye - dd - np.where(outside[..., None, None], ee, 0.0))
        return eye - along - across


def _host_newton(ders, points, target: _HostTarget, theta, lo, hi, iterations: int):
    """Bounded Newton on ``1/2 d(x(theta))^2`` for every target, ``theta (T, k)``.

    ``ders(theta) -> (x (T, 3), jac (T, 3, k), second (T, 3, k, k))``;
    ``points(theta (M, k)) -> (M, 3)``.  The exact Hessian where it is
    positive definite, else Gauss-Newton (with a negligible Levenberg term
    for singular Jacobians at poles); a parameter on a bound that the
    gradient pushes outwards is frozen (active set); the step length is the
    first of 1, 1/2, ..., 2^-16 that decreases the distance, for that step
    and then for a steepest-descent step; when none does, the point is done.
    """
    theta = theta.copy()
    k = theta.shape[1]
    span = hi - lo
    alphas = 0.5 ** np.arange(17)
    active = np.arange(theta.shape[0])
    for _ in range(iterations):
        if active.size == 0:
            break
        th, tgt = theta[active], target.subset(active)
        x, jac, second = ders(th)
        r = x - tgt.project(x)
        qm = tgt.q(x)
        g = np.einsum("tck,tc->tk", jac, r)
        gn = np.einsum("tck,tcd,tdl->tkl", jac, qm, jac)
        hess = gn + np.einsum("tc,tckl->tkl", r, second)
        free = ~(((th <= lo) & (g > 0)) | ((th >= hi) & (g < 0)))
        step = np.zeros_like(th)
        for m in (gn, hess):  # Newton overrides Gauss-Newton where it is usable
            mm = np.where(free[:, :, None] & free[:, None, :], m, 0.0)
            lam = 1e-12 * np.trace(m, axis1=1, axis2=2) + 1e-300
            mm = mm + np.where(free, lam[:, None], 1.0)[:, :, None] * np.eye(k)
            gf = np.where(free, g, 0.0)
            if k == 1:
                ok = mm[:, 0, 0] > 0
                d = -gf / np.where(ok, mm[:, 0, 0], 1.0)[:, None]
            else:
                det = mm[:, 0, 0] * mm[:, 1, 1] - mm[:, 0, 1] * mm[:, 1, 0]
                ok = (det > 0) & (mm[:, 0, 0] > 0)
                sd = np.where(ok, det, 1.0)
                d = -np.stack([mm[:, 1, 1] * gf[:, 0] - mm[:, 0, 1] * gf[:, 1],
                               mm[:, 0, 0] * gf[:, 1] - mm[:, 1, 0] * gf[:, 0]], axis=1) / sd[:, None]
            step = np.where(ok[:, None], d, step)
        # scale (not clip) to at most a quarter of the range: keeps the direction
        sd = -np.where(free, g, 0.0) / (np.trace(gn, axis1=1, axis2=2) + 1e-300)[:, None]
        dirs = []
        for d in (np.where(free, step, 0.0), sd):
            big = np.max(np.abs(d) / (0.25 * span), axis=1, initial=0.0)
            dirs.append(d / np.maximum(big, 1.0)[:, None])
        # converged when the step is below 1e-13 of the range (the distance is then
        # exact to rounding, being stationary; its gradient to ~1e-13)
        moving = np.any(np.abs(dirs[0]) > 1e-13 * np.maximum(span, np.abs(th)), axis=1)
        # step lengths 1, 1/2, ..., 2^-16 of the Newton (or Gauss-Newton) step, then of
        # a steepest-descent step (a nearly singular model can point almost across
        # the descent); only the points that have not decreased yet are evaluated
        f0 = np.sum(r * r, axis=-1)
        new = th.copy()
        todo = np.arange(th.shape[0])
        for d, lengths in ((dirs[0], alphas[:1]), (dirs[0], alphas[1:]), (dirs[1], alphas)):
            if todo.size == 0:
                break
            trial = np.clip(th[todo][None] + lengths[:, None, None] * d[todo][None], lo, hi)  # (A, R, k)
            xt = points(trial.reshape(-1, k)).reshape(lengths.size, todo.size, 3).swapaxes(0, 1)
            ft = np.sum((xt - tgt.subset(todo).project(xt)) ** 2, axis=-1)  # (R, A)
            better = ft < f0[todo][:, None]
            hit = np.any(better, axis=1)
            first = np.argmax(better, axis=1)
            new[todo[hit]] = trial[first[hit], np.flatnonzero(hit)]
            todo = todo[~hit]
        theta[active] = new
        # done: no step left, or no decrease possible any more (rounding)
        improved = np.ones(th.shape[0], dtype=bool)
        improved[todo] = False
        active = active[moving & improved]
    return theta


def _segments_np(curves: Sequence[_HostCurve], per_span: int = 8) -> np.ndarray:
    segs = []
    for c in curves:
        a, b = _spans(c.knots, c.p)
        t = np.append((a[:, None] + (b - a)[:, None] * np.linspace(0, 1, per_span + 1)[:-1]).ravel(), b[-1])
        uv = c.ders(t, 0)[:, 0]
        segs.append(np.stack([uv[:-1], uv[1:]], axis=1))
    return np.concatenate(segs)


def _inside_np(segs: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Even-odd test (ray towards +u) of ``(N, 2)`` parameter points."""
    out = np.zeros(uv.shape[0], dtype=bool)
    ua, va, ub, vb = segs[:, 0, 0], segs[:, 0, 1], segs[:, 1, 0], segs[:, 1, 1]
    dv = np.where(vb != va, vb - va, 1.0)
    for i in range(0, uv.shape[0], 1024):
        u, v = uv[i:i + 1024, 0, None], uv[i:i + 1024, 1, None]
        straddle = (va > v) != (vb > v)
        xc = ua + (v - va) * (ub - ua) / dv
        out[i:i + 1024] = np.count_nonzero(straddle & (xc > u), axis=1) % 2 == 1
    return out


def _starts(pts: np.ndarray, target: _HostTarget, shape: tuple[int, ...], starts: int, ok=None):
    """Up to ``starts`` start samples per target: the best local minima of the sampled
    distance (over the sample grid of the given shape), best first: ``(T, starts)``;
    and whether any sample was allowed (``ok``).  Targets go in chunks of ~2e6 distances."""
    n_t = target.count
    chunk = max(1, 2_000_000 // max(pts.shape[0], 1))
    order = np.zeros((n_t, starts), dtype=np.int64)
    found = np.zeros(n_t, dtype=bool)
    for lo in range(0, n_t, chunk):
        rows = np.arange(lo, min(n_t, lo + chunk))
        tgt = target.subset(rows)
        x = np.broadcast_to(pts, (rows.size,) + pts.shape)
        d2 = np.sum((x - tgt.project(x)) ** 2, axis=-1)  # (T, G)
        if ok is not None:
            d2 = np.where(ok[None], d2, np.inf)
        grid = d2.reshape((-1,) + shape)
        padded = np.pad(grid, [(0, 0)] + [(1, 1)] * len(shape), constant_values=np.inf)
        local = np.ones(grid.shape, dtype=bool)
        for offset in np.ndindex(*(3,) * len(shape)):
            if all(o == 1 for o in offset):
                continue
            sl = (slice(None),) + tuple(slice(o, o + n) for o, n in zip(offset, shape))
            local &= grid <= padded[sl]
        score = np.where(local.reshape(d2.shape) & np.isfinite(d2), d2, np.inf)
        best = np.argsort(score, axis=1, kind="stable")[:, :starts]
        if best.shape[1] < starts:  # fewer samples than starts
            best = np.pad(best, [(0, 0), (0, starts - best.shape[1])], mode="edge")
        nearest = np.argmin(d2, axis=1)[:, None]
        order[rows] = np.where(np.isfinite(np.take_along_axis(score, best, 1)), best, nearest)
        found[rows] = np.isfinite(np.min(d2, axis=1))
    return order, found


def _best_of(target: _HostTarget, x: np.ndarray, n_t: int, starts: int, ok=None) -> np.ndarray:
    """Index (T,) of the best of the ``starts`` results per target (``x (T * starts, 3)``)."""
    d2 = np.sum((x - target.project(x[:, None])[:, 0]) ** 2, axis=-1).reshape(n_t, starts)
    if ok is not None:
        d2 = np.where(ok.reshape(n_t, starts), d2, np.inf)
    return np.argmin(d2, axis=1)


def _host_feet(surface: NurbsSurface, pcurves, trimmed: bool, kind: str, samples: int,
               iterations: int, starts: int, arrays):
    """The callback: foot parameters on one face for every target.

    Returns ``uv (T, 2)``, ``valid (T,)`` (the foot lies inside the trimmed
    domain) and ``ts (C, T)``, the foot parameter along each p-curve.
    """
    s_cp, s_w, pc_arrays, t_arrays = arrays
    surf = _HostSurface(surface, s_cp, s_w)
    curves = [_HostCurve(pc, cp, w) for pc, (cp, w) in zip(pcurves, pc_arrays)]
    target = _HostTarget(kind, t_arrays)
    n_t = target.count
    rows = np.repeat(np.arange(n_t), starts)
    multi = target.subset(rows)
    (u0, u1), (v0, v1) = surf.domain
    gu = _grid_1d(surf.ku, surf.p, samples, 256)
    gv = _grid_1d(surf.kv, surf.q, samples, 256)
    grid = np.stack([a.ravel() for a in np.meshgrid(gu, gv, indexing="ij")], axis=1)
    segs = _segments_np(curves) if trimmed else None
    ok = _inside_np(segs, grid) if trimmed else None
    k, any_ok = _starts(surf.points(grid[:, 0], grid[:, 1]), target, (gu.size, gv.size), starts, ok)

    def ders2(theta):
        d = surf.ders(theta[:, 0], theta[:, 1], 2)
        jac = np.stack([d[:, 1, 0], d[:, 0, 1]], axis=-1)
        second = np.stack([np.stack([d[:, 2, 0], d[:, 1, 1]], -1),
                           np.stack([d[:, 1, 1], d[:, 0, 2]], -1)], -2)
        return d[:, 0, 0], jac, second

    uv = _host_newton(ders2, lambda th: surf.points(th[:, 0], th[:, 1]), multi, grid[k.ravel()],
                      np.array([u0, v0]), np.array([u1, v1]), iterations)
    inside = _inside_np(segs, uv) if trimmed else None
    pick = _best_of(multi, surf.points(uv[:, 0], uv[:, 1]), n_t, starts, inside)
    chosen = np.arange(n_t) * starts + pick
    uv = uv[chosen]
    valid = inside[chosen] & any_ok if trimmed else np.ones(n_t, dtype=bool)
    ts = np.zeros((len(curves), n_t))
    for i, c in enumerate(curves):
        a, b = c.domain
        t = _grid_1d(c.knots, c.p, samples, 1024)
        uvc = c.ders(t, 0)[:, 0]
        kk, _ = _starts(surf.points(uvc[:, 0], uvc[:, 1]), target, (t.size,), starts)

        def ders1(theta, c=c):
            cd = c.ders(theta[:, 0], 2)
            d = surf.ders(cd[:, 0, 0], cd[:, 0, 1], 2)
            du, dv = cd[:, 1, 0, None], cd[:, 1, 1, None]
            x1 = d[:, 1, 0] * du + d[:, 0, 1] * dv
            x2 = (d[:, 2, 0] * du**2 + 2 * d[:, 1, 1] * du * dv + d[:, 0, 2] * dv**2
                  + d[:, 1, 0] * cd[:, 2, 0, None] + d[:, 0, 1] * cd[:, 2, 1, None])
            return d[:, 0, 0], x1[..., None], x2[..., None, None]

        def points1(theta, c=c):
            q = c.ders(theta[:, 0], 0)[:, 0]
            return surf.points(q[:, 0], q[:, 1])

        tt = _host_newton(ders1, points1, multi, t[kk.ravel()][:, None], np.array([a]), np.array([b]),
                          iterations)
        pick = _best_of(multi, points1(tt), n_t, starts)
        ts[i] = tt[np.arange(n_t) * starts + pick, 0]
    return uv, valid, ts


# -- the JAX side ------------------------------------------------------------------


def _grid_1d(knots, degree, per_span: int, cap: int) -> np.ndarray:
    """Samples uniform in the knot-span index (``per_span`` per span, at most ``cap``)."""
    a, b = _spans(knots, degree)
    n = max(2, min(cap, per_span * a.size + 1))
    edges = np.append(a, b[-1])
    return np.interp(np.linspace(0.0, a.size, n), np.arange(edges.size), edges)


def _obstacle(obstacle) -> tuple[str, tuple]:
    if isinstance(obstacle, Cylinder):
        return "cylinder", (obstacle.point, obstacle.direction, obstacle.radius, obstacle.depth)
    pts = jnp.asarray(obstacle, dtype=jnp.float64)
    if pts.ndim == 1:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"obstacle must be a Cylinder or points of shape (n, 3) or (3,), got {pts.shape}")
    return "points", (pts,)


def _project(kind: str, arrays, x: Array) -> Array:
    """Nearest obstacle points to ``x (T, ..., 3)`` (differentiable in x and the obstacle)."""
    if kind == "cylinder":
        return Cylinder(*arrays).project(x)
    pts = arrays[0]
    return jnp.broadcast_to(pts.reshape((pts.shape[0],) + (1,) * (x.ndim - 2) + (3,)), x.shape)


def _face_distances(surface, pcurves, kind, arrays, trimmed: bool, samples: int, iterations: int,
                    starts: int):
    """Distances ``(T, 1 + C)``: to the surface (inf when the foot is outside the
    trimmed domain) and to the surface along each of the C p-curves."""
    n_t = arrays[0].shape[0] if kind == "points" else 1
    host_args = lax.stop_gradient((
        surface.control_points, surface.weights,
        tuple((pc.control_points, pc.weights) for pc in pcurves), arrays,
    ))
    shapes = (jax.ShapeDtypeStruct((n_t, 2), jnp.float64), jax.ShapeDtypeStruct((n_t,), jnp.bool_),
              jax.ShapeDtypeStruct((len(pcurves), n_t), jnp.float64))

    def callback(args):
        return _host_feet(surface, pcurves, trimmed, kind, samples, iterations, starts, args)

    uv, valid, ts = jax.pure_callback(callback, shapes, host_args, vmap_method="sequential")
    uv, ts = lax.stop_gradient(uv), lax.stop_gradient(ts)
    # the differentiable part: distances at the fixed feet (envelope theorem)
    params = [uv] + [pc.evaluate(t) for pc, t in zip(pcurves, ts)]
    flat = jnp.concatenate(params)
    foot = surface.evaluate(flat[:, 0], flat[:, 1]).reshape(len(params), n_t, 3).swapaxes(0, 1)
    dist = _safe_norm(foot - _project(kind, arrays, foot))  # (T, P)
    return dist.at[:, 0].set(jnp.where(valid, dist[:, 0], jnp.inf))


def _soft_min(d: Array, softness: float | None, axis=None) -> Array:
    dmin = jnp.min(d, axis=axis)
    if softness is None:
        return dmin
    z = -(d - lax.stop_gradient(jnp.expand_dims(dmin, axis) if axis is not None else dmin)) / softness
    return lax.stop_gradient(dmin) - softness * jax.nn.logsumexp(z, axis=axis)


def min_distance(
    geometry: NurbsSurface | Sequence[NurbsSurface] | BRep,
    obstacle: Float[ArrayLike, "n 3"] | Cylinder,
    *,
    faces: Sequence[int] | None = None,
    reduce: str = "min",
    softness: float | None = None,
    samples: int = 4,
    starts: int = 4,
    iterations: int = 50,
) -> Float[Array, "..."]:
    r"""Smallest distance between fixed points (or a `Cylinder`) and surfaces or B-Rep faces.

    Foot points are found without derivatives, on the host (NumPy, through
    ``jax.pure_callback``, so this works under ``jit``, ``vmap``, ``grad``
    and ``jacfwd``): for every target (each point, or the cylinder as a
    whole) and surface, the best few local minima of the distance sampled
    on a parameter grid (``samples`` per knot span and direction), and from
    each of them bounded Newton iterations on $\tfrac12 d(S(u, v))^2$
    (Gauss-Newton where the Hessian is not positive definite, steepest
    descent where neither decreases d, an active set on the parameter
    bounds, backtracking), with d the distance to the point or to the solid
    cylinder (a convex set: $\nabla \tfrac12 d^2 = x - P(x)$, P the
    nearest-point map).  The distance is then evaluated in JAX at the foot,
    with (u, v) fixed: by the envelope theorem the derivative of the minimum
    with respect to the geometry (control points, weights, the points, the
    cylinder) is the partial derivative at the fixed foot, which is exact,
    also for a foot on the parameter boundary.  Cost: 500 points to the
    4-face lofted wing took ~2 s of host time; one cylinder ~0.1 s.

    For a `BRep` the faces are trimmed: a foot outside a face's trimmed
    domain (even-odd test against its sampled p-curves) is discarded, and
    the distance to the face's boundary -- the surface along each p-curve,
    $S(c(t))$, by the same iteration in t -- is taken too, so a closest
    point on an edge is found exactly.  A bare `NurbsSurface` is its whole
    parameter rectangle.

    The result is the exact minimum over all targets and surfaces (its
    gradient is the closest pair's: continuous, but not smooth where the
    closest pair switches) unless ``softness`` asks for the smooth minimum.
    Foot points are the best of local minima found from the grid: a
    distance minimum narrower than the sampling resolves can be missed.

    Args:
        geometry: a surface, a sequence of surfaces, or a B-Rep.
        obstacle: points ``(n, 3)`` (or one point ``(3,)``), or a
            `Cylinder` (distance to the solid cylinder: 0, with a zero
            gradient, where the surface enters it).
        faces: B-Rep only: the faces to measure to (default: all).
        reduce: ``"min"``: a scalar over all targets and surfaces;
            ``"none"``: one distance per target, ``(n,)`` (``(1,)`` for a
            cylinder).
        softness: None for the exact minimum, or a length tau for the smooth
            minimum $-\tau \log \sum_i e^{-d_i/\tau}$ (a lower bound, within
            $\tau \log n$ of the exact one).
        samples: grid samples per knot span and direction (at most 256 per
            direction; 1024 along a p-curve) for the starts.
        starts: Newton runs per target and surface (or p-curve), from the
            best local minima of the sampled distance; the best result counts.
        iterations: at most this many Newton iterations (they stop when
            converged).

    Returns:
        The minimum distance (scalar) or per-target distances.
    """
    if reduce not in ("min", "none"):
        raise ValueError(f"reduce must be 'min' or 'none', got {reduce!r}")
    if softness is not None and not float(softness) > 0:
        raise ValueError(f"softness must be None or positive, got {softness!r}")
    if not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be a positive int, got {samples!r}")
    if not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ValueError(f"iterations must be a non-negative int, got {iterations!r}")
    if not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"starts must be a positive int, got {starts!r}")
    kind, arrays = _obstacle(obstacle)
    cands = []
    if isinstance(geometry, BRep):
        idx = range(len(geometry.faces)) if faces is None else tuple(faces)
        if not idx:
            raise ValueError("faces is empty")
        for i in idx:
            if not (isinstance(i, (int, np.integer)) and 0 <= i < len(geometry.faces)):
                raise ValueError(
                    f"faces: {i!r} is not a face index of the B-Rep ({len(geometry.faces)} faces)"
                )
            face = geometry.faces[int(i)]
            pcurves = tuple(co.pcurve for loop in face.loops for co in loop.coedges)
            cands.append(_face_distances(face.surface, pcurves, kind, arrays, bool(pcurves),
                                         int(samples), int(iterations), int(starts)))
    else:
        if faces is not None:
            raise ValueError("faces= is for a BRep geometry only")
        surfaces = (geometry,) if isinstance(geometry, NurbsSurface) else tuple(geometry)
        if not surfaces:
            raise ValueError("geometry is an empty sequence")
        for i, s in enumerate(surfaces):
            if not isinstance(s, NurbsSurface):
                raise ValueError(f"geometry[{i}] must be a NurbsSurface, got {type(s).__name__}")
            cands.append(_face_distances(s, (), kind, arrays, False, int(samples), int(iterations),
                                         int(starts)))
    d = jnp.concatenate(cands, axis=-1)  # (T, C)
    if reduce == "none":
        return _soft_min(d, softness, axis=-1)
    return _soft_min(d.reshape(-1), softness)
