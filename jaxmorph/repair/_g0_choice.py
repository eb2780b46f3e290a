"""How `G0Repair` checks and chooses its own settings: the fold check's samples, the report
(`G0Report`), and ``gamma="auto"`` / ``lead="auto"``: builds tried on a seeded trial morph."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..brep import BRep, continuity
from ..nurbs import NurbsCurve, NurbsSurface, surface_derivatives_numpy
from ._lead import auto_lead
from ._setup import GAMMA_MODES, _selection

#: Sample points per face for the fold check (a subset of the test points along the p-curves).
FOLD_SAMPLES = 256


def _unit_normals(surface: NurbsSurface, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals ``S_u x S_v`` at ``uv`` and where they are defined: not at a collapsed pole
    (a derivative tiny against its typical size over the face, as at the nose of a body of
    revolution, where round-off sets the direction) nor where the two derivatives are parallel."""
    d = surface_derivatives_numpy(surface, uv[:, 0], uv[:, 1], 1)
    (u0, u1), (v0, v1) = surface.domain
    grid = np.linspace(0.0, 1.0, 7)
    gu, gv = np.meshgrid(u0 + (u1 - u0) * grid, v0 + (v1 - v0) * grid, indexing="ij")
    typical = surface_derivatives_numpy(surface, gu.ravel(), gv.ravel(), 1)
    typ_u = np.median(np.linalg.norm(typical[:, 1, 0], axis=1))
    typ_v = np.median(np.linalg.norm(typical[:, 0, 1], axis=1))
    su, sv = np.linalg.norm(d[:, 1, 0], axis=1), np.linalg.norm(d[:, 0, 1], axis=1)
    n = np.cross(d[:, 1, 0], d[:, 0, 1])
    size = np.linalg.norm(n, axis=1)
    ok = (su > 1e-6 * typ_u) & (sv > 1e-6 * typ_v) & (size > 1e-8 * np.maximum(su * sv, 1e-300))
    return n / np.where(ok, size, 1.0)[:, None], ok


def _fold_samples(surface: NurbsSurface, sides) -> tuple[np.ndarray, np.ndarray]:
    """``(uv, normals)``: up to `FOLD_SAMPLES` test points of a face and its reference normals
    (NaN where undefined)."""
    uv = np.concatenate([np.asarray(sd.uv) for sd in sides]) if sides else np.zeros((0, 2))
    if uv.shape[0] > FOLD_SAMPLES:
        uv = uv[np.linspace(0, uv.shape[0] - 1, FOLD_SAMPLES).round().astype(int)]
    if not uv.shape[0]:
        return uv, np.zeros((0, 3))
    normals, ok = _unit_normals(surface, uv)
    return uv, np.where(ok[:, None], normals, np.nan)


class G0Report(tuple):
    """`G0Repair.report`: one `FaceRefinement` per refined face (it is that tuple), plus what the
    repair chose and why.

    Attributes:
        gamma: the Gamma mode used (``"mean"`` or ``"weighted"``).
        reason: one sentence: asked for, or what the trial morphs measured.
        trials: per setting tried with ``gamma="auto"`` or ``lead="auto"``, ``(setting, gap,
            correction)``: the setting (the Gamma mode, with ``", lead [faces]"`` when faces led),
            the largest gap the trial morphs left beyond the reference's own (a fraction of the
            reference diagonal) and the largest correction as a multiple of the trial morph's move.
        lead: the faces that lead their edges (empty: none).
    """

    def __new__(cls, refinements=(), gamma: str = "mean", reason: str = "", trials=(), lead=()):
        out = super().__new__(cls, refinements)
        out.gamma, out.reason, out.trials, out.lead = gamma, reason, tuple(trials), tuple(lead)
        return out

    def __reduce__(self):
        return (G0Report, (tuple(self), self.gamma, self.reason, self.trials, self.lead))

    def __repr__(self) -> str:
        return (f"G0Report(gamma={self.gamma!r}, lead={self.lead!r}, reason={self.reason!r}, "
                f"faces={tuple.__repr__(self)})")


#: The trial morphs of ``gamma="auto"``: a global inverse-multiquadric field (sigma half the
#: diagonal of the deformable faces' box) plus a local Wendland-C2 one (sigma an eighth of it) with
#: a handle on each repaired edge, each part moving up to ``gap_scale`` of that diagonal.  Local
#: moves at the edges matter: on the fused wing-body, a smooth global field alone was closed 30-50x
#: better than a morph of 12 local handles.  The deformable faces' box, not the model's: in the
#: UGAWG ONERA M6 domain (a 1.5 mm wing in a 310 mm farfield) fields on the model's scale moved the
#: wing nearly rigidly, "mean" closed them to 1.9e-8 and a real morph of the wing to 9.6e-7 only.
#: A seeded draw: the choice is reproducible.
TRIAL_SEED = 20261224


def _trial_fields(reference: BRep, faces, edges, move: float):
    """The trial displacement field (host NumPy: no compiles), each part scaled to ``move``; the
    local part has a handle at a control point of each of ``edges`` (where gaps open); both on the
    scale of the box of ``faces`` (the deformable ones)."""
    rng = np.random.default_rng(TRIAL_SEED)
    points = np.concatenate([np.asarray(reference.faces[f].surface.control_points).reshape(-1, 3)
                             for f in faces])
    lo, hi = points.min(axis=0), points.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo))

    def imq(q):
        return 1.0 / np.sqrt(1.0 + q * q)

    def wendland_c2(q):
        return np.where(q < 1.0, np.clip(1.0 - q, 0.0, None) ** 4 * (1.0 + 4.0 * q), 0.0)

    parts = []
    on_edges = [np.asarray(reference.edges[e].curve.control_points) for e in edges]
    on_edges = np.stack([q[rng.integers(q.shape[0])] for q in on_edges]) if on_edges else points[:1]
    for phi, sigma in ((imq, 0.5), (wendland_c2, 1.0 / 8.0)):
        if phi is imq:
            centres = lo + rng.uniform(0.0, 1.0, (8, 3)) * (hi - lo)
        else:
            centres = on_edges
        weights = rng.standard_normal((centres.shape[0], 3))
        part = (phi, centres, weights, sigma * diagonal)
        size = float(np.max(np.abs(_field_part(part, points))))
        parts.append((phi, centres, weights * (move / max(size, 1e-300)), sigma * diagonal))
    return lambda x: sum(_field_part(part, x) for part in parts)


def _field_part(part, x):
    phi, centres, weights, sigma = part
    x = np.asarray(x, dtype=np.float64)
    q = np.sqrt(((x[:, None, :] - centres[None]) ** 2).sum(-1)) / sigma
    return phi(q) @ weights


def _trial_morph(brep: BRep, faces, field) -> BRep:
    """``brep`` with the faces' control points, their edges' curves and vertices moved by
    ``field`` (what `jaxmorph.morph_brep` does with an RBF morph)."""
    faces = tuple(faces)
    edges = sorted({co.edge for f in faces for loop in brep.faces[f].loops for co in loop.coedges})
    surfaces = list(fc.surface for fc in brep.faces)
    for f in faces:
        s = surfaces[f]
        P = np.asarray(s.control_points).reshape(-1, 3)
        surfaces[f] = NurbsSurface(jnp.asarray((P + field(P)).reshape(s.control_points.shape)),
                                   s.knots_u, s.knots_v, s.degree_u, s.degree_v, s.weights)
    new_edges = list(brep.edges)
    for e in edges:
        c = brep.edges[e].curve
        if c is None:
            continue
        Q = np.asarray(c.control_points)
        new_edges[e] = eqx.tree_at(lambda ed: ed.curve, brep.edges[e],
                                   NurbsCurve(jnp.asarray(Q + field(Q)), c.knots, c.degree, c.weights))
    vertices = np.asarray(brep.vertices).copy()
    used = sorted({v for e in edges for v in brep.edges[e].vertices})
    if used:
        vertices[used] += field(vertices[used])
    out = brep.with_surfaces(surfaces)
    return eqx.tree_at(lambda b: (b.edges, b.vertices), out, (tuple(new_edges), jnp.asarray(vertices)))


def _trial(repair, deformable, move: float) -> tuple[float, float]:
    """``(gap, correction)`` of ``repair`` on the trial morph: its largest G0 gap on the repaired
    edges (those between deformable faces) beyond the reference's own (fraction of the diagonal) and
    its largest correction over the morph's largest move."""
    if not repair.faces:
        return 0.0, 0.0
    own = {e.edge: e.g0 for e in continuity(repair.reference).edges}
    closable = set(repair.edges) - set(repair.open_edges)  # open edges cannot close (a warning)
    moved = _trial_morph(repair.reference, deformable,
                         _trial_fields(repair.reference, deformable, sorted(closable), move))
    out, corrections = eqx.filter_jit(type(repair).repair)(repair, moved)  # one compile
    gaps = [max(e.g0 - own.get(e.edge, 0.0), 0.0) for e in continuity(out).edges
            if e.edge in closable]
    morph = float(corrections.morph)
    ratio = float(np.max(np.asarray(corrections.correction))) / morph if morph > 0 else 0.0
    return (max(gaps) if gaps else 0.0) / repair.diagonal, ratio


def _best(trials, tolerance: float, bound: float):
    """The trial ``(setting, gap, correction)`` to keep: among those within ``bound``, the smallest
    correction of those reaching ``tolerance``, else the smallest gap; none within: the smallest
    correction (a real morph may then stay within bounds)."""
    within = [t for t in trials if t[2] <= bound]
    reached = [t for t in within if t[1] <= tolerance]
    if reached:
        return min(reached, key=lambda t: t[2])
    return min(within, key=lambda t: t[1]) if within else min(trials, key=lambda t: t[2])


def _choose(cls, reference: BRep, options: dict, gamma: str) -> tuple[eqx.Module, G0Report]:
    """``gamma="auto"`` and / or ``lead="auto"``: build `G0Repair` (``cls``) with settings tried
    on the trial morph.

    Gamma: build the paper's mode (``"mean"``); keep it when the trial morph closes to
    ``tolerance`` within ``max_correction``; otherwise also build ``"weighted"``.  Lead: when no
    build so far reached the tolerance and some deformable faces qualify (`auto_lead`: trimmed,
    with tangent corners, untrimmed deformable neighbours), build the better mode again with those
    faces leading.  Keep whichever leaves the smaller gap among those within bounds (the smaller
    correction when several reach the tolerance)."""
    options = dict(options)
    lead = options.pop("lead")
    tolerance, bound = options["tolerance"], options["max_correction"]
    chosen, junctions, shared = _selection(reference, options["deformable"], options["fixed"])
    points = np.concatenate([np.asarray(reference.faces[f].surface.control_points).reshape(-1, 3)
                             for f in chosen]) if chosen else np.zeros((1, 3))
    move = options["gap_scale"] * float(np.linalg.norm(np.ptp(points, axis=0)))  # the faces' scale
    candidates = auto_lead(reference, chosen, shared, set(junctions)) if lead == "auto" else ()
    fixed_lead = None if lead == "auto" else lead
    gammas = GAMMA_MODES if gamma == "auto" else (gamma,)
    if gamma != "auto" and not candidates:  # nothing to choose: no trial
        built = cls(reference, gamma=gamma, lead=fixed_lead, **options)
        return built, built.report
    trials, built, leads = [], {}, {}

    def attempt(label, mode, lead_faces, quiet):
        with warnings.catch_warnings():
            if quiet:  # later builds repeat the first one's warnings
                warnings.simplefilter("ignore")
            built[label] = cls(reference, gamma=mode, lead=lead_faces, **options)
        leads[label] = (mode, tuple(lead_faces) if lead_faces else ())
        gap, ratio = _trial(built[label], sorted(set(chosen)), move)
        trials.append((label, gap, ratio))
        return gap <= tolerance and ratio <= bound

    for k, mode in enumerate(gammas):
        if attempt(mode, mode, fixed_lead, k > 0) and mode == "mean":
            break
    if candidates and not any(g <= tolerance and r <= bound for _, g, r in trials):
        mode = leads[_best(trials, tolerance, bound)[0]][0]
        try:
            attempt(f"{mode}, lead {list(candidates)}", mode, candidates, True)
        except ValueError:  # the plan cannot lead them after all: keep what was built
            pass
    best = _best(trials, tolerance, bound)
    within = [t for t in trials if t[2] <= bound]
    reached = [t for t in within if t[1] <= tolerance]
    shown = "; ".join(f"{label}: gap {gap:.1e} of the diagonal, correction {r:.2g}x the morph"
                      for label, gap, r in trials)
    if best[0] == "mean" and len(trials) == 1:
        why = "the paper's Gamma closed the trial morph to the tolerance"
    elif reached:
        why = "it reached the tolerance" + (" with the smaller correction" if len(reached) > 1 else "")
    elif within:
        why = "no setting reached the tolerance; it left the smaller gap"
    else:
        why = ("every setting corrected the trial beyond max_correction; it corrected least (morphs "
               "as local as the trial's may raise RepairError)")
    mode, lead_faces = leads[best[0]]
    repair = built[best[0]]
    asked = "gamma='auto'" if gamma == "auto" else f"gamma={gamma!r}, lead='auto'"
    return repair, G0Report(tuple(repair.report), mode, f"{asked} chose {best[0]!r}: {why} ({shown})",
                            trials, lead_faces)
