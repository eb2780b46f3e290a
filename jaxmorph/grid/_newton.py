r"""Batched point inversion on one NURBS surface: Newton / Gauss-Newton with an active set.

For targets $x_k$ and starts $(u_k, v_k)$ this minimises
$f = \tfrac12 |S(u, v) - x|^2$ over the parametric rectangle
$[u_0, u_1] \times [v_0, v_1]$, all targets at once (plain array code on
``(M,)`` arrays: the NURBS kernels are already vectorised, which is what
``vmap`` of a per-point solver would produce, without its lock-step
``while`` semantics per lane).

Each iteration takes the Gauss-Newton step (normal matrix $J^T J$, with a
negligible Levenberg term that only matters where $J$ is singular, at poles);
for nodes on the surface (zero residual) it converges quadratically, like
Newton, and it needs first derivatives only (less than half the compile
time).  Far from a strongly curved face Gauss-Newton converges slowly; the
few such points that matter are finished by Newton's method (exact Hessian
where positive definite: ``newton=True``).  A step that does not decrease
the distance is halved (backtracking).  A point is done when the next step
would move its foot by less than 1e-14 of its coordinates' size, or when
the residual is normal to the surface within ``angle``; a last step below
1e-8 of the size (after which the error is of order 1e-16) is taken without
evaluating the surface again, the residual coming from the linear model.

Bounds are handled by an *active set*: a parameter that sits on a bound
with the gradient pushing it outwards is frozen and the step is solved for
the other one alone, so a foot on the domain boundary is the exact
constrained minimiser (plain clipping of a coupled 2-D step would leave it
off the true foot).  Steps are capped at a quarter of the domain.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..nurbs import NurbsSurface

__all__ = ["invert_points"]

_CHUNK = 1 << 14
_BLOCK = 4  # iterations between refills


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _step(su, sv, r, u, v, domain, second=None):
    """Step with the active set: (du, dv), its 3-D length, and -g . step.

    Gauss-Newton (normal matrix $J^T J$); with ``second = (suu, suv, svv)``
    Newton (the exact Hessian, where it is positive definite).
    """
    (u0, u1), (v0, v1) = domain
    gu, gv = _dot(su, r), _dot(sv, r)
    juu, juv, jvv = _dot(su, su), _dot(su, sv), _dot(sv, sv)
    # Levenberg term, negligible unless J^T J is singular (poles, degenerate edges)
    lam = 1e-12 * (juu + jvv) + 1e-300
    huu, huv, hvv = juu + lam, juv, jvv + lam
    # one free parameter: its own second derivative (Newton) when positive
    huu1, hvv1 = huu, hvv
    if second is not None:
        suu, suv, svv = second
        nuu, nuv, nvv = juu + _dot(r, suu), juv + _dot(r, suv), jvv + _dot(r, svv)
        pd = (nuu > 0) & (nvv > 0) & (nuu * nvv - nuv * nuv > 0)
        huu1, hvv1 = jnp.where(nuu > 0, nuu, huu), jnp.where(nvv > 0, nvv, hvv)
        huu, huv, hvv = jnp.where(pd, nuu, huu), jnp.where(pd, nuv, huv), jnp.where(pd, nvv, hvv)
    fix_u = ((u <= u0) & (gu > 0)) | ((u >= u1) & (gu < 0))
    fix_v = ((v <= v0) & (gv > 0)) | ((v >= v1) & (gv < 0))
    det = huu * hvv - huv * huv
    safe_det = jnp.where(det > 0, det, 1.0)
    du2 = jnp.where(det > 0, -(hvv * gu - huv * gv) / safe_det, 0.0)
    dv2 = jnp.where(det > 0, -(huu * gv - huv * gu) / safe_det, 0.0)
    du1 = -gu / huu1
    dv1 = -gv / hvv1
    du = jnp.where(fix_u, 0.0, jnp.where(fix_v, du1, du2))
    dv = jnp.where(fix_v, 0.0, jnp.where(fix_u, dv1, dv2))
    du = jnp.clip(du, -0.25 * (u1 - u0), 0.25 * (u1 - u0))
    dv = jnp.clip(dv, -0.25 * (v1 - v0), 0.25 * (v1 - v0))
    move = su * du[:, None] + sv * dv[:, None]
    # -g . step: for Gauss-Newton the squared tangential part of the residual
    tangential = jnp.abs(gu * du + gv * dv)
    return du, dv, jnp.sqrt(_dot(move, move)), tangential


@eqx.filter_jit
def _iterate(surface: NurbsSurface, x, state, iterations: int, angle, newton: bool):
    """Up to ``iterations`` iterations on a batch of lanes; ``state`` in, ``state`` out."""
    domain = surface.domain
    (u0, u1), (v0, v1) = domain
    size = 1.0 + jnp.sqrt(_dot(x, x))
    eps = 1e-14 * size
    noise = 4e-16 * size  # rounding of |S - x|^2 is about noise * |S - x|

    def body(state):
        it, u, v, d2, du, dv, alpha, done, exact = state
        # trial point: the accepted point plus a fraction of its step
        ut = jnp.clip(u + alpha * du, u0, u1)
        vt = jnp.clip(v + alpha * dv, v0, v1)
        d = surface.derivatives(ut, vt, 2 if newton else 1)
        s, su, sv = d[:, 0, 0], d[:, 1, 0], d[:, 0, 1]
        second = (d[:, 2, 0], d[:, 1, 1], d[:, 0, 2]) if newton else None
        r = s - x
        d2t = _dot(r, r)
        accept = (d2t <= d2 + noise * jnp.sqrt(jnp.where(jnp.isfinite(d2), d2, 0.0))) & ~done
        ndu, ndv, move, tangential = _step(su, sv, r, ut, vt, domain, second)
        stalled = accept & jnp.isfinite(d2) & (d2 - d2t <= 1e-15 * d2)
        u = jnp.where(accept, ut, u)
        v = jnp.where(accept, vt, v)
        du = jnp.where(accept, ndu, du)
        dv = jnp.where(accept, ndv, dv)
        alpha = jnp.where(accept, 1.0, jnp.where(done, alpha, 0.5 * alpha))
        close = accept & ((move <= eps) | (tangential <= angle * angle * d2t))
        # a last step this small (quadratic convergence: its own error is ~1e-16 of the size) is
        # taken without evaluating the surface again; the residual from the linear model
        last = accept & ~close & (move <= 1e-8 * size)
        if newton:
            last = jnp.zeros_like(last)
        ul = jnp.clip(ut + ndu, u0, u1)
        vl = jnp.clip(vt + ndv, v0, v1)
        rl = r + su * (ul - ut)[:, None] + sv * (vl - vt)[:, None]
        u = jnp.where(last, ul, u)
        v = jnp.where(last, vl, v)
        close = close | last
        exact = exact | close
        done = done | close | stalled | (alpha < 1e-3)
        d2 = jnp.where(last, _dot(rl, rl), jnp.where(accept, d2t, d2))
        return it + 1, u, v, d2, du, dv, alpha, done, exact

    def cond(state):
        return (state[0] < iterations) & ~jnp.all(state[-2])

    out = lax.while_loop(cond, body, (0,) + tuple(state))
    return out[1:]


def invert_points(surface: NurbsSurface, x: np.ndarray, u: np.ndarray, v: np.ndarray,
                  max_iterations: int = 30, angle: float = 1e-8, newton: bool = False, progress=None):
    """Feet ``(u, v)`` and distances of points ``x`` ``(M, 3)`` on a surface, from starts ``(u, v)``.

    A point is converged when the next step would move its foot by less than
    1e-14 of its coordinates, or when the residual is normal to the surface
    within ``angle`` (radians; the foot of a point at distance d is then
    within about ``angle * d`` of the exact one).

    The points stream through a fixed batch of 2**14 lanes: a few
    iterations at a time, after which converged lanes are retired and
    refilled, so a few slow points do not hold the whole batch.  Each
    surface compiles once, and batches that large use the fast power-form
    NURBS kernel.  ``newton=True`` uses second derivatives (exact Hessian
    where positive definite): quadratic convergence also far from the
    surface, at about twice the compile time.  Returns numpy arrays
    ``(u, v, distance, converged)``, converged meaning one of the two
    criteria above was met (not a stall or the iteration limit).
    """
    x = np.asarray(x, dtype=np.float64)
    m = x.shape[0]
    out_u, out_v, out_d = np.empty(m), np.empty(m), np.empty(m)
    out_ok = np.zeros(m, bool)
    if m == 0:
        return out_u, out_v, out_d, out_ok
    c = _CHUNK
    lane = np.full(c, -1)  # which point each lane holds (-1: none)
    used = np.zeros(c, int)  # iterations spent on it
    xs = np.repeat(x[:1], c, axis=0)
    st = [np.full(c, u[0]), np.full(c, v[0]), np.full(c, np.inf), np.zeros(c), np.zeros(c),
          np.ones(c), np.ones(c, bool), np.zeros(c, bool)]
    angle = jnp.asarray(angle, dtype=jnp.float64)
    nxt = 0
    while True:
        free = np.flatnonzero(lane < 0)
        k = min(free.size, m - nxt)
        if k:
            f = free[:k]
            lane[f] = np.arange(nxt, nxt + k)
            used[f] = 0
            xs[f] = x[nxt:nxt + k]
            st[0][f], st[1][f] = u[nxt:nxt + k], v[nxt:nxt + k]
            st[2][f], st[3][f], st[4][f], st[5][f], st[6][f], st[7][f] = np.inf, 0.0, 0.0, 1.0, False, False
            nxt += k
        if not np.any(lane >= 0):
            break
        st[6][lane < 0] = True
        res = _iterate(surface, jnp.asarray(xs), tuple(jnp.asarray(a) for a in st), _BLOCK, angle,
                       bool(newton))
        st = [np.array(a) for a in jax.device_get(res)]
        used[lane >= 0] += _BLOCK
        retire = (lane >= 0) & (st[6] | (used >= max_iterations))
        r = np.flatnonzero(retire)
        out_u[lane[r]], out_v[lane[r]] = st[0][r], st[1][r]
        out_d[lane[r]], out_ok[lane[r]] = np.sqrt(st[2][r]), st[7][r]
        lane[r] = -1
        if progress is not None and r.size:
            progress(int(r.size))
    return out_u, out_v, out_d, out_ok
