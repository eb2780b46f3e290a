r"""Wing-grade constraints on a B-Rep: 3-D thickness along "toothpick" lines.

`thickness_3d` is pyGeo's ``addThicknessConstraints2D`` for a jaxmorph
`BRep`: a lattice of points on a reference plane (leading edge to trailing
edge by root to tip), each the foot of a line along a direction; the line
pierces the upper and the lower skin, and the constraint is the distance
between the two piercing points, measured along the direction.

For a line $x = p + t\,d$ ($|d| = 1$) and a face $S(u, v)$, the piercing
point solves the two equations

$$f(u, v) = E^T \bigl(S(u, v) - p\bigr) = 0,$$

with $E = [e_1, e_2]$ an orthonormal basis of the plane normal to d; its
position along the line is $t = d \cdot (S - p)$.  The upper and the lower
piercing points are the largest and the smallest t over the chosen faces
(found once, on the reference model, from the local minima of the distance
to the line on a sample grid of each face, then Newton); the thickness is
$t_{up} - t_{low}$.

On a morphed model each piercing point is found again by Newton from its
reference parameters, in NumPy on the host (``jax.pure_callback``), and then
differentiated exactly by one final Newton step from a ``stop_gradient``
start (implicit function theorem):
$(u, v) = (u_0, v_0) - J^{-1} f(u_0, v_0)$, $J = E^T [S_u, S_v]$; at a
converged start its derivative is $-J^{-1}\,\partial f/\partial P$.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from ..brep import BRep
from ._constraints import _HostCurve, _HostSurface, _inside_np, _segments_np, _spans

__all__ = ["Toothpicks", "thickness_3d"]


def _frame(direction: np.ndarray) -> np.ndarray:
    """``(3, 2)``: an orthonormal basis of the plane normal to ``direction`` (unit)."""
    helper = np.eye(3)[int(np.argmin(np.abs(direction)))]
    e1 = np.cross(direction, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(direction, e1)], axis=1)


def _newton_np(surface: _HostSurface, uv: np.ndarray, p: np.ndarray, frame: np.ndarray,
               iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Newton on ``E^T (S(u, v) - p) = 0`` for N lines at once; returns ``(uv, |f|)``."""
    (u0, u1), (v0, v1) = surface.domain
    uv = uv.copy()
    for _ in range(iterations):
        d = surface.ders(uv[:, 0], uv[:, 1], 1)
        f = np.einsum("nc,ck->nk", d[:, 0, 0] - p, frame)
        jac = np.stack([d[:, 1, 0] @ frame, d[:, 0, 1] @ frame], axis=-1)  # [n, k, j] = e_k . S_j
        det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        step = np.stack([jac[:, 1, 1] * f[:, 0] - jac[:, 0, 1] * f[:, 1],
                         jac[:, 0, 0] * f[:, 1] - jac[:, 1, 0] * f[:, 0]], axis=1) / det[:, None]
        uv = uv - step
        uv[:, 0] = np.clip(uv[:, 0], u0, u1)
        uv[:, 1] = np.clip(uv[:, 1], v0, v1)
        if np.abs(step).max(initial=0.0) < 1e-15 * max(u1 - u0, v1 - v0):
            break
    d = surface.ders(uv[:, 0], uv[:, 1], 0)
    return uv, np.linalg.norm(np.einsum("nc,ck->nk", d[:, 0, 0] - p, frame), axis=1)


def _samples(knots, degree: int, per_span: int) -> np.ndarray:
    a, b = _spans(knots, degree)
    return np.append((a[:, None] + (b - a)[:, None] * np.linspace(0, 1, per_span + 1)[:-1]).ravel(), b[-1])


def _local_minima(dist: np.ndarray) -> np.ndarray:
    """Flat indices of the samples no farther than their 8 neighbours (``dist`` (nu, nv, L))."""
    padded = np.pad(dist, ((1, 1), (1, 1), (0, 0)), constant_values=np.inf)
    nu, nv = dist.shape[:2]
    ok = np.ones(dist.shape, dtype=bool)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            if du or dv:
                ok &= dist <= padded[1 + du:1 + du + nu, 1 + dv:1 + dv + nv]
    return ok


class Toothpicks:
    """Thickness along toothpick lines of a B-Rep (see `thickness_3d`); call it on a morphed model.

    Attributes:
        points: ``(..., 3)`` the lines' foot points on the reference plane.
        direction: the unit direction of the lines.
        upper, lower: per line ``(face, u, v)`` of its piercing points on the reference.
        reference_thickness: ``(...)`` the thicknesses on the reference model.
    """

    def __init__(self, reference: BRep, points: ArrayLike, direction: ArrayLike, *,
                 faces: Sequence[int] | None = None, relative: bool = False, samples: int = 8,
                 iterations: int = 30):
        if not isinstance(reference, BRep):
            raise ValueError(f"reference must be a BRep, got {type(reference).__name__}")
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim < 1 or pts.shape[-1] != 3 or pts.size == 0:
            raise ValueError(f"points must have shape (..., 3), got {pts.shape}")
        d = np.asarray(direction, dtype=np.float64)
        if d.shape != (3,) or not np.linalg.norm(d) > 0:
            raise ValueError(f"direction must be a non-zero 3-vector, got {direction!r}")
        d = d / np.linalg.norm(d)
        faces = tuple(range(len(reference.faces))) if faces is None else tuple(int(f) for f in faces)
        for f in faces:
            if not 0 <= f < len(reference.faces):
                raise ValueError(f"faces: face {f} out of range (the model has {len(reference.faces)})")
        self.shape = pts.shape[:-1]
        self.points = pts
        self.direction = d
        self.relative = bool(relative)
        self.iterations = int(iterations)
        self._frame = _frame(d)
        flat = pts.reshape(-1, 3)
        n = flat.shape[0]
        scale = float(np.linalg.norm(np.ptp(np.concatenate(
            [np.asarray(reference.faces[f].surface.control_points).reshape(-1, 3) for f in faces]), axis=0)))
        found: list[list[tuple[float, int, float, float]]] = [[] for _ in range(n)]
        for f in faces:
            face = reference.faces[f]
            s = face.surface
            host = _HostSurface(s, s.control_points, s.weights)
            us, vs = _samples(s.knots_u, s.degree_u, samples), _samples(s.knots_v, s.degree_v, samples)
            uu, vv = np.meshgrid(us, vs, indexing="ij")
            x = host.points(uu.ravel(), vv.ravel()).reshape(us.size, vs.size, 3)
            rel = x[:, :, None, :] - flat[None, None]  # (nu, nv, L, 3)
            dist = np.linalg.norm(np.einsum("abnc,ck->abnk", rel, self._frame), axis=-1)
            minima = _local_minima(dist)
            ia, ib, line = np.nonzero(minima)
            if line.size == 0:
                continue
            uv, res = _newton_np(host, np.stack([us[ia], vs[ib]], axis=1), flat[line], self._frame, 50)
            keep = res <= 1e-10 * scale
            if face.is_trimmed and np.any(keep):
                curves = [_HostCurve(c.pcurve, c.pcurve.control_points, c.pcurve.weights)
                          for loop in face.loops for c in loop.coedges]
                keep &= _inside_np(_segments_np(curves), uv)
            t = np.einsum("nc,c->n", host.points(uv[:, 0], uv[:, 1]) - flat[line], d)
            for k in np.flatnonzero(keep):
                hits = found[line[k]]
                if all(abs(t[k] - h[0]) > 1e-9 * scale for h in hits):
                    hits.append((float(t[k]), f, float(uv[k, 0]), float(uv[k, 1])))
        upper, lower = [], []
        for i, hits in enumerate(found):
            if len(hits) < 2:
                where = tuple(int(k) for k in np.unravel_index(i, self.shape))
                raise ValueError(f"points: line {where} (through {flat[i].tolist()}) pierces the faces "
                                 f"{len(hits)} time(s), not twice")
            hits.sort()
            upper.append(hits[-1][1:])
            lower.append(hits[0][1:])
        self.upper = upper
        self.lower = lower
        # per face: which (line, side) points lie on it, and their reference parameters
        self._groups: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        entries: dict[int, list[tuple[int, float, float]]] = {}
        for side, items in ((0, upper), (1, lower)):
            for i, (f, u, v) in enumerate(items):
                entries.setdefault(f, []).append((side * n + i, u, v))
        for f, items in entries.items():
            slot = np.array([e[0] for e in items])
            uv = np.array([[e[1], e[2]] for e in items])
            self._groups[f] = (slot, uv, flat[slot % n])
        self._n = n
        self.reference_thickness = np.asarray(self._thickness(reference, relative=False))

    def _pierce(self, brep: BRep) -> Array:
        """``(2 n, 3)`` piercing points (upper lines, then lower) on ``brep``."""
        out = jnp.zeros((2 * self._n, 3))
        frame = jnp.asarray(self._frame)
        for f, (slot, uv0, feet) in self._groups.items():
            s = brep.faces[f].surface
            args = lax.stop_gradient((s.control_points, s.weights))

            def callback(arrays, s=s, uv0=uv0, feet=feet):
                host = _HostSurface(s, arrays[0], arrays[1])
                return _newton_np(host, uv0, feet, self._frame, self.iterations)[0]

            uv = jax.pure_callback(callback, jax.ShapeDtypeStruct(uv0.shape, jnp.float64), args,
                                   vmap_method="sequential")
            uv = lax.stop_gradient(uv)
            d = s.derivatives(uv[:, 0], uv[:, 1], 1)
            f_val = (d[:, 0, 0] - jnp.asarray(feet)) @ frame
            jac = jnp.stack([d[:, 1, 0] @ frame, d[:, 0, 1] @ frame], axis=-1)
            uv = uv - jnp.linalg.solve(jac, f_val[..., None])[..., 0]  # one Newton step: the IFT derivative
            out = out.at[jnp.asarray(slot)].set(s.evaluate(uv[:, 0], uv[:, 1]))
        return out

    def _thickness(self, brep: BRep, relative: bool) -> Array:
        x = self._pierce(brep)
        t = (x[:self._n] - x[self._n:]) @ jnp.asarray(self.direction)
        t = t.reshape(self.shape)
        return t / jnp.asarray(self.reference_thickness) if relative else t

    def __call__(self, brep: BRep) -> Float[Array, "..."]:
        """The thicknesses on ``brep`` (same topology as the reference), relative if so built."""
        if not isinstance(brep, BRep):
            raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
        return self._thickness(brep, self.relative)

    def piercing_points(self, brep: BRep) -> tuple[Array, Array]:
        """``(upper, lower)`` piercing points, each ``points.shape``."""
        x = self._pierce(brep)
        return x[:self._n].reshape(self.points.shape), x[self._n:].reshape(self.points.shape)


def thickness_3d(reference: BRep, points: ArrayLike, direction: ArrayLike = (0.0, 0.0, 1.0), *,
                 faces: Sequence[int] | None = None, relative: bool = False, samples: int = 8,
                 iterations: int = 30) -> Toothpicks:
    r"""Thickness along "toothpick" lines through a B-Rep: the constraint, built on the reference.

    Args:
        reference: the reference model (e.g. ``Parameterization.reference``).
        points: ``(..., 3)`` foot points of the lines, e.g. an (n_span,
            n_chord, 3) lattice on the wing's reference plane from the
            leading to the trailing edge.
        direction: the lines' direction (normalised; the thickness is
            positive along it: upper minus lower).
        faces: the faces that the lines pierce (default: all).
        relative: return each thickness over its reference value.
        samples: sample points per knot span for the search on the reference.
        iterations: Newton iterations on a morphed model (from the reference
            parameters).

    Returns:
        A `Toothpicks`: ``constraint(morphed_brep)`` is the array of
        thicknesses, shape ``points.shape[:-1]``; a pure JAX function of the
        morphed model (``jit``, ``jacfwd``, ``vjp``), usable as a
        `Parameterization` output and as a `GeometryComponent` constraint.

    Raises:
        ValueError: a line that does not pierce the faces twice on the reference.
    """
    return Toothpicks(reference, points, direction, faces=faces, relative=relative, samples=samples,
                      iterations=iterations)
