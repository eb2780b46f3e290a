r"""`curvature`: an integral of squared curvature over faces of a B-Rep (as pyGeo's curvature constraint).

With the first fundamental form $E = S_u \cdot S_u$, $F = S_u \cdot S_v$,
$G = S_v \cdot S_v$, the second $e = \hat N \cdot S_{uu}$,
$f = \hat N \cdot S_{uv}$, $g = \hat N \cdot S_{vv}$ and
$\hat N = S_u \times S_v / |S_u \times S_v|$, the mean and Gaussian curvatures are

$$H = \frac{eG - 2fF + gE}{2(EG - F^2)}, \qquad K = \frac{eg - f^2}{EG - F^2},$$

and the constraint is

$$C = \sum_f \iint_{D_f} \kappa^2\, |S_u \times S_v|\,du\,dv, \qquad
\kappa^2 = H^2 \ (\text{"mean"}),\ K^2 \ (\text{"gaussian"}),\
\kappa_1^2 + \kappa_2^2 = 4H^2 - 2K \ (\text{"combined"}),$$

over each face's (untrimmed) surface domain: Gauss-Legendre on every knot
span.  The parameters are fixed, so the basis functions at the nodes are
computed once on the host and the constraint is a small gather-and-sum in
the control points (cheap to compile, exact derivatives).  Relative to its
reference value it penalises wiggles that a morph adds to a smooth skin.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..brep import BRep
from ._constraints import _gauss, _spans
from ._constraints_rows import _from_rows, _rows_np

__all__ = ["Curvature", "curvature"]

_KINDS = ("mean", "gaussian", "combined")


def _nodes(knots, degree: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = _spans(knots, degree)
    x, w = _gauss(n)
    half = 0.5 * (b - a)[:, None]
    return (a[:, None] + half * (x + 1.0)).ravel(), (half * w).ravel()


def _curvature_terms(d: Array) -> tuple[Array, Array, Array]:
    """``(H, K, |S_u x S_v|)`` from surface derivatives ``d`` (..., >=3, >=3, 3)."""
    su, sv = d[..., 1, 0, :], d[..., 0, 1, :]
    suu, suv, svv = d[..., 2, 0, :], d[..., 1, 1, :], d[..., 0, 2, :]
    n = jnp.cross(su, sv)
    area = jnp.linalg.norm(n, axis=-1)
    n_hat = n / area[..., None]
    e_, f_, g_ = (jnp.sum(n_hat * x, axis=-1) for x in (suu, suv, svv))
    e1, f1, g1 = (jnp.sum(x * y, axis=-1) for x, y in ((su, su), (su, sv), (sv, sv)))
    det = e1 * g1 - f1 * f1
    return (e_ * g1 - 2.0 * f_ * f1 + g_ * e1) / (2.0 * det), (e_ * g_ - f_ * f_) / det, area


class Curvature:
    """The `curvature` constraint: call it on a morphed model (same topology as the reference).

    Attributes:
        faces: the integrated faces.
        kind: ``"mean"``, ``"gaussian"`` or ``"combined"``.
        reference_value: the integral on the reference model.
        nodes: per face ``(u, v, weight)`` of the quadrature (flattened tensor grids).
    """

    def __init__(self, reference: BRep, faces: Sequence[int], *, kind: str = "mean", relative: bool = False,
                 points: int | None = None):
        if not isinstance(reference, BRep):
            raise ValueError(f"reference must be a BRep, got {type(reference).__name__}")
        if kind not in _KINDS:
            raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")
        if points is not None and (not isinstance(points, (int, np.integer)) or points < 1):
            raise ValueError(f"points must be a positive int, got {points!r}")
        try:
            faces = (int(faces),) if np.ndim(faces) == 0 else tuple(int(f) for f in faces)
        except TypeError:
            raise ValueError(f"faces must be a face number or a sequence of them, got {faces!r}") from None
        if not faces:
            raise ValueError("faces is empty")
        for f in faces:
            if not 0 <= f < len(reference.faces):
                raise ValueError(f"faces: face {f} out of range (the model has {len(reference.faces)})")
            if reference.faces[f].is_trimmed:
                raise ValueError(f"faces: face {f} is trimmed; curvature integrates over untrimmed "
                                 "faces only")
        self.faces, self.kind, self.relative = faces, kind, bool(relative)
        self.nodes, self._rows = [], []
        for f in faces:
            s = reference.faces[f].surface
            n = points or 2 * max(s.degree_u, s.degree_v) + 4
            u, wu = _nodes(s.knots_u, s.degree_u, n)
            v, wv = _nodes(s.knots_v, s.degree_v, n)
            uu, vv = np.meshgrid(u, v, indexing="ij")
            w = np.outer(wu, wv).ravel()
            self.nodes.append((uu.ravel(), vv.ravel(), w))
            self._rows.append(tuple(jnp.asarray(r) for r in _rows_np(s, uu.ravel(), vv.ravel(), 2)))
        self.reference_value = float(jax.jit(self._integral)(reference))

    def density(self, brep: BRep) -> list[tuple[Array, Array]]:
        """Per face ``(squared curvature, |S_u x S_v|)`` at the quadrature nodes."""
        out = []
        for f, rows in zip(self.faces, self._rows):
            h, k, area = _curvature_terms(_from_rows(brep.faces[f].surface, rows, 2))
            sq = h * h if self.kind == "mean" else k * k if self.kind == "gaussian" else 4.0 * h * h - 2.0 * k
            out.append((sq, area))
        return out

    def _integral(self, brep: BRep) -> Array:
        total = jnp.zeros(())
        for (_, _, w), (sq, area) in zip(self.nodes, self.density(brep)):
            total = total + jnp.sum(sq * area * jnp.asarray(w))
        return total

    def __call__(self, brep: BRep) -> Float[Array, ""]:
        if not isinstance(brep, BRep):
            raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
        c = self._integral(brep)
        return c / self.reference_value if self.relative else c


def curvature(reference: BRep, faces: Sequence[int] | int, *, kind: str = "mean", relative: bool = False,
              points: int | None = None) -> Curvature:
    r"""An integral of squared curvature over faces, built on the reference model.

    Args:
        reference: the reference model.
        faces: the face number(s) to integrate over (untrimmed faces, e.g. a
            wing's skin).
        kind: ``"mean"`` ($H^2$), ``"gaussian"`` ($K^2$) or ``"combined"``
            ($\kappa_1^2 + \kappa_2^2$).
        relative: return the integral over its reference value.
        points: Gauss points per knot span in each direction (default
            ``2 max(p, q) + 4``).

    Returns:
        A `Curvature`: ``constraint(morphed)`` is a scalar, a pure JAX
        function of the morphed model's control points and weights.
    """
    return Curvature(reference, faces, kind=kind, relative=relative, points=points)
