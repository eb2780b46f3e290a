"""Design variables: each scalar b_k moves one or more handles along a direction."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..morph import MorphStep, MultiStepMorph

__all__ = ["Cylindrical", "DesignSpace", "Dof"]

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class Cylindrical:
    """A direction in cylindrical coordinates about an axis.

    Args:
        component: ``"radial"`` (away from the axis), ``"axial"`` (along
            ``axis_direction``) or ``"azimuthal"`` (a rotation about the axis).
        axis_point: a point on the axis.
        axis_direction: the axis direction (normalised here).
        measure: for ``"azimuthal"``: ``"angle"`` (b is an angle in radians)
            or ``"arc"`` (b is an arc length at the handle's radius).

    Radial and azimuthal directions are taken at each handle's reference
    position.  An azimuthal DoF rotates the handle exactly (its displacement
    is not linear in b).
    """

    component: str
    axis_point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    measure: str = "angle"

    def __post_init__(self):
        if self.component not in ("radial", "axial", "azimuthal"):
            raise ValueError(
                f"Cylindrical component must be 'radial', 'axial' or 'azimuthal', "
                f"got {self.component!r}"
            )
        if self.measure not in ("angle", "arc"):
            raise ValueError(f"Cylindrical measure must be 'angle' or 'arc', got {self.measure!r}")
        d = np.asarray(self.axis_direction, dtype=float)
        if d.shape != (3,) or not np.linalg.norm(d) > 0:
            raise ValueError(f"axis_direction must be a non-zero 3-vector, got {self.axis_direction!r}")
        p = np.asarray(self.axis_point, dtype=float)
        if p.shape != (3,):
            raise ValueError(f"axis_point must be a 3-vector, got {self.axis_point!r}")
        object.__setattr__(self, "axis_direction", tuple(float(x) for x in d / np.linalg.norm(d)))
        object.__setattr__(self, "axis_point", tuple(float(x) for x in p))


@dataclass(frozen=True)
class Dof:
    """One design variable.

    Args:
        step: index of the morph step whose handles it moves.
        handles: a handle index or a list of indices into that step's handles
            (several handles = a linked DoF: they all get the displacement).
        direction: ``"x"``, ``"y"``, ``"z"``, a vector (normalised), a
            `Cylindrical` direction, or a list with one of those per handle
            (e.g. mirrored directions for a symmetric DoF).
        scale: displacement per unit of b (b is usually O(1) for the optimizer).
        lower, upper: bounds on b (None: unbounded).
    """

    step: int
    handles: int | Sequence[int]
    direction: object = "z"
    scale: float = 1.0
    lower: float | None = None
    upper: float | None = None


def _direction_vector(direction, dim: int, what: str) -> np.ndarray | Cylindrical:
    if isinstance(direction, Cylindrical):
        if dim != 3:
            raise ValueError(f"{what}: cylindrical directions need 3-D handles")
        return direction
    if isinstance(direction, str):
        if direction not in _AXES or _AXES[direction] >= dim:
            allowed = [k for k, v in _AXES.items() if v < dim]
            raise ValueError(f"{what}: direction must be one of {allowed} or a vector, got {direction!r}")
        e = np.zeros(dim)
        e[_AXES[direction]] = 1.0
        return e
    v = np.asarray(direction, dtype=float)
    if v.shape != (dim,) or not np.linalg.norm(v) > 0:
        raise ValueError(f"{what}: direction vector must be a non-zero {dim}-vector, got {direction!r}")
    return v / np.linalg.norm(v)


class DesignSpace:
    """Maps a design vector b to per-step handle displacements.

    ``DesignSpace(steps, dofs)``; ``steps`` is a sequence of `MorphStep` or a
    `MultiStepMorph`.  ``displacements(b)`` is a pure JAX function (jit,
    jacfwd, vjp work through it); b = 0 gives exactly zero displacements.
    Contributions of several DoFs to the same handle are added.
    """

    def __init__(self, steps, dofs: Sequence[Dof]):
        morph = steps if isinstance(steps, MultiStepMorph) else MultiStepMorph(steps)
        self.morph = morph
        self.steps: tuple[MorphStep, ...] = morph.steps
        self.dofs = tuple(dofs)
        if not self.dofs:
            raise ValueError("dofs: a DesignSpace needs at least one Dof")
        dim = morph.dimension
        n_total = sum(s.n_handles for s in self.steps)
        self._offsets = np.cumsum([0] + [s.n_handles for s in self.steps])
        linear = np.zeros((n_total * dim, len(self.dofs)))
        rotations = []  # (dof index, flat handle index, Cylindrical, measure scale)
        for k, dof in enumerate(self.dofs):
            what = f"dofs[{k}]"
            if not isinstance(dof, Dof):
                raise ValueError(f"{what} must be a Dof, got {type(dof).__name__}")
            if not 0 <= dof.step < len(self.steps):
                raise ValueError(f"{what}: step {dof.step} out of range ({len(self.steps)} steps)")
            raw = dof.handles
            if isinstance(raw, np.ndarray) and raw.ndim == 0:
                raw = raw.item()
            handles = [raw] if np.isscalar(raw) else list(raw)
            if not handles:
                raise ValueError(f"{what}: handles is empty")
            for h in handles:
                if isinstance(h, (bool, np.bool_)) or not isinstance(h, (int, np.integer)):
                    raise ValueError(f"{what}: handle indices must be ints, got {h!r}")
            handles = [int(h) for h in handles]
            if len(set(handles)) != len(handles):
                raise ValueError(f"{what}: handle listed twice in {handles}")
            if not np.isfinite(dof.scale):
                raise ValueError(f"{what}: scale must be finite, got {dof.scale!r}")
            n_h = self.steps[dof.step].n_handles
            for h in handles:
                if not 0 <= h < n_h:
                    raise ValueError(
                        f"{what}: handle {h} out of range (step {dof.step} has {n_h} handles)"
                    )
            directions = dof.direction
            per_handle = (
                isinstance(directions, (list, tuple))
                and not all(isinstance(x, (int, float, np.number)) for x in directions)
            )
            if per_handle and len(directions) != len(handles):
                raise ValueError(
                    f"{what}: {len(directions)} directions given for {len(handles)} handles"
                )
            if not per_handle:
                directions = [directions] * len(handles)
            if dof.lower is not None and dof.upper is not None and not dof.lower <= dof.upper:
                raise ValueError(f"{what}: lower {dof.lower} > upper {dof.upper}")
            for h, direction in zip(handles, directions):
                d = _direction_vector(direction, dim, what)
                flat = int(self._offsets[dof.step] + int(h))
                position = np.asarray(self.steps[dof.step].handles[int(h)])
                if isinstance(d, Cylindrical):
                    axis = np.asarray(d.axis_direction)
                    rel = position - np.asarray(d.axis_point)
                    radial = rel - axis * (rel @ axis)
                    r = float(np.linalg.norm(radial))
                    if d.component == "axial":
                        linear[flat * dim:(flat + 1) * dim, k] += dof.scale * axis
                    elif r == 0.0:
                        raise ValueError(
                            f"{what}: handle {h} lies on the axis; {d.component} direction undefined"
                        )
                    elif d.component == "radial":
                        linear[flat * dim:(flat + 1) * dim, k] += dof.scale * radial / r
                    else:
                        per_unit = dof.scale if d.measure == "angle" else dof.scale / r
                        rotations.append((k, flat, d, per_unit))
                else:
                    linear[flat * dim:(flat + 1) * dim, k] += dof.scale * d
        self._linear = jnp.asarray(linear)
        self._rotations = tuple(rotations)
        self._all_handles = jnp.concatenate([s.handles for s in self.steps], axis=0)

    @property
    def size(self) -> int:
        """Number of design variables."""
        return len(self.dofs)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) arrays of b; -inf / +inf where unbounded."""
        lower = np.array([-np.inf if d.lower is None else d.lower for d in self.dofs])
        upper = np.array([np.inf if d.upper is None else d.upper for d in self.dofs])
        return lower, upper

    def zeros(self) -> Array:
        return jnp.zeros(self.size)

    def check_finite(self, b, name: str = "b") -> None:
        """ValueError naming the first design variable of a concrete ``b`` that is NaN or infinite."""
        if isinstance(b, jax.core.Tracer):
            return
        values = np.asarray(b, dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            k = int(bad[0])
            d = self.dofs[k]
            raise ValueError(
                f"{name}[{k}] is {values[k]} (DoF {k}: step {d.step}, handles {d.handles}, direction "
                f"{d.direction!r}){f'; {bad.size} entries are not finite' if bad.size > 1 else ''}: every "
                "design variable must be a finite number")

    def displacements(self, b: ArrayLike) -> list[Float[Array, "n q"]]:
        """Per-step (n_s, Q) handle displacements for the design vector b."""
        self.check_finite(b)
        b = jnp.asarray(b, dtype=jnp.float64)
        if b.shape != (self.size,):
            raise ValueError(f"b must have shape ({self.size},), got {b.shape}")
        dim = self.morph.dimension
        flat = (self._linear @ b).reshape(-1, dim)
        for k, index, cyl, per_unit in self._rotations:
            theta = b[k] * per_unit
            axis = jnp.asarray(cyl.axis_direction)
            rel = self._all_handles[index] - jnp.asarray(cyl.axis_point)
            # Rodrigues' rotation of the handle about the axis
            rotated = (rel * jnp.cos(theta) + jnp.cross(axis, rel) * jnp.sin(theta)
                       + axis * (axis @ rel) * (1.0 - jnp.cos(theta)))
            flat = flat.at[index].add(rotated - rel)
        return [flat[self._offsets[s]:self._offsets[s + 1]] for s in range(len(self.steps))]
