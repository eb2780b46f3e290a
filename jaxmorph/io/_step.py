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

Writing is atomic: the file is written next to the target under a
temporary name and moved into place with ``os.replace``; a failure leaves
no file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from pathlib import Path
from typing import NamedTuple

from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
from OCP.gp import gp_Pnt, gp_Trsf
from OCP.IFSelect import IFSelect_ReturnStatus
from OCP.IGESControl import IGESControl_Controller, IGESControl_Reader
from OCP.Interface import Interface_Static
from OCP.Message import Message
from OCP.STEPControl import STEPControl_AsIs, STEPControl_Controller, STEPControl_Reader, STEPControl_Writer
from OCP.StepShape import StepShape_FaceSurface
from OCP.TColStd import TColStd_SequenceOfAsciiString
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopTools import TopTools_IndexedMapOfShape

from ..brep import BRep
from ._brep_occ import _brep_from_occ, brep_to_occ, prepare_for_step

__all__ = ["LENGTH_UNITS", "read_iges", "read_step", "write_step"]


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


def read_step(path, unit: str | None = None) -> BRep:
    """Read a STEP file into a `BRep` of NURBS faces (topology kept).

    Args:
        path: the ``.step`` / ``.stp`` file.
        unit: length unit of the result (``"mm"``, ``"m"``, ``"in"``,
            ``"ft"``, ... see ``LENGTH_UNITS``); None keeps the file's own.

    Every face becomes a clamped `NurbsSurface` (planes, quadrics, tori,
    revolved / extruded and offset surfaces are converted by OCC's
    ``BRepBuilderAPI_NurbsConvert``), every edge a 3-D `NurbsCurve` and
    every use of an edge by a face a p-curve; see :mod:`jaxmorph.io._brep_occ`
    for numbering and orientation conventions.  ``BRep.name`` holds the
    file's absolute path and ``BRep.unit`` the unit.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a STEP file, no surfaces in it, or geometry that
            cannot be converted (the message names the file and the entity).
    """
    path = _check_input(path)
    target = None if unit is None else _check_unit(unit)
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
        target = target or _file_unit(lengths, path, "STEP")
        reader.SetSystemLengthUnit(LENGTH_UNITS[target].mm)
        shape = _transfer(reader, path, face_type=StepShape_FaceSurface)
    with _occ_errors(path, "converting the model"):
        return _brep_from_occ(shape, target, str(path), stacklevel=3)


def read_iges(path, unit: str | None = None) -> BRep:
    """Read an IGES file into a `BRep`; as :func:`read_step`.

    IGES files often hold bare (trimmed) surfaces without shells: those
    become ``BRep.free_faces``.
    """
    path = _check_input(path)
    target = None if unit is None else _check_unit(unit)
    IGESControl_Controller.Init_s()
    reader = IGESControl_Reader()
    with _quiet(), _cascade_unit_mm():
        try:
            status = reader.ReadFile(str(path))
        except Exception as exc:
            raise ValueError(f"{path}: OpenCASCADE could not read the file: {exc}") from exc
        if status != IFSelect_ReturnStatus.IFSelect_RetDone:
            raise ValueError(f"{path}: not a readable IGES file (OpenCASCADE: {status.name})")
        unit_name = reader.IGESModel().GlobalSection().UnitName()
        names = [unit_name.ToCString()] if unit_name is not None else []
        target = target or _file_unit(names, path, "IGES")
        shape = _transfer(reader, path)
    if target != "mm":
        shape = _scaled(shape, 1.0 / LENGTH_UNITS[target].mm, path)
    with _occ_errors(path, "converting the model"):
        return _brep_from_occ(shape, target, str(path), stacklevel=3)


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


def _transfer(reader, path: Path, face_type: type | None = None):
    """Translate the file's roots; fail (ValueError) if nothing, or not every face, came through.

    ``face_type``: the class of the file's face entities (STEP:
    ``StepShape_FaceSurface``); when given, the faces translated are counted
    against them, since OCC drops an entity it cannot translate (and the
    solid around it) with no more than a message.  (``isinstance``, not
    OCC's ``IsKind(name)``: that took 0.9 ms per entity.)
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
    if face_type is not None:
        model = reader.Model()
        expected = sum(1 for i in range(1, model.NbEntities() + 1) if isinstance(model.Value(i), face_type))
        faces = TopTools_IndexedMapOfShape()
        TopExp.MapShapes_s(shape, TopAbs_FACE, faces)
        if faces.Extent() < expected:
            raise ValueError(
                f"{path}: OpenCASCADE translated {faces.Extent()} of its {expected} faces"
                + (f"; {fails}" if fails else "")
            )
    return shape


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


def _same_file(a: Path, b: str) -> bool:
    try:
        return a.exists() and Path(b).exists() and os.path.samefile(a, b)
    except OSError:
        return False


def write_step(brep: BRep, path, overwrite_input: bool = False) -> Path:
    """Write a `BRep` to a STEP file, geometry taken from its current arrays.

    The topology is the BRep's (for a BRep read from a file: the source
    shape's, updated in place on a copy); tolerances are recomputed from the
    new geometry.  Lengths are written in ``brep.unit``, p-curves are kept
    in the file.

    Args:
        brep: the model.
        path: the file to write (its folder must exist).
        overwrite_input: allow writing over the file the BRep was read from
            (``brep.name``); refused otherwise.

    Returns the written path.  Atomic: on any failure no file is left.
    """
    if not isinstance(brep, BRep):
        raise TypeError(f"brep must be a jaxmorph BRep, got {type(brep).__name__}")
    try:
        path = Path(os.fspath(path))
    except TypeError as exc:
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}") from exc
    unit = _check_unit(brep.unit, "brep.unit")
    if not overwrite_input and brep.name and _same_file(path, brep.name):
        raise ValueError(
            f"{path}: this is the file the model was read from; pass overwrite_input=True to replace it"
        )
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (writing {path.name})")
    with _occ_errors(path, "building the model's shape"):
        shape = brep_to_occ(brep)
        prepare_for_step(shape)

    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with _quiet():
            _write_shape(shape, tmp, unit, path)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def _write_shape(shape, tmp: str, unit: str, path: Path) -> None:
    STEPControl_Controller.Init_s()  # before any static: Init_s resets them
    Interface_Static.SetCVal_s("write.step.unit", LENGTH_UNITS[unit].step)
    Interface_Static.SetIVal_s("write.surfacecurve.mode", 1)
    # the file's uncertainty: the least tolerance (-1).  With the default
    # (0, the average) OCC's reader re-fitted edges of test_pipe.step and
    # raised their tolerances by 10%; with -1 it kept them.
    Interface_Static.SetIVal_s("write.precision.mode", -1)
    writer = STEPControl_Writer()
    writer.Model().SetLocalLengthUnit(LENGTH_UNITS[unit].mm)
    status = writer.Transfer(shape, STEPControl_AsIs)
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise ValueError(f"{path}: OpenCASCADE could not translate the model to STEP ({status.name})")
    status = writer.Write(tmp)
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise OSError(f"{path}: OpenCASCADE could not write the file ({status.name})")
