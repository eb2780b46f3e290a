"""STEP / IGES import and STEP export of `BRep` models.

Units
-----
OpenCASCADE converts every length it reads to its "system" unit, mm unless
told otherwise.  jaxmorph keeps the file's own unit by default:

* STEP: ``STEPControl_Reader.FileUnits`` names the file's length unit
  after ``ReadFile``; ``SetSystemLengthUnit(mm per unit)`` before the
  transfer makes OCC convert into that unit instead of mm (a reader
  setting, no global state).
* IGES: the global section's unit (``IGESData_GlobalSection.UnitName``).
  ``IGESControl_Reader`` has no ``SetSystemLengthUnit``, and with the
  ``xstep.cascade.unit`` static set to inches OCC 7.9 read a filleted box
  scaled differently along x, y and z (still "valid"); so IGES is read in
  mm and scaled exactly afterwards (``BRepBuilderAPI_Transform``, geometry
  copied).
* STEP export: ``write.step.unit`` (static, set after
  ``STEPControl_Controller.Init_s()``, which would otherwise reset it) names
  the unit written to the file, and the writer model's
  ``SetLocalLengthUnit(mm per unit)`` tells OCC which unit the shape's
  coordinates are in, so ``brep.unit`` is written without any scaling.

Face names and colours
----------------------
``read_step`` fills ``Face.name`` from the name of the face's entity
(``ADVANCED_FACE('wing_upper', ...)``) and ``Face.colour`` from the surface
colours of styled items (``STYLED_ITEM`` / ``OVER_RIDING_STYLED_ITEM`` ->
``SURFACE_STYLE_USAGE`` -> fill-area colour, else the rendering colour).  A
colour on a solid or shell is inherited by its faces; a face's own colour
wins over it.  Entities are found in the single pass over the file's model
that counts its faces, and mapped to the translated shapes through the
reader's transfer process (``STEPConstruct.FindShape_s``); a file without
names or styles costs nothing more.  Colours are the file's ``COLOUR_RGB``
values (sRGB in [0, 1], what CAD programs show; predefined colours such as
``'red'`` are decoded by OCC).  Several instances of one part share its
names and colours.

``write_step`` of a model with names or colours goes through OCC's XCAF
writer (``STEPCAFControl_Writer``: face labels with ``TDataStd_Name`` and
``XCAFDoc_ColorSurf`` colours, ``write.stepcaf.subshapes.name`` on), so
a round trip keeps them; a model without them is written exactly as
before (``STEPControl_Writer``).

Writing is atomic: the file is written next to the target under a
temporary name and moved into place with ``os.replace``; a failure leaves
no file behind.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import warnings
from pathlib import Path
from typing import NamedTuple

from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
from OCP.gp import gp_Pnt, gp_Trsf
from OCP.IFSelect import IFSelect_ReturnStatus
from OCP.IGESControl import IGESControl_Controller, IGESControl_Reader
from OCP.Interface import Interface_Static
from OCP.Message import Message
from OCP.Quantity import Quantity_Color, Quantity_TOC_sRGB
from OCP.StepBasic import StepBasic_UncertaintyMeasureWithUnit
from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Writer
from OCP.STEPConstruct import STEPConstruct, STEPConstruct_Styles
from OCP.STEPControl import STEPControl_AsIs, STEPControl_Controller, STEPControl_Reader, STEPControl_Writer
from OCP.StepShape import StepShape_FaceSurface
from OCP.StepVisual import (
    StepVisual_ColourRgb,
    StepVisual_FillAreaStyleColour,
    StepVisual_OverRidingStyledItem,
    StepVisual_StyledItem,
    StepVisual_SurfaceStyleFillArea,
    StepVisual_SurfaceStyleRendering,
    StepVisual_SurfaceStyleUsage,
)
from OCP.TCollection import TCollection_ExtendedString
from OCP.TColStd import TColStd_SequenceOfAsciiString
from OCP.TDataStd import TDataStd_Name
from OCP.TDF import TDF_Label
from OCP.TDocStd import TDocStd_Document
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopLoc import TopLoc_Location
from OCP.TopTools import TopTools_IndexedMapOfShape
from OCP.XCAFApp import XCAFApp_Application
from OCP.XCAFDoc import XCAFDoc_ColorSurf, XCAFDoc_DocumentTool

from ..brep import BRep
from ._brep_occ import _brep_from_occ, retagged
from ._brep_to_occ import _brep_to_occ, prepare_for_step
from ._files import atomic_output, same_file
from ._sew import SewReport, looks_unsewn, sewing_tolerance
from ._sew import sew as sew_shape
from ._write_checks import written_problems

__all__ = ["LENGTH_UNITS", "SewReport", "read_iges", "read_step", "write_step"]

_log = logging.getLogger("jaxmorph.io")


class _Unit(NamedTuple):
    mm: float  # millimetres per unit
    step: str  # value of OCC's write.step.unit / xstep.cascade.unit


#: Length units jaxmorph knows, by short name: millimetres per unit and OCC's name.
LENGTH_UNITS: dict[str, _Unit] = {
    "mm": _Unit(1.0, "MM"),
    "cm": _Unit(10.0, "CM"),
    "m": _Unit(1000.0, "M"),
    "km": _Unit(1.0e6, "KM"),
    "um": _Unit(1.0e-3, "UM"),
    "in": _Unit(25.4, "INCH"),
    "ft": _Unit(304.8, "FT"),
    "mi": _Unit(1609344.0, "MI"),
    "mil": _Unit(0.0254, "MIL"),
    "uin": _Unit(2.54e-5, "UIN"),
}

# Names found in files (STEP SI and conversion-based units, IGES unit names).
_ALIASES = {
    "millimetre": "mm", "millimeter": "mm",
    "centimetre": "cm", "centimeter": "cm",
    "metre": "m", "meter": "m",
    "kilometre": "km", "kilometer": "km",
    "micrometre": "um", "micrometer": "um", "micron": "um",
    "inch": "in", "inches": "in",
    "foot": "ft", "feet": "ft",
    "mile": "mi", "miles": "mi",
    "microinch": "uin",
}


def _unit_name(name: str) -> str | None:
    key = name.strip().strip("'").lower()
    if key in LENGTH_UNITS:
        return key
    return _ALIASES.get(key)


def _check_unit(unit: str, what: str = "unit") -> str:
    if not isinstance(unit, str) or _unit_name(unit) is None:
        raise ValueError(f"{what}: unknown length unit {unit!r}; known: {', '.join(LENGTH_UNITS)}")
    return _unit_name(unit)


def _check_input(path) -> Path:
    try:
        path = Path(os.fspath(path))
    except TypeError as exc:
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}") from exc
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not path.is_file():
        raise ValueError(f"{path}: not a file")
    return path.resolve()


def _file_unit(names: list[str], path: Path, fmt: str) -> str:
    """The short name of the file's length unit (mm, with a warning, when unknown)."""
    known = {_unit_name(n) for n in names} - {None}
    if len(known) == 1:
        return known.pop()
    if names:
        warnings.warn(
            f"{path}: {fmt} length unit(s) {names} not understood; reading in mm",
            stacklevel=3,
        )
    return "mm"


def read_step(path, unit: str | None = None, *, sew=False, return_report: bool = False):
    """Read a STEP file into a `BRep` of NURBS faces (topology kept).

    Args:
        path: the ``.step`` / ``.stp`` file.
        unit: length unit of the result (``"mm"``, ``"m"``, ``"in"``,
            ``"ft"``, ... see ``LENGTH_UNITS``); None keeps the file's own.
        sew: join faces whose boundary edges coincide into shared edges
            (OCC's ``BRepBuilderAPI_Sewing``; see "Sewing" below): False
            (the default for STEP), True (at the file's tolerance),
            ``"auto"`` (only when the model has several faces and no shared
            edge) or a positive tolerance in the result's unit.
        return_report: return ``(brep, report)``, the report a `SewReport`
            (None when nothing was sewn).

    Every face becomes a clamped `NurbsSurface` (planes, quadrics, tori,
    revolved / extruded and offset surfaces are converted by OCC's
    ``BRepBuilderAPI_NurbsConvert``), every edge a 3-D `NurbsCurve` and
    every use of an edge by a face a p-curve; see :mod:`jaxmorph.io._brep_occ`
    for numbering and orientation conventions.  ``BRep.name`` holds the
    file's absolute path and ``BRep.unit`` the unit.  ``Face.name`` and
    ``Face.colour`` hold the face's name and surface colour (RGB in [0, 1],
    a solid's or shell's colour inherited) where the file has them, else
    ``""`` and None.

    Sewing: STEP files carry their topology (faces of a shell share their
    edges), so ``read_step`` does not sew unless asked; a STEP file of bare
    patches (faces in no shell, no shared edges) is the exception, which
    ``jaxmorph info`` points out.  The tolerance is the file's length
    uncertainty (``UNCERTAINTY_MEASURE_WITH_UNIT``), else the largest
    tolerance OCC gave the shape, and at least 1e-7 of the model's diagonal.
    Sewing never changes the faces' surfaces; it merges edges, may move
    vertices by up to the tolerance and groups faces into shells (closed
    shells stay shells; no solid is made).  What it did (edges joined, the
    largest gap closed, edges and faces left free) is logged on the
    ``jaxmorph.io`` logger, returned with ``return_report``, and a warning
    names the faces left free when some faces joined no other.  Face names
    and colours are kept.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a STEP file, no surfaces in it, or geometry that
            cannot be converted (the message names the file and the entity);
            a bad ``sew``.
    """
    path = _check_input(path)
    target = None if unit is None else _check_unit(unit)
    sew = _check_sew(sew)
    reader = STEPControl_Reader()
    with _quiet():
        try:
            status = reader.ReadFile(str(path))
        except Exception as exc:  # OCP's Standard_Failure derives from Exception only
            raise ValueError(f"{path}: OpenCASCADE could not read the file: {exc}") from exc
        if status != IFSelect_ReturnStatus.IFSelect_RetDone:
            raise ValueError(f"{path}: not a readable STEP file (OpenCASCADE: {status.name})")
        names = [TColStd_SequenceOfAsciiString() for _ in range(3)]
        reader.FileUnits(*names)
        lengths = [names[0].Value(i).ToCString() for i in range(1, names[0].Length() + 1)]
        file_unit = _file_unit(lengths, path, "STEP")
        target = target or file_unit
        reader.SetSystemLengthUnit(LENGTH_UNITS[target].mm)
        scan = _scan_step(reader.Model())
        shape = _transfer(reader, path, expected_faces=scan.faces)
        tags_of = _face_tags(reader, scan)
    file_tolerance = None
    if scan.uncertainty is not None:
        file_tolerance = scan.uncertainty * LENGTH_UNITS[file_unit].mm / LENGTH_UNITS[target].mm
    shape, report, tags_of = _maybe_sew(shape, sew, file_tolerance, path, tags_of)
    with _occ_errors(path, "converting the model"):
        brep = _brep_from_occ(shape, target, str(path), stacklevel=3, tags_of=tags_of)
    return (brep, report) if return_report else brep


def read_iges(path, unit: str | None = None, *, sew="auto", return_report: bool = False):
    """Read an IGES file into a `BRep`; as :func:`read_step`.

    IGES files usually hold bare trimmed surfaces (entity 144) without any
    topology: each patch has its own boundary curves, so nothing is shared.
    The default ``sew="auto"`` therefore sews such a model (several faces,
    no shared edge) at the file's tolerance, the global section's "minimum
    user-intended resolution" (at least 1e-7 of the model's diagonal); an
    IGES B-Rep (entity 186, edges already shared) is left as it is.  Pass
    ``sew=False`` to get the bare patches (as ``BRep.free_faces``), True to
    sew always, or a tolerance in the result's unit for wider gaps.  The
    report is logged, returned with ``return_report`` and, when faces were
    left free, warned about, as in :func:`read_step`.
    """
    path = _check_input(path)
    target = None if unit is None else _check_unit(unit)
    sew = _check_sew(sew)
    IGESControl_Controller.Init_s()
    reader = IGESControl_Reader()
    with _quiet(), _cascade_unit_mm():
        try:
            status = reader.ReadFile(str(path))
        except Exception as exc:
            raise ValueError(f"{path}: OpenCASCADE could not read the file: {exc}") from exc
        if status != IFSelect_ReturnStatus.IFSelect_RetDone:
            raise ValueError(f"{path}: not a readable IGES file (OpenCASCADE: {status.name})")
        glob = reader.IGESModel().GlobalSection()
        unit_name = glob.UnitName()
        names = [unit_name.ToCString()] if unit_name is not None else []
        file_unit = _file_unit(names, path, "IGES")
        target = target or file_unit
        resolution = float(glob.Resolution())
        shape = _transfer(reader, path)
    if target != "mm":
        shape = _scaled(shape, 1.0 / LENGTH_UNITS[target].mm, path)
    file_tolerance = None
    if math.isfinite(resolution) and resolution > 0:
        file_tolerance = resolution * LENGTH_UNITS[file_unit].mm / LENGTH_UNITS[target].mm
    shape, report, _ = _maybe_sew(shape, sew, file_tolerance, path, None)
    with _occ_errors(path, "converting the model"):
        brep = _brep_from_occ(shape, target, str(path), stacklevel=3)
    return (brep, report) if return_report else brep


def _check_sew(sew):
    if isinstance(sew, bool) or (isinstance(sew, str) and sew == "auto"):
        return sew
    if isinstance(sew, (int, float)) and math.isfinite(sew) and sew > 0:
        return float(sew)
    raise ValueError(f"sew: expected True, False, 'auto' or a positive tolerance, got {sew!r}")


def _maybe_sew(shape, how, file_tolerance: float | None, path: Path, tags_of):
    """(shape, `SewReport` or None, tags_of) after sewing as ``how`` asks (see ``read_step``)."""
    if how is False or (how == "auto" and not looks_unsewn(shape)):
        return shape, None, tags_of
    tolerance, source = sewing_tolerance(shape, file_tolerance, how if isinstance(how, float) else None)
    try:
        with _quiet():
            sewn, report, modified = sew_shape(shape, tolerance, source)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    _log.info("%s: %s", path, report)
    if report.free_faces and report.faces > 1:
        warnings.warn(f"{path}: {report.free_faces} of {report.faces} face(s) share no edge after sewing at "
                      f"{tolerance:.3g}; a larger tolerance may join them (e.g. sew={100 * tolerance:.3g})",
                      stacklevel=3)
    if tags_of is not None:
        tags_of = retagged(tags_of, shape, modified)
    return sewn, report, tags_of


@contextlib.contextmanager
def _occ_errors(path: Path, doing: str):
    """Turn an OpenCASCADE exception (``OCP.*``) into a ValueError naming the file."""
    try:
        yield
    except Exception as exc:
        if not type(exc).__module__.startswith("OCP"):
            raise
        raise ValueError(f"{path}: OpenCASCADE failed while {doing}: {type(exc).__name__}: {exc}") from exc


@contextlib.contextmanager
def _quiet():
    """OCC's console messages (transfer statistics, parser errors) off for the block.

    Problems are reported through the exceptions raised here instead.
    """
    messenger = Message.DefaultMessenger_s()
    printers = list(messenger.Printers())
    for p in printers:
        messenger.RemovePrinter(p)
    try:
        yield
    finally:
        for p in printers:
            messenger.AddPrinter(p)


@contextlib.contextmanager
def _cascade_unit_mm():
    """OCC's session unit set to mm for the block (and restored after)."""
    old = Interface_Static.CVal_s("xstep.cascade.unit")
    Interface_Static.SetCVal_s("xstep.cascade.unit", "MM")
    try:
        yield
    finally:
        Interface_Static.SetCVal_s("xstep.cascade.unit", old)


def _scaled(shape, factor: float, path: Path):
    trsf = gp_Trsf()
    trsf.SetScale(gp_Pnt(0.0, 0.0, 0.0), factor)
    try:
        return BRepBuilderAPI_Transform(shape, trsf, True).Shape()
    except Exception as exc:
        raise ValueError(f"{path}: OpenCASCADE could not scale the model to the unit: {exc}") from exc


def _transfer(reader, path: Path, face_type: type | None = None, expected_faces: int | None = None):
    """Translate the file's roots; fail (ValueError) if nothing, or not every face, came through.

    ``face_type``: the class of the file's face entities (STEP:
    ``StepShape_FaceSurface``); when given, the faces translated are counted
    against them, since OCC drops an entity it cannot translate (and the
    solid around it) with no more than a message.  (``isinstance``, not
    OCC's ``IsKind(name)``: that took 0.9 ms per entity.)  ``expected_faces``:
    that count, when already known (:func:`_scan_step`).
    """
    try:
        n = reader.TransferRoots()
    except Exception as exc:
        raise ValueError(f"{path}: OpenCASCADE could not translate the file: {exc}") from exc
    fails = _transfer_fails(reader)
    shape = reader.OneShape() if n and reader.NbShapes() else None
    if shape is None or shape.IsNull():
        raise ValueError(f"{path}: the file has no shapes (no surfaces) that OpenCASCADE can translate"
                         + (f"; {fails}" if fails else ""))
    if expected_faces is None and face_type is not None:
        model = reader.Model()
        expected_faces = sum(1 for i in range(1, model.NbEntities() + 1)
                             if isinstance(model.Value(i), face_type))
    if expected_faces is not None:
        expected = expected_faces
        faces = TopTools_IndexedMapOfShape()
        TopExp.MapShapes_s(shape, TopAbs_FACE, faces)
        if faces.Extent() < expected:
            raise ValueError(
                f"{path}: OpenCASCADE translated {faces.Extent()} of its {expected} faces"
                + (f"; {fails}" if fails else "")
            )
    return shape


class _Scan(NamedTuple):
    faces: int  # face entities (StepShape_FaceSurface)
    named: list  # (face entity, its name) for faces with a name
    styled: list  # styled items (StepVisual_StyledItem and subtypes)
    uncertainty: float | None = None  # the largest length uncertainty, in the file's unit


def _scan_step(model) -> _Scan:
    """One pass over a STEP model's entities: faces counted, named faces and styled items kept."""
    faces, named, styled, uncertainty = 0, [], [], None
    for i in range(1, model.NbEntities() + 1):
        e = model.Value(i)
        if isinstance(e, StepBasic_UncertaintyMeasureWithUnit):
            with contextlib.suppress(Exception):  # a non-length uncertainty (angles): skipped
                name = e.Name().ToCString().lower() if e.Name() is not None else ""
                value = float(e.ValueComponent())
                if "angle" not in name and "plane" not in name and value > 0:
                    uncertainty = max(uncertainty or 0.0, value)
        elif isinstance(e, StepShape_FaceSurface):
            faces += 1
            name = e.Name()
            if name is not None and name.Length():
                with contextlib.suppress(UnicodeDecodeError):  # a name that is not UTF-8: ignored
                    named.append((e, name.ToCString()))
        elif isinstance(e, StepVisual_StyledItem):
            styled.append(e)
    return _Scan(faces, named, styled, uncertainty)


def _face_tags(reader, scan: _Scan):
    """``tags_of(face) -> (name, colour) | None`` for the translated faces; None if the file has neither.

    Entities are mapped to shapes by the transfer process; faces are keyed
    without their location (all instances of a part share its tags).  A
    colour set on a solid, shell or compound goes to all its faces; faces
    are coloured last, and over-riding styled items after plain ones, so
    the most specific colour wins.
    """
    if not scan.named and not scan.styled:
        return None
    tp = reader.WS().TransferReader().TransientProcess()
    keys, tags = TopTools_IndexedMapOfShape(), []
    origin = TopLoc_Location()

    def shape_of(entity):
        try:
            shape = STEPConstruct.FindShape_s(tp, entity)
        except Exception:  # an entity OCC did not translate: no tag
            return None
        return None if shape is None or shape.IsNull() else shape

    def tags_in(shape):
        fmap = TopTools_IndexedMapOfShape()
        TopExp.MapShapes_s(shape, TopAbs_FACE, fmap)
        for i in range(1, fmap.Extent() + 1):
            k = keys.Add(fmap(i).Located(origin))
            if k > len(tags):
                tags.append(["", None])
            yield tags[k - 1]

    for entity, name in scan.named:
        shape = shape_of(entity)
        for tag in tags_in(shape) if shape is not None else ():
            tag[0] = name
    coloured = []
    for n, styled in enumerate(scan.styled):
        colour = _surface_colour(styled)
        if colour is None:
            continue
        try:
            item = styled.Item()  # None when the item is not a representation item (AP242)
        except Exception:
            continue
        shape = shape_of(item) if item is not None else None
        if shape is not None:
            rank = (int(shape.ShapeType()), isinstance(styled, StepVisual_OverRidingStyledItem), n)
            coloured.append((rank, shape, colour))
    for _, shape, colour in sorted(coloured, key=lambda c: c[0]):
        for tag in tags_in(shape):
            tag[1] = colour
    if not tags:
        return None

    def tags_of(face):
        k = keys.FindIndex(face.Located(origin))
        return tuple(tags[k - 1]) if k else None

    return tags_of


def _surface_colour(styled) -> tuple[float, float, float] | None:
    """The surface colour a styled item gives (the last fill-area colour, else rendering colour)."""
    fill = render = None
    for i in range(1, styled.NbStyles() + 1):
        assignment = styled.StylesValue(i)
        if assignment is None:
            continue
        for j in range(1, assignment.NbStyles() + 1):
            usage = assignment.StylesValue(j).Value()
            if not isinstance(usage, StepVisual_SurfaceStyleUsage) or usage.Style() is None:
                continue
            side = usage.Style()
            for k in range(1, side.NbStyles() + 1):
                element = side.StylesValue(k).Value()
                if isinstance(element, StepVisual_SurfaceStyleFillArea) and element.FillArea() is not None:
                    area = element.FillArea()
                    for m in range(1, area.NbFillStyles() + 1):
                        style = area.FillStylesValue(m).Value()
                        if isinstance(style, StepVisual_FillAreaStyleColour):
                            fill = _rgb(style.FillColour()) or fill
                elif isinstance(element, StepVisual_SurfaceStyleRendering):
                    render = _rgb(element.SurfaceColour()) or render
    return fill or render


def _rgb(colour) -> tuple[float, float, float] | None:
    """A STEP colour as the file's (r, g, b), clamped to [0, 1]; None if OCC does not know it."""
    if colour is None:
        return None
    if isinstance(colour, StepVisual_ColourRgb):
        rgb = (colour.Red(), colour.Green(), colour.Blue())
    else:  # e.g. DRAUGHTING_PRE_DEFINED_COLOUR('red')
        decoded = Quantity_Color()
        if not STEPConstruct_Styles.DecodeColor_s(colour, decoded):
            return None
        rgb = tuple(round(c, 9) for c in decoded.Values(Quantity_TOC_sRGB))  # 'red': 1, not 1 - 1e-16
    return tuple(min(1.0, max(0.0, float(c))) for c in rgb)


def _transfer_fails(reader, limit: int = 5) -> str:
    """The translator's failure messages, 'entity n (type): message' (at most ``limit``).

    ``n`` is the entity's rank in the file's model (OCC keeps no ``#`` labels).
    """
    found = []
    try:
        checks = reader.WS().TransferReader().TransientProcess().CheckList(False)
        model = reader.Model()
        checks.Start()
        while checks.More() and len(found) < limit:
            check, number = checks.Value(), checks.Number()
            for k in range(1, check.NbFails() + 1):
                kind = model.Value(number).DynamicType().Name() if number > 0 else ""
                label = f"entity {number} ({kind})" if number > 0 else "file"
                found.append(f"{label}: {check.CFail(k)}")
            checks.Next()
    except Exception:  # diagnostics only: never hide the real error behind this one
        return ""
    return "; ".join(found[:limit])


def write_step(brep: BRep, path, overwrite_input: bool = False, *, check: bool = True) -> Path:
    """Write a `BRep` to a STEP file, geometry taken from its current arrays.

    The topology is the BRep's (for a BRep read from a file: the source
    shape's, updated in place on a copy); tolerances are recomputed from the
    new geometry.  Lengths are written in ``brep.unit``, p-curves are kept
    in the file.  Face names and colours (``Face.name``, ``Face.colour``)
    are written too (face entity names, surface-colour styled items), so
    :func:`read_step` gives them back.

    Args:
        brep: the model.
        path: the file to write (its folder must exist).
        overwrite_input: allow writing over the file the BRep was read from
            (``brep.name``); refused otherwise.
        check: re-read the written file with OpenCASCADE before it appears
            and refuse it (ValueError, nothing written) when OCC calls it
            invalid (the message names the faces and OCC's statuses), when
            its face count differs from the model's, or, for a model read
            from a file, when a face's area changes by more than a factor
            10 or the solids' volume by more than a factor 2 against that
            file (``jaxmorph.io._write_checks``).  ``False`` writes anyway.

    Returns the written path.  Atomic: on any failure no file is left.
    """
    if not isinstance(brep, BRep):
        raise TypeError(f"brep must be a jaxmorph BRep, got {type(brep).__name__}")
    try:
        path = Path(os.fspath(path))
    except TypeError as exc:
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}") from exc
    unit = _check_unit(brep.unit, "brep.unit")
    if not overwrite_input and brep.name and same_file(path, brep.name):
        raise ValueError(
            f"{path}: this is the file the model was read from; pass overwrite_input=True to replace it"
        )
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (writing {path.name})")
    with _occ_errors(path, "building the model's shape"):
        shape, faces = _brep_to_occ(brep)
        prepare_for_step(shape)
    labels = [(occ, f.name, f.colour) for occ, f in zip(faces, brep.faces) if f.name or f.colour is not None]

    with atomic_output(path) as tmp, _quiet():
        if labels:
            _write_labelled_shape(shape, labels, tmp, unit, path)
        else:
            _write_shape(shape, tmp, unit, path)
        if check:
            source = brep.source.shape if brep.source is not None else None
            with _cascade_unit_mm():
                problems = written_problems(tmp, source, len(brep.faces), LENGTH_UNITS[unit].mm)
            if problems:
                raise ValueError(f"{path}: not written: " + "; ".join(problems)
                                 + " (write_step(..., check=False) writes it anyway)")
    return path


def _write_statics(unit: str) -> None:
    Interface_Static.SetCVal_s("write.step.unit", LENGTH_UNITS[unit].step)
    Interface_Static.SetIVal_s("write.surfacecurve.mode", 1)
    # The file's uncertainty: the largest tolerance (1).  STEP stores no
    # per-edge tolerance, so OCC's reader starts every edge at the file's
    # uncertainty and re-fits (BRepLib::SameParameter) the p-curves of any
    # edge whose measured deviation exceeds it.  That re-fit made things
    # worse: the default (0, the average) raised test_pipe.step's edge
    # tolerances by 10%, and with the least tolerance (-1) the wing-body's
    # junction p-curve on the body went from 3.5e-6 to 9.9e-6 off its edge
    # curve.  With the largest tolerance no p-curve is re-fitted; the reader
    # still sets each edge's tolerance from its own measurement.
    Interface_Static.SetIVal_s("write.precision.mode", 1)


def _write_shape(shape, tmp: str, unit: str, path: Path) -> None:
    STEPControl_Controller.Init_s()  # before any static: Init_s resets them
    _write_statics(unit)
    writer = STEPControl_Writer()
    writer.Model().SetLocalLengthUnit(LENGTH_UNITS[unit].mm)
    status = writer.Transfer(shape, STEPControl_AsIs)
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise ValueError(f"{path}: OpenCASCADE could not translate the model to STEP ({status.name})")
    status = writer.Write(tmp)
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise OSError(f"{path}: OpenCASCADE could not write the file ({status.name})")


def _write_labelled_shape(shape, labels, tmp: str, unit: str, path: Path) -> None:
    """Write with OCC's XCAF writer: ``labels`` = (face, name, colour) become face names and colours.

    The shape goes into an XCAF document as one (non-assembly) shape; each
    labelled face gets a sub-shape label with a ``TDataStd_Name`` and an
    ``XCAFDoc_ColorSurf`` colour (sRGB: written to the file as given).  A
    located shape is stored by XCAF as a reference to an unlocated
    prototype, whose faces are the located ones moved back.
    """
    STEPCAFControl_Controller.Init_s()  # before any static (it initialises STEPControl's too)
    _write_statics(unit)
    Interface_Static.SetIVal_s("write.stepcaf.subshapes.name", 1)
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    XCAFDoc_DocumentTool.SetLengthUnit_s(doc, LENGTH_UNITS[unit].mm / 1000.0)  # in metres
    shapes = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    colours = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())
    top = shapes.AddShape(shape, False)
    label, back = top, TopLoc_Location()
    if shapes.IsReference_s(top):
        label = TDF_Label()
        shapes.GetReferredShape_s(top, label)
        back = shape.Location().Inverted()
    for face, name, colour in labels:
        sub = shapes.AddSubShape(label, face.Moved(back))
        if sub.IsNull():
            raise ValueError(f"{path}: OpenCASCADE could not label a face of the model for STEP")
        if name:
            TDataStd_Name.Set_s(sub, TCollection_ExtendedString(name, True))  # UTF-8
        if colour is not None:
            colours.SetColor(sub, Quantity_Color(*colour, Quantity_TOC_sRGB), XCAFDoc_ColorSurf)
    writer = STEPCAFControl_Writer()
    writer.SetNameMode(True)
    writer.SetColorMode(True)
    writer.SetLayerMode(False)
    if not writer.Transfer(doc, STEPControl_AsIs):
        raise ValueError(f"{path}: OpenCASCADE could not translate the model to STEP")
    status = writer.Write(tmp)
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise OSError(f"{path}: OpenCASCADE could not write the file ({status.name})")
