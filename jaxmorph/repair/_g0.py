r"""`G0Repair`: close the gaps a morph opens along shared edges (the paper, section 3.2, eq. 6).

For a deformable face with morphed control points $\hat P$ and the morphed
edge curves $\hat C$, the residual at the test points is

$$r = R\,\hat P - E\,\hat Q ,$$

with $R$ the face's rational basis at the stored p-curve points and $E$ the
edge curves' basis at the test parameters (both fixed: computed once).
The corrections of the selected control points Gamma are the weighted
minimum-norm least-squares solution $\delta P_\Gamma = -W (B W)^+ r$,
$B = R_{:,\Gamma}$ (a pseudo-inverse by SVD with a relative cutoff,
computed once).  With ``gamma="weighted"``, Gamma is every
control point whose basis reaches a test point and $W$ holds its largest
normalized basis value (capped at 1: the paper's threshold points get 1);
with ``gamma="mean"`` Gamma is the paper's set and $W = I$ (the default,
``gamma="auto"``, builds one or both and keeps the one that closes a trial
morph; see `jaxmorph.repair._g0_choice`).  The
corrections are spread to the face's control points that touch no test
point by a Wendland-C0 RBF centred at the Gamma points with
$\sigma = 4 \max |\delta P_\Gamma|$ (points that touch a test point but
are not in Gamma stay put, so the spreading cannot reopen the gaps).
The result is an exactly differentiable function of the
morphed control points.

The residual is taken in displacement form,
$r = R(\hat P - P) - E(\hat Q - Q)$, i.e. the repaired model keeps the
reference model's own (round-off sized) gaps; a zero morph then changes
nothing, bit for bit.

Notes:
    A face can follow its edges only where its control points can: a
    planar 2 x 2 cap cannot follow a morphed cubic section curve.  At
    construction, each face is checked with smooth probe displacements
    (monomials of degree 2-4; ``gamma="mean"``: of the face and its edge
    curves alike, ``"weighted"``: of the edge curves alone, the face kept):
    if the repaired gap between the test points is not ``tolerance /
    gap_scale`` times the unrepaired one, the reference face is refined
    (degree elevated to ``min_degree``, knots at the p-curve images of the
    edge end points, then at the midpoints of the knot spans where the
    probe gaps stay large, for at most ``max_rounds`` rounds; "mean" stops
    at the first round that probes worse, "weighted" goes on and keeps the
    best round) before any matrix is built.  The
    refined model is ``G0Repair.reference``: morph that one.  ``report``
    says what was done per face.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..brep import BRep
from ..nurbs import NurbsSurface
from ._g0_choice import G0Report, _choose, _fold_samples, _unit_normals
from ._g0_kernels import _Bucket, _groups, _repair_face, _rows
from ._lead import Lead, refine_for_lead
from ._setup import (
    GAMMA_MODES,
    RCOND,
    _selection,
    build_problem,
    check_like_reference,
    refine_face,
    select_deformable,
    sides_of,
    touching,
)

__all__ = ["G0Corrections", "G0Report", "G0Repair", "RepairError"]

ON_ERROR = ("raise", "warn")


class RepairError(ValueError):
    """A repair refused: its correction of a face is out of bounds for the morph (see `G0Repair`)."""


class G0Corrections(eqx.Module):
    """What a `G0Repair` call did, for a bounds check on the host (`G0Repair.check`).

    Attributes:
        correction: per repaired face (in the order of ``faces``), its
            largest control-point correction (distance).
        morph: the morph's largest move of the repaired faces' control
            points and of their edges' control points (distance).
        faces: the repaired faces.
    """

    correction: Float[Array, " f"]
    morph: Float[Array, ""]
    faces: tuple[int, ...] = eqx.field(static=True)


def _user_stacklevel() -> int:
    """The ``stacklevel`` that points a warning at the caller's code, past jaxmorph's and equinox's
    frames (a Module's ``__init__`` runs under equinox's metaclass)."""
    import sys

    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_globals.get("__name__", "").split(".")[0] in ("jaxmorph", "equinox"):
        frame, level = frame.f_back, level + 1
    return level


def _warn_open_edges(reference: BRep, chosen, junctions, shared) -> tuple[int, ...]:
    """Edges from a deformable face to a face that neither moves nor is re-trimmed: one warning."""
    chosen = set(chosen)
    open_edges, others = [], set()
    for e in sorted(set(shared) - set(junctions)):
        faces = {co.face for co in reference.edges[e].coedges}
        if faces & chosen and faces - chosen:
            open_edges.append(e)
            others |= faces - chosen
    if open_edges:
        shown = ", ".join(str(e) for e in open_edges[:12]) + (" ..." if len(open_edges) > 12 else "")
        warnings.warn(
            f"G0Repair: edges {shown} join deformable faces to faces {sorted(others)} that keep their "
            "surface and are not re-trimmed: where the morph moves those edges, the kept faces no longer "
            "meet them and no repair can close the gap.  Re-trim against those faces (Parameterization's "
            f"retrim={sorted(others)}, G0Repair's fixed=) or make them deformable",
            UserWarning, stacklevel=_user_stacklevel())
    return tuple(open_edges)


class G0Repair(eqx.Module):
    """G0 repair of morphed B-Reps, built once on the reference model.

    Args:
        reference: the reference `BRep`.
        deformable: faces that may be corrected: None (all), face numbers or
            a predicate ``f(index, face) -> bool``.
        fixed: the faces a `Retrim` keeps (face numbers, names or a
            predicate, as `Retrim`'s ``fixed``): their edges with the other
            faces are *junctions*, left to re-trimming (see Notes).  None:
            no junctions, every shared edge is repaired.
        tolerance: the G0 target, a fraction of the bounding-box diagonal.
        gap_scale: the largest gap (fraction of the diagonal) morphs are
            expected to open; the refinement policy asks every face to shrink
            probe gaps by ``tolerance / gap_scale``.
        refine: run the knot-insertion / degree-elevation policy.
        min_degree: degree a face is elevated to when it must be refined.
        max_rounds: refinement rounds per face at most.
        max_control_points: no refinement round makes a face larger than this.
        per_span, n_arc: test-point density (see ``edge_test_parameters``).
        per_cell: test points per knot cell of the face crossed by a p-curve.
        newton_steps: Gauss-Newton steps refining the p-curve parameters.
        lead: trimmed faces that lead the edges they share with untrimmed
            faces (face numbers or a predicate; None: none; ``"auto"``, the
            default: when the other settings leave the trial morph's gaps
            above ``tolerance``, try the faces `auto_lead` finds -- trimmed,
            with tangent corners in their loops, whose neighbours are
            deformable and untrimmed along the shared edges -- and keep
            them if they close it better; `report` says), for trimming
            loops with tangent corners such as a filleted box's top (see
            `jaxmorph.repair._lead`): the edge becomes the least-squares fit
            of the morphed lead face along its p-curve and the untrimmed
            neighbour follows it.  The reference is refined for it (lead
            edges and neighbours to cubic with ``lead_edge_spans`` spans
            along the edge plus the lead face's knot-line crossings, lead
            faces to bicubic with ``lead_face_spans``), and those faces are
            not refined further by the policy.  On the filleted box (top and
            bottom leading) a morph opening 1.1e-3 of the diagonal is closed
            to about 1e-9; without ``lead`` the faces stall near 1e-5.
        lead_edge_spans, lead_face_spans: that refinement.
        rcond: relative singular-value cutoff of the pseudo-inverse; None:
            1e-6 in both modes.  Directions below it are left alone rather
            than corrected by 1/sigma: on the fused wing-body, whose skin
            has pairs of knots 3e-6 of the span apart (cadquery's loft
            merging the sections' knot vectors), 1e-10 kept singular values
            of 2.5e-10 and corrected the skin by 1,350 times the morph.
        gamma: which control points the least-squares solve corrects.
            ``"auto"`` (default): build ``"mean"`` and try it on a seeded
            trial morph (a global field plus a local handle on every
            repaired edge, moving ``gap_scale`` of the diagonal); keep it if
            it closes the trial's gaps to ``tolerance`` within
            ``max_correction``, otherwise build ``"weighted"`` too and keep
            the better (`report` says which, why, and the trial figures).
            On the five-patch sewn wing and the fused wing-body the trial
            picks ``"weighted"``; set-up then costs both builds.
            ``"mean"`` (the paper's Gamma): the points whose
            normalized basis value (basis value over the mean non-zero
            value at that test point) is at least 1 at some test point,
            unweighted.  ``"weighted"``: every control point whose basis
            function is non-zero at some test point, in a weighted
            minimum-norm solution whose weights are the points' largest
            normalized basis values capped at 1 (the paper's points get
            weight 1, points that barely reach the test points take little
            of the correction), and a refinement policy that probes moves
            of the edges alone.  The paper's set leaves the other points
            that reach the test points uncorrected, which stalls large
            corrections: on the lofted wing with only the skin morphed
            (gaps of 6.8e-3 of the diagonal at the planar caps) "mean"
            stops at 2.5e-6 and "weighted" reaches 6.9e-8.  The price is
            conditioning: "weighted" keeps singular values down to 1e-6 of
            the largest (``rcond``), and derivatives through it round off
            about 30x more (reverse against forward mode on the demo wing:
            2.7e-12 of the summed terms, against 8.4e-14 with "mean").

        max_correction: the largest accepted correction of a face's control
            points, as a multiple of the morph's largest move (of the
            repaired faces' control points and edges).  A sound repair
            corrects about as much as the morph opened; far more means an
            ill-conditioned face that the repair would distort (`check`).
        on_error: ``"raise"`` (default): such a correction is a
            `RepairError` naming the face; ``"warn"``: a warning.
        on_fold: what a face whose normal reverses along its edges after
            the repair gets (`folds`): ``"warn"`` (default) or ``"raise"``.
            A warning by default because OCC's checker accepts such folds
            where they are small: on the fused wing-body's closed, thin
            trailing edge (rows 1e-3 chord apart) corrections of 0.3x the
            morph reverse the skin's normal at 3 of 256 seam points, and the
            written STEP is valid.

    Attributes:
        reference: the (refined) reference model; morph this one.
        report: a `G0Report`: one `FaceRefinement` per refinable deformable
            face that has shared edges (faces with a junction edge are not
            refined), and ``gamma`` / ``reason`` / ``trials``: the Gamma mode
            used and why.
        gamma, rcond: the Gamma mode and pseudo-inverse cutoff used.
        lead: the lead step (`Lead`), or None.
        faces: the faces repaired.
        edges: the edges repaired (junction edges excluded).
        junction_edges: the edges left to re-trimming (empty without ``fixed``).
        open_edges: edges from a deformable face to a face that neither
            moves nor is re-trimmed (a warning at construction): gaps the
            morph opens there cannot close.
        diagonal: the reference model's bounding-box diagonal (the size
            every relative figure refers to).
        left_to_retrim: ``(face, n)`` per deformable face with a junction
            edge: ``n`` control points whose support reaches a junction keep
            the morph.
        buckets: the faces' padded problems, grouped by size (each group is
            solved by one ``vmap``; a few groups instead of padding every face
            to the largest one).

    Calling the repair on a morphed copy of ``reference`` (same shapes)
    returns the repaired `BRep`; it is a pure function of the arrays (jit,
    jacfwd and vjp work through it).

    Notes:
        With re-trimming (a fixed fuselage, hub or shroud), the junction
        edges are `Retrim`'s: the repair neither uses them as residuals (it
        would pull the deformable face towards the *morphed* junction curve,
        or, after re-trimming, towards the reference p-curves) nor moves a
        control point whose support reaches a junction (contains a knot
        cell its p-curve crosses): those are not Gamma and receive no
        spreading, so the surface keeps the smooth morph where the new
        junction is computed.  (On the wing-body model, a repair that only
        skipped the junction residuals moved the root of the skin and of
        the trailing-edge strip by Gamma corrections and Wendland-C0
        spreading, and the re-trimmed junction could no longer be fitted.)
        Faces with a junction edge are not refined (new knot lines would
        cross the junction that `Retrim` fits on knots chosen on its
        reference).  A face all of whose control points reach a junction
        (a wing skin with one span across its span) is left as it is.  The
        order is::

            retrim = jm.Retrim(model, fixed)
            g0 = jm.G0Repair(retrim.reference, deformable, fixed=retrim.fixed)
            out = retrim(g0(jm.morph_brep(g0.reference, morph, d, deformable)))

        morph, then G0 (the deformable faces meet each other, e.g. along
        a wing's trailing-edge lines, and at the junction vertices), then
        re-trimming, which computes the new junctions on the repaired
        surfaces and refits the edges that end at junction vertices.
        Not the other way round: re-trimming needs the deformable faces to
        meet at the junction vertices, and it re-parameterizes the edges
        that end there, whose G0 test points sit at reference p-curve
        parameters.
    """

    reference: BRep
    Q_ref: Float[Array, "m 3"]
    buckets: tuple[_Bucket, ...]
    faces: tuple[int, ...] = eqx.field(static=True)
    edges: tuple[int, ...] = eqx.field(static=True)
    junction_edges: tuple[int, ...] = eqx.field(static=True)
    left_to_retrim: tuple[tuple[int, int], ...] = eqx.field(static=True)
    report: G0Report = eqx.field(static=True)
    ranks: tuple[int, ...] = eqx.field(static=True)
    n_test_points: tuple[int, ...] = eqx.field(static=True)
    tolerance: float = eqx.field(static=True)
    gamma: str = eqx.field(static=True)
    rcond: float = eqx.field(static=True)
    max_correction: float = eqx.field(static=True)
    on_error: str = eqx.field(static=True)
    on_fold: str = eqx.field(static=True)
    diagonal: float = eqx.field(static=True)
    open_edges: tuple[int, ...] = eqx.field(static=True)
    lead: Lead | None
    fold_uv: tuple[Array, ...]
    fold_normals: tuple[Array, ...]

    def __init__(self, reference: BRep, deformable=None, tolerance: float = 1e-7, *, fixed=None,
                 gap_scale: float = 1e-2, refine: bool = True, min_degree: int = 3,
                 max_rounds: int = 4, max_control_points: int = 2000, per_span: int = 4,
                 n_arc: int = 24, per_cell: int = 4,
                 newton_steps: int = 3, rcond: float | None = None, gamma: str = "auto",
                 lead="auto", lead_edge_spans: int = 32, lead_face_spans: int = 16,
                 max_correction: float = 10.0, on_error: str = "raise", on_fold: str = "warn"):
        if not isinstance(reference, BRep):
            raise ValueError(f"reference must be a BRep, got {type(reference).__name__}")
        if not tolerance > 0 or not gap_scale > 0:
            raise ValueError(f"tolerance and gap_scale must be positive, got {tolerance}, {gap_scale}")
        if gamma == "auto" or (isinstance(lead, str) and lead == "auto"):
            options = dict(deformable=deformable, tolerance=tolerance, fixed=fixed,
                           gap_scale=gap_scale, refine=refine, min_degree=min_degree,
                           max_rounds=max_rounds, max_control_points=max_control_points,
                           per_span=per_span, n_arc=n_arc, per_cell=per_cell,
                           newton_steps=newton_steps, rcond=rcond, lead=lead,
                           lead_edge_spans=lead_edge_spans, lead_face_spans=lead_face_spans,
                           max_correction=max_correction, on_error=on_error, on_fold=on_fold)
            chosen_repair, report = _choose(type(self), reference, options, gamma)
            for field in dataclasses.fields(self):
                setattr(self, field.name, getattr(chosen_repair, field.name))
            self.report = report
            return
        if gamma not in GAMMA_MODES:
            raise ValueError(f"gamma must be one of {('auto',) + GAMMA_MODES}, got {gamma!r}")
        if rcond is None:
            rcond = RCOND[gamma]
        if not 0 <= rcond < 1:
            raise ValueError(f"rcond must be in [0, 1), got {rcond}")
        if per_cell not in range(1, 9):
            raise ValueError(f"per_cell must be 1 to 8, got {per_cell}")
        if not max_correction > 0:
            raise ValueError(f"max_correction must be positive, got {max_correction}")
        if on_error not in ON_ERROR:
            raise ValueError(f"on_error must be one of {list(ON_ERROR)}, got {on_error!r}")
        if on_fold not in ON_ERROR:
            raise ValueError(f"on_fold must be one of {list(ON_ERROR)}, got {on_fold!r}")
        chosen, junctions, shared = _selection(reference, deformable, fixed)
        lead_faces: tuple[int, ...] = ()
        no_refine: set[int] = set()
        if lead is not None:
            lead_faces = select_deformable(reference, lead, "lead")
            if not lead_faces:
                raise ValueError("lead: no face selected (None: no lead faces)")
            if set(lead_faces) - set(chosen):
                raise ValueError(f"lead: faces {sorted(set(lead_faces) - set(chosen))} are not deformable")
            if lead_edge_spans < 1 or lead_face_spans < 1:
                raise ValueError(f"lead_edge_spans and lead_face_spans must be >= 1, got "
                                 f"{lead_edge_spans}, {lead_face_spans}")
            reference, neighbours = refine_for_lead(reference, lead_faces, shared, set(junctions),
                                                    lead_edge_spans, lead_face_spans)
            no_refine = set(lead_faces) | set(neighbours)

        def uses(f, which):
            return {co.edge for loop in reference.faces[f].loops for co in loop.coedges
                    if co.edge in which and reference.edges[co.edge].curve is not None}

        faces = tuple(f for f in chosen if uses(f, shared))
        at_junction = {f: uses(f, set(junctions)) for f in faces}
        edges = tuple(sorted(set().union(*(uses(f, shared) for f in faces))))
        curves = {e: reference.edges[e].curve for e in edges}
        offset, start = {}, 0
        for e in edges:
            offset[e] = start
            start += curves[e].control_points.shape[0]
        all_q = np.concatenate([np.asarray(curves[e].control_points) for e in edges]) if edges \
            else np.zeros((0, 3))

        lo, hi = (np.asarray(a) for a in reference.bounding_box())
        centre, half = 0.5 * (lo + hi), max(0.5 * float(np.linalg.norm(hi - lo)), 1e-300)
        surfaces = list(f.surface for f in reference.faces)
        report = []
        for f in faces:
            if refine and not at_junction[f] and f not in no_refine:
                s, rep = refine_face(reference, f, reduction=tolerance / gap_scale,
                                     min_degree=min_degree, max_rounds=max_rounds,
                                     max_control_points=max_control_points,
                                     per_span=per_span, n_arc=n_arc, per_cell=per_cell, rcond=rcond,
                                     edge_offset=offset, edge_curves=curves, all_q=all_q,
                                     centre=centre, half=half, gamma=gamma)
                if rep.refined:
                    surfaces[f] = s
                report.append(rep)
        refined = reference.with_surfaces(surfaces)

        problems, left, samples = [], [], {}
        for f in faces:
            sides = sides_of(refined, f, surfaces[f], per_span, n_arc, per_cell, newton_steps,
                             edges=shared)
            frozen = np.zeros(0, dtype=int)
            if at_junction[f]:
                frozen = touching(surfaces[f], sides_of(refined, f, surfaces[f], per_span, n_arc,
                                                        per_cell, 0, edges=at_junction[f]))
                left.append((f, int(frozen.size)))
            problem = build_problem(f, surfaces[f], sides, offset, curves, rcond, frozen, gamma)
            if problem.gamma.size:
                problems.append(problem)
                samples[f] = _fold_samples(surfaces[f], sides)
        # faces whose every Gamma point reaches a junction are left out: renumber the edge points
        faces = tuple(p.face for p in problems)
        kept_edges = tuple(sorted({e for f in faces for e in uses(f, shared)}))
        if kept_edges != edges:
            renumber, start = np.full(all_q.shape[0], -1), 0
            for e in kept_edges:
                n = curves[e].control_points.shape[0]
                renumber[offset[e]:offset[e] + n] = start + np.arange(n)
                start += n
            problems = [replace(p, e_idx=renumber[p.e_idx]) for p in problems]
            all_q = np.concatenate([np.asarray(curves[e].control_points) for e in kept_edges]) \
                if kept_edges else np.zeros((0, 3))
            edges = kept_edges
        self.Q_ref = jnp.asarray(np.concatenate([all_q, np.zeros((1, 3))]))
        self.buckets = tuple(
            _Bucket([faces[k] for k in group], [surfaces[faces[k]] for k in group],
                    [problems[k] for k in group], all_q.shape[0])
            for group in _groups(problems, [surfaces[f] for f in faces]))
        self.reference = refined
        self.lead = Lead(refined, lead_faces, shared, set(junctions)) if lead_faces else None
        self.faces = faces
        self.edges = edges
        self.junction_edges = junctions
        self.left_to_retrim = tuple(left)
        self.report = G0Report(report, gamma, f"gamma={gamma!r} was asked for", (), lead_faces)
        self.ranks = tuple(p.rank for p in problems)
        self.n_test_points = tuple(p.r_idx.shape[0] for p in problems)
        self.tolerance = float(tolerance)
        self.gamma = gamma
        self.rcond = float(rcond)
        self.max_correction = float(max_correction)
        self.on_error = on_error
        self.on_fold = on_fold
        self.diagonal = float(np.linalg.norm(hi - lo))
        self.open_edges = _warn_open_edges(reference, chosen, junctions, shared)
        self.fold_uv = tuple(jnp.asarray(samples[f][0]) for f in faces)
        self.fold_normals = tuple(jnp.asarray(samples[f][1]) for f in faces)

    # -- calling ------------------------------------------------------------------

    def _check(self, brep: BRep) -> None:
        check_like_reference(brep, self.reference, self.faces,
                             ": morph G0Repair.reference (the refined model), not the original model")

    def _arrays(self, brep: BRep, bucket: _Bucket):
        nP = bucket.P_ref.shape[1]
        P = jnp.stack([jnp.pad(brep.faces[f].surface.control_points.reshape(-1, 3),
                               ((0, nP - brep.faces[f].surface.control_points.shape[0]
                                 * brep.faces[f].surface.control_points.shape[1]), (0, 0)))
                       for f in bucket.faces])
        return P

    def _edge_points(self, brep: BRep):
        return jnp.concatenate([brep.edges[e].curve.control_points for e in self.edges]
                               + [jnp.zeros((1, 3))])

    def __call__(self, brep: BRep) -> BRep:
        """The repaired B-Rep (``brep``: a morphed copy of ``self.reference``).

        Called on concrete arrays (not under ``jit`` / ``jacfwd``), the
        corrections are checked against ``max_correction`` (`check`); under a
        transformation, call `repair` and check its `G0Corrections` on the
        host (`jaxmorph.Parameterization` does).
        """
        out, corrections = self.repair(brep)
        if not isinstance(corrections.morph, jax.core.Tracer):
            self.check(corrections, brep=out)
        return out

    def repair(self, brep: BRep) -> tuple[BRep, G0Corrections]:
        """The repaired B-Rep and its `G0Corrections` (a pure function: jit, jacfwd and vjp work)."""
        self._check(brep)
        if self.lead is not None:
            brep = self.lead(brep)
        if not self.faces:
            return brep, G0Corrections(jnp.zeros(0), jnp.zeros(()), ())
        dQ = self._edge_points(brep) - self.Q_ref
        repair = jax.vmap(_repair_face, in_axes=(0, 0, None) + (0,) * 8)
        surfaces = list(f.surface for f in brep.faces)
        moves, corrections = [jnp.max(jnp.abs(dQ))], {}
        for bk in self.buckets:
            P = self._arrays(brep, bk)
            new = repair(P, P - bk.P_ref, dQ, bk.G, bk.H, bk.q_idx, bk.S_g, bk.S_n, bk.g_mask, bk.n_mask,
                         bk.s_mask)
            moves.append(jnp.max(jnp.abs(P - bk.P_ref)))  # padding rows are zero in both
            size = jnp.max(jnp.abs(new - P), axis=(1, 2))
            for k, f in enumerate(bk.faces):
                corrections[f] = size[k]
                s = brep.faces[f].surface
                nu, nv = s.control_points.shape[:2]
                surfaces[f] = NurbsSurface(new[k, :nu * nv].reshape(nu, nv, 3), s.knots_u, s.knots_v,
                                           s.degree_u, s.degree_v, s.weights)
        report = G0Corrections(jnp.stack([corrections[f] for f in self.faces]),
                               jnp.max(jnp.stack(moves)), self.faces)
        return brep.with_surfaces(surfaces), report

    def check(self, corrections: G0Corrections, on_error: str | None = None,
              brep: BRep | None = None, on_fold: str | None = None) -> list[str]:
        r"""Refuse corrections beyond ``max_correction`` times the morph's largest move.

        A face is out of bounds when its largest control-point correction
        exceeds ``max_correction`` times the morph's largest move (and
        1e-12 of the reference model's diagonal, so round-off never counts).
        With ``on_error="raise"`` that is a `RepairError` naming the face;
        with ``"warn"`` a warning (``on_error``: None, the repair's own
        setting).  Returns the messages (empty when within bounds).  Every
        figure is absolute or relative to the *reference* model's diagonal,
        never to the repaired model's.

        With ``brep`` (the repaired model, concrete arrays) each repaired
        face is also checked for folds (``on_fold``: None, the repair's own
        setting; ``"warn"`` by default, since OCC accepts some of them, see
        ``on_fold`` in the class): its normal at points along its
        p-curves (the edges, where the corrections act) must not reverse
        against the reference's.  A surface that turns over there makes the
        face's wire cross itself in space (OCC: ``SelfIntersectingWire``,
        ``UnorientableShape``); the p-curves themselves never change in the
        repair, so their loops keep their (u, v) shape and orientation.
        """
        correction = np.asarray(corrections.correction, dtype=np.float64)
        morph = float(corrections.morph)
        messages = []
        for f, c in zip(corrections.faces, correction):
            if not (np.isfinite(c) and np.isfinite(morph)):
                messages.append(f"G0Repair: face {f}: the correction is not finite ({c}, morph {morph})")
                continue
            if c <= max(self.max_correction * morph, 1e-12 * self.diagonal):
                continue
            ratio = c / morph if morph > 0 else np.inf
            surface = self.reference.faces[f].surface
            nu, nv = surface.control_points.shape[:2]
            messages.append(
                f"G0Repair: face {f} would be corrected by {c:.3g} ({c / self.diagonal:.2e} of the reference "
                f"diagonal), {ratio:.3g} times the morph's largest move ({morph:.3g}), beyond "
                f"max_correction={self.max_correction:g}: the face's least-squares problem ({nu} x {nv} "
                "control points) cannot follow this morph without distorting the face.  Morph less at "
                "once, try refine=False or gamma='weighted', or pass on_error='warn' to accept it")
        on_error = self.on_error if on_error is None else on_error
        if on_error not in ON_ERROR:
            raise ValueError(f"on_error must be one of {list(ON_ERROR)}, got {on_error!r}")
        on_fold = self.on_fold if on_fold is None else on_fold
        if on_fold not in ON_ERROR:
            raise ValueError(f"on_fold must be one of {list(ON_ERROR)}, got {on_fold!r}")
        folds = self.folds(brep) if brep is not None else []
        if folds:
            if on_fold == "raise":
                raise RepairError("\n".join(messages + folds))
            for m in folds:
                warnings.warn(m, UserWarning, stacklevel=_user_stacklevel())
        if messages:
            if on_error == "raise":
                raise RepairError("\n".join(messages))
            for m in messages:
                warnings.warn(m, UserWarning, stacklevel=_user_stacklevel())
        return messages + folds

    def folds(self, brep: BRep) -> list[str]:
        """One message per repaired face of ``brep`` whose normal reverses against the reference's
        at some of its sample points along the p-curves (host NumPy; empty: no fold)."""
        out = []
        for f, uv, normals in zip(self.faces, self.fold_uv, self.fold_normals):
            uv, normals = np.asarray(uv), np.asarray(normals)
            if not uv.shape[0]:
                continue
            now, ok = _unit_normals(brep.faces[f].surface, uv)
            live = ok & np.all(np.isfinite(normals), axis=1)
            flipped = live & (np.sum(now * normals, axis=1) < 0.0)
            if flipped.any():
                out.append(f"G0Repair: face {f} folds over: its normal reverses at {int(flipped.sum())} of "
                           f"{int(live.sum())} points along its edges (first at (u, v) = "
                           f"{tuple(round(float(x), 6) for x in uv[np.argmax(flipped)])}): the surface "
                           "turns over at its boundary, where the wire can cross itself (OCC's checker "
                           "accepts small folds).  Morph less at once, or try the other gamma or more "
                           "refinement (max_rounds=)")
        return out

    def test_point_gaps(self, brep: BRep) -> Float[Array, " f"]:
        """Largest ``|S(pc(s)) - C(t)|`` over each repaired face's test points (in the order of
        ``faces``), minus the reference's own (displacement form, as the repair sees it)."""
        self._check(brep)
        if self.lead is not None:
            brep = self.lead(brep)
        dQ = self._edge_points(brep) - self.Q_ref

        def one(dP, r_idx, r_val, e_idx, e_val):
            r = _rows(r_idx, r_val, dP) - _rows(e_idx, e_val, dQ)
            return jnp.max(jnp.linalg.norm(r, axis=-1))

        gaps = {}
        for bk in self.buckets:
            out = jax.vmap(one)(self._arrays(brep, bk) - bk.P_ref, bk.r_idx, bk.r_val, bk.e_idx,
                                bk.e_val)
            gaps.update({f: out[k] for k, f in enumerate(bk.faces)})
        return jnp.stack([gaps[f] for f in self.faces]) if self.faces else jnp.zeros(0)


# -- choosing the Gamma mode ---------------------------------------------------------------
