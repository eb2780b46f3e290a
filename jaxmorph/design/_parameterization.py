r"""`Parameterization`: the whole pipeline b -> shape -> grids as pure, compiled JAX functions.

For a design vector ``b`` the pipeline is

1. handle displacements of every morph step (`DesignSpace.displacements`);
2. the multi-step RBF morph applied to the control points of the deformable
   faces (or curves) of the reference model (`jaxmorph.morph_brep`);
3. optional continuity repair: `jaxmorph.G0Repair`, then `jaxmorph.G1Repair`;
4. optional re-trimming where deformable faces meet fixed ones
   (`jaxmorph.Retrim`).  With re-trimming, the G0 repair is built with
   ``fixed=`` the same faces: it leaves the junction edges, and the control
   points that reach them, to the re-trimming (the order morph -> G0 -> G1
   -> re-trim that `G0Repair` documents);
5. optional surface grid: the CFD surface nodes re-evaluated on the morphed
   model (`ProjectedGrid.update` / `ProjectedCurveGrid.update`);
6. optional volume grid: every volume node moved by a `VolumeDeformer`
   whose wall nodes are the surface grid's nodes, in the same order.

Everything that depends on the reference only (refinement, test points,
factorizations, projections, RBF sources) is built once, when the
`Parameterization` is made.  Each output and each derivative is compiled
once (on first use) and reused for every ``b``: changing ``b`` never
retraces.

Derivatives:

* ``jacobian(b)``: $\partial x / \partial b$ by ``jax.jacfwd`` (one batched
  forward pass with one tangent per design variable);
* ``gradient(b, dFdx)``: $(\partial x / \partial b)^T\, dF/dx$ by ``jax.vjp``,
  i.e. an adjoint solver's surface (or volume) sensitivity chained to the
  design variables, at the cost of about one evaluation whatever the number
  of design variables;
* ``jvp(b, db)``: $(\partial x / \partial b)\, db$.

The iterative steps (G0 / G1 repair, re-trimming) differentiate by the
implicit function theorem, so these are exact derivatives of the computed
shapes, not of an unrolled iteration.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..brep import BRep
from ..grid import ProjectedCurveGrid, ProjectedGrid, project_curve_grid, project_surface_grid
from ..morph import morph_brep, select_faces
from ..nurbs import NurbsCurve
from ..rbf import COMPACT_KERNELS
from ..repair import G0Repair, G1Repair, Retrim
from ..volume import VolumeDeformer
from ._space import DesignSpace

__all__ = ["Parameterization", "OUTPUTS"]

#: The named outputs of a `Parameterization` (a callable of the morphed model is also accepted).
OUTPUTS = ("control_points", "surface_nodes", "volume_nodes")

#: Most entries of the per-face dense blocks of the grid operator that ``jacobian`` holds.
_DENSE_GRID_BLOCKS = 2 ** 24

_REPAIRS = {None: (), "none": (), "g0": ("g0",), "g1": ("g0", "g1"), "g0+g1": ("g0", "g1")}


def _as_curves(model) -> tuple[NurbsCurve, ...] | None:
    if isinstance(model, NurbsCurve):
        return (model,)
    if isinstance(model, (list, tuple)) and model and all(isinstance(c, NurbsCurve) for c in model):
        return tuple(model)
    return None


def _curve_selection(n: int, deformable) -> tuple[int, ...]:
    if deformable is None:
        return tuple(range(n))
    if callable(deformable):
        return tuple(i for i in range(n) if deformable(i))
    items = [deformable] if isinstance(deformable, (int, np.integer)) else list(deformable)
    out = set()
    for item in items:
        if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)):
            raise ValueError(f"deformable: expected curve numbers, got {item!r}")
        if not 0 <= int(item) < n:
            raise ValueError(f"deformable: curve {int(item)} out of range (the model has {n} curves)")
        out.add(int(item))
    return tuple(sorted(out))


class _Stages(eqx.Module):
    """The pytree part of the pipeline (repair / re-trim modules and the reference model)."""

    reference: object
    g0: G0Repair | None
    g1: G1Repair | None
    retrim: Retrim | None
    volume: VolumeDeformer | None


class Parameterization:
    """A differentiable shape parameterization: design vector b -> B-Rep, control points, grids.

    Args:
        model: the reference `BRep`, or a sequence of `NurbsCurve` (a 2-D
            or 3-D curve model such as an airfoil's upper and lower curves).
        design: the `DesignSpace` (morph steps, handles, design variables).
        deformable: the faces (or curves) that move: None (all, or every face
            not in ``retrim``), face numbers, names, colours or a predicate
            (see `jaxmorph.morph.select_faces`); for curves, curve numbers.
        repair: continuity repair after the morph: None, ``"g0"`` or
            ``"g1"`` (G0, then G1 on the reference's G1 edges).
        retrim: faces that keep their surfaces while their junctions with
            deformable faces are re-trimmed (`jaxmorph.Retrim`); None: no
            re-trimming.
        surface_grid: a `ProjectedGrid` (`ProjectedCurveGrid` for curves)
            made on `reference` below, or an (N, dim) array of surface
            nodes, projected here onto the reference (with ``grid_options``).
        volume: a `VolumeDeformer` whose wall nodes are the surface grid's
            nodes, in the grid's order (needs ``surface_grid``).
        g0_options, g1_options, retrim_options, grid_options: keyword
            arguments for `G0Repair`, `G1Repair`, `Retrim` and
            `project_surface_grid` / `project_curve_grid`.

    Attributes:
        reference: the model that is morphed: the input, refined by
            `G0Repair` and with its junctions re-fitted by `Retrim` where
            those are used (same geometry).  ``brep(zeros)`` equals it.
        g0, g1, retrim: the repair / re-trim steps built (or None).
        surface_grid: the projected surface grid (or None).
        volume: the volume deformer (or None).

    Outputs ``"control_points"`` (every control point of the model, faces in
    order then, for curves, curves in order: (M, dim)), ``"surface_nodes"``
    (N, dim) and ``"volume_nodes"`` (V, dim); or any callable of the morphed
    model (a `BRep`, or a tuple of curves) returning an array, e.g. a
    geometric constraint.
    """

    def __init__(self, model, design: DesignSpace, *, deformable=None, repair: str | None = None,
                 retrim=None, surface_grid=None, volume: VolumeDeformer | None = None,
                 g0_options: dict | None = None, g1_options: dict | None = None,
                 retrim_options: dict | None = None, grid_options: dict | None = None):
        if not isinstance(design, DesignSpace):
            raise ValueError(f"design must be a DesignSpace, got {type(design).__name__}")
        self.design = design
        curves = _as_curves(model)
        if curves is None and not isinstance(model, BRep):
            raise ValueError(f"model must be a BRep or a sequence of NurbsCurve, got {type(model).__name__}")
        key = repair.lower() if isinstance(repair, str) else repair
        if key not in _REPAIRS:
            raise ValueError(f"repair must be None, 'g0' or 'g1', got {repair!r}")
        stages = _REPAIRS[key]
        dim = design.morph.dimension
        g0 = g1 = rt = None
        if curves is not None:
            if stages or retrim is not None:
                raise ValueError("repair and retrim apply to B-Rep models, not to curves")
            if any(c.dimension != dim for c in curves):
                raise ValueError(f"the curves must be {dim}-D like the design's handles, got "
                                 f"{[c.dimension for c in curves]}")
            self._deformable = _curve_selection(len(curves), deformable)
            reference = curves
        else:
            if dim != 3:
                raise ValueError(f"a B-Rep model needs 3-D handles, the design's are {dim}-D")
            reference = model
            if retrim is not None:
                rt = Retrim(reference, retrim, **(retrim_options or {}))
                reference = rt.reference
                if deformable is None:
                    deformable = [i for i in range(len(reference.faces)) if i not in rt.fixed]
            self._deformable = select_faces(reference, deformable)
            if rt is not None and set(self._deformable) & set(rt.fixed):
                raise ValueError(f"deformable faces {sorted(set(self._deformable) & set(rt.fixed))} "
                                 "are also in retrim (fixed)")
            if "g0" in stages:
                # G0 leaves the junction edges (and the control points that reach them) to Retrim:
                # the order is morph -> G0 -> G1 -> Retrim
                options = dict(g0_options or {})
                if rt is not None:
                    options.setdefault("fixed", rt.fixed)
                g0 = G0Repair(reference, deformable=self._deformable, **options)
                reference = g0.reference
            if "g1" in stages:
                g1 = G1Repair(reference, deformable=self._deformable, **(g1_options or {}))
        if not self._deformable:
            raise ValueError("deformable: no face or curve selected")
        self.is_curves = curves is not None
        self.reference = reference
        self.g0, self.g1, self.retrim = g0, g1, rt
        # faces whose trimming the re-trim step changes: the grid adapts those
        self._adapt: tuple[int, ...] = ()
        if rt is not None:
            changed = {ref.face for j in rt.junctions for ref in reference.edges[j.edge].coedges}
            changed |= {ref.face for nb in rt.neighbours for ref in reference.edges[nb.edge].coedges}
            self._adapt = tuple(sorted(f for f in changed if reference.faces[f].loops))
        self.surface_grid = self._grid(surface_grid, grid_options or {})
        if volume is not None:
            if not isinstance(volume, VolumeDeformer):
                raise ValueError(f"volume must be a VolumeDeformer, got {type(volume).__name__}")
            if self.surface_grid is None:
                raise ValueError("volume: a volume grid follows the surface grid; give surface_grid too")
            n_wall = int(np.asarray(volume.wall_indices).shape[0])
            if n_wall != self.surface_grid.n_nodes:
                raise ValueError(f"volume has {n_wall} wall nodes, the surface grid "
                                 f"{self.surface_grid.n_nodes}: they must be the same nodes, in order")
        self.volume = volume
        self._stages = _Stages(reference, g0, g1, rt, volume)
        self._compiled: dict = {}
        self._current = design.zeros()
        self._warn_unreached_steps()

    def _warn_unreached_steps(self) -> None:
        """One warning per compact-support step whose handles reach no control point of the deformable
        faces (or curves): such a step moves nothing (e.g. sigma 0.3 on a model in mm)."""
        if self.is_curves:
            blocks = [np.asarray(self.reference[i].control_points) for i in self._deformable]
        else:
            blocks = [np.asarray(self.reference.faces[f].surface.control_points).reshape(-1, 3)
                      for f in self._deformable]
        points = np.concatenate(blocks)
        for k, step in enumerate(self.design.steps):
            if step.kernel not in COMPACT_KERNELS:
                continue
            handles = np.asarray(step.handles, dtype=np.float64)
            sigma = float(step.sigma)
            nearest = min(float(np.min(np.linalg.norm(points - h, axis=1))) for h in handles)
            if nearest >= sigma:
                warnings.warn(
                    f"steps[{k}] ({step.kernel}, sigma {sigma:g}) reaches no control point of the deformable "
                    f"{'curves' if self.is_curves else 'faces'}: the nearest is {nearest:.4g} from its "
                    "handles (compact support: the step moves nothing).  Is sigma in the model's length unit"
                    f"{'' if self.is_curves else f' ({self.reference.unit})'}?",
                    UserWarning, stacklevel=3)

    # -- description --------------------------------------------------------------

    @property
    def size(self) -> int:
        """Number of design variables."""
        return self.design.size

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.design.bounds

    @property
    def deformable(self) -> tuple[int, ...]:
        return self._deformable

    def zeros(self) -> Array:
        return self.design.zeros()

    def __repr__(self) -> str:
        parts = [f"{self.size} DoF", f"{len(self._deformable)} deformable "
                 + ("curves" if self.is_curves else "faces")]
        parts += [name for name, s in (("G0", self.g0), ("G1", self.g1), ("re-trim", self.retrim)) if s]
        if self.surface_grid is not None:
            parts.append(f"{self.surface_grid.n_nodes} surface nodes")
        if self.volume is not None:
            parts.append(f"{int(np.asarray(self.volume.nodes).shape[0])} volume nodes")
        return "Parameterization(" + ", ".join(parts) + ")"

    def _grid(self, grid, options: dict):
        if grid is None:
            return None
        if self.is_curves:
            if isinstance(grid, ProjectedCurveGrid):
                if len(grid.curves) != len(self.reference) or any(
                        a.control_points.shape != b.control_points.shape or a.knots != b.knots
                        for a, b in zip(grid.curves, self.reference)):
                    raise ValueError("surface_grid was projected onto other curves than the model's")
                return grid
            if isinstance(grid, ProjectedGrid):
                raise ValueError("surface_grid: a curve model needs a ProjectedCurveGrid")
            return project_curve_grid(self.reference, np.asarray(grid, dtype=np.float64), **options)
        if isinstance(grid, ProjectedGrid):
            ref = self.reference
            if len(grid.brep.faces) != len(ref.faces) or any(
                    a.surface.control_points.shape != b.surface.control_points.shape
                    for a, b in zip(grid.brep.faces, ref.faces)):
                raise ValueError(
                    "surface_grid was projected onto another model than Parameterization.reference "
                    "(G0Repair refines the reference: pass the grid's nodes instead and they are "
                    "projected onto the refined model)")
            return grid
        if isinstance(grid, ProjectedCurveGrid):
            raise ValueError("surface_grid: a B-Rep model needs a ProjectedGrid (or the nodes)")
        return project_surface_grid(self.reference, np.asarray(grid, dtype=np.float64), **options)

    # -- the pure pipeline --------------------------------------------------------------

    def _model(self, stages: _Stages, b: Array, corrections: list | None = None):
        displacements = self.design.displacements(b)
        reference = stages.reference
        if self.is_curves:
            chosen = self._deformable
            blocks = [reference[i].control_points for i in chosen]
            sizes = np.cumsum([0] + [x.shape[0] for x in blocks])
            moved = self.design.morph(jnp.concatenate(blocks, axis=0), displacements).points
            out = list(reference)
            for k, i in enumerate(chosen):
                c = reference[i]
                out[i] = NurbsCurve(moved[sizes[k]:sizes[k + 1]], c.knots, c.degree, c.weights)
            return tuple(out)
        brep = morph_brep(reference, self.design.morph, displacements, deformable=self._deformable)
        if stages.g0 is not None:
            brep, found = stages.g0.repair(brep)
            if corrections is not None:
                corrections.append(found)
        if stages.g1 is not None:
            brep = stages.g1(brep)
        if stages.retrim is not None:
            brep = stages.retrim(brep)
        return brep

    def _output(self, stages: _Stages, b: Array, output):
        model = self._model(stages, b)
        if callable(output):
            return jnp.asarray(output(model))
        if output == "control_points":
            return self._control_points(model)
        grid = self.surface_grid
        if grid is None:
            raise ValueError(f"output {output!r} needs a surface grid (Parameterization(surface_grid=...))")
        nodes = self._nodes(model)
        if output == "surface_nodes":
            return nodes
        if stages.volume is None:
            raise ValueError("output 'volume_nodes' needs a volume deformer (Parameterization(volume=...))")
        return stages.volume(nodes - jnp.asarray(grid.nodes))

    def _control_points(self, model) -> Array:
        if self.is_curves:
            return jnp.concatenate([c.control_points for c in model], axis=0)
        return jnp.concatenate([f.surface.control_points.reshape(-1, 3) for f in model.faces], axis=0)

    def _nodes(self, model) -> Array:
        """The surface grid on the morphed model (faces re-trimmed by `Retrim` are adapted)."""
        grid = self.surface_grid
        return grid.update(model) if self.is_curves else grid.update(model, adapt=self._adapt)

    def _check_output(self, output):
        if callable(output):
            return
        if output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS} or a callable of the morphed model, "
                             f"got {output!r}")
        if output != "control_points" and self.surface_grid is None:
            raise ValueError(f"output {output!r} needs a surface grid (Parameterization(surface_grid=...))")
        if output == "volume_nodes" and self.volume is None:
            raise ValueError("output 'volume_nodes' needs a volume deformer (Parameterization(volume=...))")

    def _b(self, b, name: str = "b") -> Array:
        b = jnp.asarray(b, dtype=jnp.float64)
        if b.shape != (self.size,):
            raise ValueError(f"{name} must have shape ({self.size},), got {b.shape}")
        self.design.check_finite(b, name)
        return b

    def _compile(self, kind: str, output):
        key = (kind, output)
        fn = self._compiled.get(key)
        if fn is not None:
            return fn

        def value(stages, b):
            return self._output(stages, b, output)

        if kind == "value":
            fn = eqx.filter_jit(value)
        elif kind == "jacobian" and output == "surface_nodes" and self._grid_is_linear():
            fn = self._linear_grid_jacobian()
        elif kind == "jacobian":
            fn = eqx.filter_jit(lambda stages, b: jax.jacfwd(lambda x: value(stages, x))(b))
        elif kind == "jvp":
            fn = eqx.filter_jit(lambda stages, b, db: jax.jvp(lambda x: value(stages, x), (b,), (db,))[1])
        elif kind == "vjp":
            def vjp(stages, b, g):
                y, pull = jax.vjp(lambda x: value(stages, x), b)
                return pull(g.astype(y.dtype))[0]
            fn = eqx.filter_jit(vjp)
        else:  # pragma: no cover - internal
            raise AssertionError(kind)
        self._compiled[key] = fn
        return fn

    def _grid_is_linear(self) -> bool:
        """Whether the nodes are a fixed linear map of the control points (`_linear_grid_jacobian`)."""
        grid = self.surface_grid
        if self.is_curves or not isinstance(grid, ProjectedGrid) or self._adapt:
            return False
        return sum(r.size * c for r, c in self._grid_blocks()[1]) <= _DENSE_GRID_BLOCKS

    def _grid_blocks(self):
        """`ProjectedGrid.linear_operator` cut into one dense block per face: ``(offsets, [(rows, n_cp)])``.

        Block ``f`` holds the columns of face f's control points and only the
        rows (nodes) that depend on them: the face's own nodes and the
        joint / spread nodes near its edges.
        """
        key = ("grid blocks", None)
        if key not in self._compiled:
            L = self.surface_grid.linear_operator().tocsc()
            sizes = [f.surface.control_points.shape[0] * f.surface.control_points.shape[1]
                     for f in self.reference.faces]
            offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
            blocks = []
            for f in range(len(sizes)):
                part = L[:, offsets[f]:offsets[f + 1]].tocsr()
                rows = np.flatnonzero(np.diff(part.indptr))
                blocks.append((rows, sizes[f], part[rows].toarray() if rows.size else None))
            self._compiled[key] = (offsets, blocks)
        offsets, blocks = self._compiled[key]
        return offsets, [(r, c) for r, c, _ in blocks]

    def _linear_grid_jacobian(self):
        r"""``jacobian(b, "surface_nodes")`` as $L\,\partial P / \partial b$.

        Without adaptation (no re-trimmed face) the grid update is a fixed
        linear map of the morphed control points, $x = L P$
        (`ProjectedGrid.linear_operator`: basis rows at the stored
        parameters, joint means, Wendland spread; the morph and the repairs
        keep the reference's weights).  So the chain rule is exact with $L$
        assembled once: ``jax.jacfwd`` runs through the morph and the
        repairs only (to the control points, (M, 3, n_dof)), and one dense
        product per face (the face's columns of $L$, on the rows they reach)
        maps all the tangents to the nodes.  Measured on the U-bend (3,166
        nodes, 432 control points, 102 DoF, process CPU time): the grid
        stage under ``jax.jacfwd`` ~170 ms; the whole of $L$ as one dense
        product ~13 ms.  Used while the blocks hold at most 2^24 entries;
        larger grids take the general ``jax.jacfwd`` path.
        """
        offsets, blocks = self._compiled[("grid blocks", None)]
        used = [(f, jnp.asarray(r), jnp.asarray(m)) for f, (r, _, m) in enumerate(blocks) if r.size]
        n = self.surface_grid.n_nodes

        def jac(stages, b, used):
            J = jax.jacfwd(lambda x: self._control_points(self._model(stages, x)))(b)  # (M, 3, K)
            m, d, k = J.shape
            Y = J.reshape(m, d * k)
            out = jnp.zeros((n, d * k), J.dtype)
            for f, rows, block in used:
                out = out.at[rows].add(block @ Y[offsets[f]:offsets[f + 1]])
            return out.reshape(n, d, k)

        compiled = eqx.filter_jit(jac)
        return lambda stages, b: compiled(stages, b, used)

    # -- public pure functions of b ----------------------------------------------------

    def brep(self, b: ArrayLike) -> BRep:
        """The morphed (repaired, re-trimmed) `BRep` for ``b``."""
        if self.is_curves:
            raise ValueError("brep(b): this parameterization morphs curves; use curves(b)")
        return self._model_jit(self._b(b))

    def curves(self, b: ArrayLike) -> tuple[NurbsCurve, ...]:
        """The morphed curves for ``b`` (curve models)."""
        if not self.is_curves:
            raise ValueError("curves(b): this parameterization morphs a B-Rep; use brep(b)")
        return self._model_jit(self._b(b))

    def _forward(self, b: Array):
        """``(model, surface nodes or None)`` at b: one compiled function for both.

        With G0 repair, the repair's corrections at b are checked on the host
        (`G0Repair.check`: a `RepairError`, or a warning, for a correction out
        of bounds).
        """
        fn = self._compiled.get(("forward", None))
        if fn is None:
            def forward(stages, x):
                found: list = []
                model = self._model(stages, x, found)
                nodes = None if self.surface_grid is None else self._nodes(model)
                return model, nodes, (found[0] if found else None)
            fn = self._compiled[("forward", None)] = eqx.filter_jit(forward)
        model, nodes, corrections = fn(self._stages, b)
        self._check_corrections(corrections, b, model)
        return model, nodes

    def _check_corrections(self, corrections, b: Array, model=None) -> None:
        """`G0Repair.check` on the host for the corrections at b (None: no G0 repair), with the
        fold check when the model at b is given; b is recorded."""
        if corrections is not None:
            self._stages.g0.check(corrections, brep=model)
            self._checked_b = np.asarray(b)

    def _needs_check(self, b: Array) -> bool:
        """Whether the G0 repair's corrections at b are still to be checked (not yet checked there)."""
        if self._stages.g0 is None or self.is_curves:
            return False
        last = getattr(self, "_checked_b", None)
        return last is None or last.shape != b.shape or not np.array_equal(last, np.asarray(b))

    def _guard(self, b: Array) -> None:
        """Check the G0 repair's corrections at b once (derivatives do not carry the check)."""
        if self._needs_check(b):
            self._forward(b)

    def _model_jit(self, b: Array):
        return self._forward(b)[0]

    def evaluate(self, b: ArrayLike, output="surface_nodes") -> Array:
        """The output (``"control_points"``, ``"surface_nodes"``, ``"volume_nodes"`` or a callable) at b."""
        self._check_output(output)
        b = self._b(b)
        if callable(output):
            self._guard(b)
            return self._compile("value", output)(self._stages, b)
        model, nodes = self._forward(b)
        if output == "surface_nodes":
            return nodes
        if output == "control_points":
            return self._control_points(model)
        fn = self._compiled.get(("volume", None))
        if fn is None:
            grid_nodes = jnp.asarray(self.surface_grid.nodes)
            fn = self._compiled[("volume", None)] = eqx.filter_jit(
                lambda volume, x: volume(x - grid_nodes))
        return fn(self._stages.volume, nodes)

    def control_points(self, b: ArrayLike) -> Float[Array, "m dim"]:
        """Every control point of the morphed model, (M, dim)."""
        return self.evaluate(b, "control_points")

    def surface_nodes(self, b: ArrayLike) -> Float[Array, "n dim"]:
        """The CFD surface-grid nodes on the morphed model, (N, dim), in the grid's order."""
        return self.evaluate(b, "surface_nodes")

    def volume_nodes(self, b: ArrayLike) -> Float[Array, "v dim"]:
        """The volume-grid nodes, (V, dim); the wall nodes are ``surface_nodes(b)``."""
        return self.evaluate(b, "volume_nodes")

    # -- derivatives ----------------------------------------------------------------------

    def jacobian(self, b: ArrayLike, output="surface_nodes") -> Array:
        """dx/db by ``jax.jacfwd``: shape ``output_shape + (n_dof,)``."""
        self._check_output(output)
        b = self._b(b)
        self._guard(b)
        return self._compile("jacobian", output)(self._stages, b)

    def jvp(self, b: ArrayLike, db: ArrayLike, output="surface_nodes") -> Array:
        """(dx/db) db, shaped like the output."""
        self._check_output(output)
        b = self._b(b)
        self._guard(b)
        return self._compile("jvp", output)(self._stages, b, self._b(db, "db"))

    def gradient(self, b: ArrayLike, dFdx: ArrayLike, output="surface_nodes") -> Array:
        """dF/db = (dx/db)^T dF/dx by ``jax.vjp`` (adjoint chaining), shape (n_dof,).

        ``dFdx`` is shaped like the output (e.g. (N, 3) for the surface
        nodes), or has one more leading axis for several functions at once
        (then the result is (n_functions, n_dof)).
        """
        self._check_output(output)
        b = self._b(b)
        self._guard(b)
        shape = self._output_shape(output, b)
        g = jnp.asarray(dFdx, dtype=jnp.float64)
        if g.shape == shape:
            return self._compile("vjp", output)(self._stages, b, g)
        if g.ndim == len(shape) + 1 and g.shape[1:] == shape:
            fn = self._compile("vjp", output)  # one compiled pull-back, one call per function
            return jnp.stack([fn(self._stages, b, gi) for gi in g])
        raise ValueError(f"dFdx must have shape {shape} (or (k,) + {shape}), got {g.shape}")

    def _output_shape(self, output, b: Array) -> tuple[int, ...]:
        if output == "surface_nodes":
            return tuple(self.surface_grid.nodes.shape)
        if output == "volume_nodes":
            return tuple(self.volume.nodes.shape)
        if output == "control_points":
            ref = self.reference
            if self.is_curves:
                return (sum(c.control_points.shape[0] for c in ref), ref[0].control_points.shape[1])
            return (sum(f.surface.control_points.shape[0] * f.surface.control_points.shape[1]
                        for f in ref.faces), 3)
        key = ("shape", output)  # a callable's shape is traced once, like its compiled functions
        shape = self._compiled.get(key)
        if shape is None:
            shape = tuple(jax.eval_shape(lambda x: self._output(self._stages, x, output), b).shape)
            self._compiled[key] = shape
        return shape

    def normals(self) -> np.ndarray:
        """Unit normals (N, dim) of the surface grid's nodes on the reference model.

        For faces: the outward normal ``S_u x S_v`` (reversed with the
        face's orientation); at joint nodes, the normalised mean over the
        node's faces.  For curves (2-D): the tangent turned by 90 degrees,
        to the side facing away from the centroid of the grid's nodes (on
        average over each curve): outward for an airfoil's upper and lower
        curves whichever way they run.
        """
        grid = self.surface_grid
        if grid is None:
            raise ValueError("normals() needs a surface grid")
        if self.is_curves:
            if grid.nodes.shape[1] != 2:
                raise ValueError("normals() of curve grids are defined in 2-D only")
            total = np.zeros_like(grid.nodes)
            centre = grid.nodes.mean(axis=0)
            for k, c in enumerate(grid.curves):
                sel = grid.pair_curve == k
                if not np.any(sel):
                    continue
                d = np.array(c.derivatives(jnp.asarray(grid.pair_t[sel]), 1))[:, 1]
                d /= np.linalg.norm(d, axis=1, keepdims=True)
                n = np.column_stack([d[:, 1], -d[:, 0]])
                x = np.asarray(c.evaluate(jnp.asarray(grid.pair_t[sel])))
                if np.sum(n * (x - centre)) < 0:  # this curve runs the other way round
                    n = -n
                np.add.at(total, grid.pair_node[sel], n)
        else:
            total = np.zeros_like(grid.nodes)
            for f, face in enumerate(grid.brep.faces):
                sel = grid.pair_face == f
                if not np.any(sel):
                    continue
                n = np.array(face.surface.normal(jnp.asarray(grid.pair_u[sel]),
                                                   jnp.asarray(grid.pair_v[sel])))
                np.add.at(total, grid.pair_node[sel], -n if face.reversed else n)
        return total / np.maximum(np.linalg.norm(total, axis=1, keepdims=True), 1e-300)

    def normal_jacobian(self, b: ArrayLike) -> Float[Array, "n dof"]:
        """The normal component of d(surface nodes)/db, (N, n_dof): n_i . dx_i/db_k (for plots)."""
        J = self.jacobian(b, "surface_nodes")
        return jnp.einsum("nd,ndk->nk", jnp.asarray(self.normals()), J)

    # -- pyGeo-compatible names ------------------------------------------------------------
    # pyGeo's DVGeometry keeps the design variables as state and names point sets;
    # these thin aliases do the same with one design vector and the output names.

    def setDesignVars(self, b: ArrayLike) -> None:  # noqa: N802 - pyGeo's name
        """Store ``b`` as the current design (used by the pyGeo-style methods)."""
        self._current = self._b(b)

    def getValues(self) -> np.ndarray:  # noqa: N802 - pyGeo's name
        """The current design vector (see `setDesignVars`)."""
        return np.asarray(self._current)

    def totalSensitivity(self, dIdpt: ArrayLike, ptSetName="surface_nodes") -> np.ndarray:  # noqa: N802,N803
        """pyGeo's name for `gradient` at the current design: (dx/db)^T dI/dx, shape (n_dof,)
        (or (n_functions, n_dof)); an array, not pyGeo's dictionary of design-variable groups."""
        return np.asarray(self.gradient(self._current, dIdpt, ptSetName))

    def totalSensitivityTransProd(self, dIdpt: ArrayLike, ptSetName="surface_nodes") -> np.ndarray:  # noqa: N802,N803
        """pyGeo's name for the transposed product: the same as `totalSensitivity`."""
        return self.totalSensitivity(dIdpt, ptSetName)

    def totalSensitivityProd(self, vec: ArrayLike, ptSetName="surface_nodes") -> np.ndarray:  # noqa: N802,N803
        """pyGeo's name for `jvp` at the current design: (dx/db) vec, shaped like the point set."""
        return np.asarray(self.jvp(self._current, vec, ptSetName))
