r"""How an SU2 file stores its normal sensitivity: integrated over the node's dual area, or a density.

SU2's continuous adjoint (and the normal column of a discrete-adjoint run)
writes one number :math:`s_i` per wall vertex, ``Surface_Sensitivity``
(legacy name ``Sensitivity``).  The same column name carries two different
quantities, depending on which SU2 writer produced the file:

``"integrated"``
    :math:`s_i` is the derivative of F with respect to a displacement
    :math:`\alpha_i` of vertex i along the unit normal out of the flow,
    :math:`\delta F \approx \sum_i s_i \alpha_i`.  So
    :math:`dF/dx_i = s_i \hat n_i`.
``"density"``
    :math:`s_i` is that derivative per unit length (2-D) or area (3-D) of
    the wall.  Then :math:`dF/dx_i = s_i |N_i| \hat n_i`, with :math:`N_i` the
    vertex's median-dual normal: the sum of the area vectors of the node's
    pieces of its boundary elements.  Its length :math:`|N_i|` is what SU2
    calls the vertex area.  On a smooth wall it is half the two adjacent
    edges, but at a sharp trailing edge, where the two half-edge normals
    nearly cancel, it is much smaller.

What decides it (read in SU2's source, versions 3.2 to 8.x)
------------------------------------------------------------
* The solvers do not.  ``CAdjEulerSolver::Inviscid_Sensitivity`` (Euler
  walls) and ``CAdjNSSolver::Viscous_Sensitivity`` (Navier-Stokes and RANS,
  heat-flux and isothermal walls) both multiply the local shape-derivative
  density by the vertex area (``... * Area * scale * factor``).  Both
  accumulate ``Sens_Geo -= CSensitivity`` without a further area factor.
  The frozen-viscosity and turbulence-model keys change what the adjoint
  solves, not this storage.
* The writer does.
  - SU2 6 and earlier divide ``CSensitivity`` by the vertex area when they
    write a restart or solution file (``output_structure.cpp``, serial
    ``MergeSolution`` / parallel ``LoadLocalData_AdjFlow``).  Those files
    hold a density.  Their columns are named ``Conservative_1`` ... for the
    adjoint variables.
  - SU2 6's surface file (``surface_adjoint.csv``, columns ``"Point"``,
    ``"Sensitivity"``, ...) writes ``CSensitivity`` as it is: integrated.
  - SU2 7 and later (``CAdjFlowCompOutput::LoadSurfaceData``) write
    ``CSensitivity`` as it is in every file: integrated.  Their adjoint
    variables are named ``Adjoint_Density`` ....
* SU2_DOT reads the surface file and projects with the unit normal, no
  area: it expects the integrated value.
* The configuration tells the era: SU2 7 and later name the solver with
  ``SOLVER=``, SU2 6 and earlier with ``PHYSICAL_PROBLEM=``.

The two restarts the tests ship are the evidence (``tests/test_sensitivity_io.py``):

* NACA 0012, Euler, written by SU2 8 (``Adjoint_Density`` columns).  The
  plain sum of its ``Surface_Sensitivity`` is 0.726250.  SU2's regression
  value for the case is Sens_Geo = -0.726250.
* RAE 2822, RANS-SA with frozen viscosity, written by SU2 6 or earlier
  (``Conservative_1`` columns).  The plain sum is -23.93.  The sum of
  :math:`s_i |N_i|` is 0.212471.  SU2's regression value for
  ``contadj_rans_rae2822`` is Sens_Geo = -0.212470.  Chained through SU2's
  38 Hicks-Henne bumps, the density reading reproduces SU2's
  finite-difference drag gradient (correlation 0.993).  The integrated
  reading is 83 times too large and correlates at 0.71.

The name alone cannot tell the two apart, and a file that was converted or
trimmed (fewer columns, other names) loses the evidence in its header.  So
a normal-only file is never read on a guess.  The caller passes the run's
configuration (``config=``, decided here) or the storage itself
(``normal=``).
"""

from __future__ import annotations

import dataclasses
import os
import re
import warnings
from pathlib import Path

__all__ = ["SU2Convention", "read_su2_config", "su2_convention"]

NORMALS = ("integrated", "density")

# What a header says about the writer: (era, storage, evidence).
_V7 = ("SU2 >= 7", "integrated")
_V6_RESTART = ("SU2 <= 6 restart / solution file", "density")
_V6_SURFACE = ("SU2 <= 6 surface file", "integrated")


@dataclasses.dataclass(frozen=True)
class SU2Convention:
    """How a file's normal sensitivity is read, and why.

    Attributes:
        normal: ``"integrated"`` or ``"density"`` (module notes).
        writer: the SU2 writer the decision rests on, e.g. ``"SU2 >= 7"``,
            or ``"given"`` when the caller passed ``normal=``.
        reason: one sentence with the evidence (header columns, config keys).
    """

    normal: str
    writer: str
    reason: str


def read_su2_config(path) -> dict[str, str]:
    """The ``KEY= value`` pairs of an SU2 ``.cfg`` file (keys upper case, ``%`` comments dropped).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file has no ``KEY= value`` line at all (not an SU2 configuration).
    """
    path = Path(os.fspath(path))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such SU2 configuration file")
    keys: dict[str, str] = {}
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            text = line.split("%", 1)[0].strip()
            if "=" not in text:
                continue
            key, value = text.split("=", 1)
            key = key.strip().upper()
            if re.fullmatch(r"[A-Z0-9_]+", key):
                keys[key] = value.strip()
    if not keys:
        raise ValueError(f"{path}: no 'KEY= value' lines: not an SU2 configuration file")
    return keys


def _header_writer(names: list[str] | None) -> tuple[str, str, str] | None:
    """(era, storage, evidence) when the column names identify SU2's writer, else None."""
    if not names:
        return None
    lower = [n.strip().strip('"').lower() for n in names]
    adjoint = [n for n in names if n.strip().strip('"').lower().startswith("adjoint_")]
    if adjoint:
        return (*_V7, f"its columns are named as SU2 7 and later name them ({adjoint[0]!r})")
    if "conservative_1" in lower and "surface_sensitivity" in lower:
        return (*_V6_RESTART, "its columns are those of an SU2 6 (or earlier) restart ('Conservative_1', "
                "'Surface_Sensitivity'), whose writer divides each vertex's value by its area")
    if "sensitivity" in lower and "point" in lower:
        return (*_V6_SURFACE, "it is an SU2 6 (or earlier) surface_adjoint.csv ('Point', 'Sensitivity'), "
                "which stores each vertex's value as it is")
    return None


def _config_era(config: Path, keys: dict[str, str]) -> tuple[str, str]:
    if "SOLVER" in keys:
        return "SU2 >= 7", f"SOLVER= {keys['SOLVER']}"
    if "PHYSICAL_PROBLEM" in keys:
        return "SU2 <= 6", f"PHYSICAL_PROBLEM= {keys['PHYSICAL_PROBLEM']}"
    raise ValueError(
        f"{config}: neither SOLVER= (SU2 7 and later) nor PHYSICAL_PROBLEM= (SU2 6 and earlier) is set, "
        "so the configuration does not tell which SU2 wrote the sensitivity; pass normal='integrated' "
        "or normal='density' instead"
    )


def su2_convention(
    path, *, names: list[str] | None = None, config=None, normal: str | None = None,
    whole_mesh: bool = False,
) -> SU2Convention:
    """Decide how the normal sensitivity of one SU2 file is stored.

    Args:
        path: the sensitivity file (named in messages).
        names: its column names (None: no header).
        config: the SU2 ``.cfg`` of the adjoint run, or None.
        normal: ``"integrated"`` / ``"density"`` given by the caller (wins), or None.
        whole_mesh: the file has a row for every mesh node (a restart or
            volume solution, not a surface file).

    With ``config``, the file's own header decides when it names its writer
    (it is the more direct evidence; a config of the other era gives a
    warning), else the config's era: SU2 7 and later store the integrated
    value; SU2 6 stores a density in restart / solution files and the
    integrated value in its surface file.

    Raises:
        ValueError: neither ``config`` nor ``normal`` (the message says why
            the file alone cannot tell, and what its header suggests), an
            unknown ``normal``, a config without a solver key.
    """
    if normal is not None:
        if normal not in NORMALS:
            raise ValueError(f"normal must be one of {list(NORMALS)} or None, got {normal!r}")
        return SU2Convention(normal, "given", f"normal={normal!r} was passed")
    from_header = _header_writer(names)
    if config is None:
        hint = ""
        if from_header is not None:
            hint = f" (its header suggests normal={from_header[1]!r}: {from_header[2]})"
        raise ValueError(
            f"{path}: its only sensitivity is the normal one (Surface_Sensitivity), and SU2 stores that "
            "column in two ways under the same name: integrated over each node's dual area (SU2 7 and "
            "later, and SU2 6's surface_adjoint.csv) or as a density per unit area (SU2 6 and earlier "
            "restart / solution files); on a RANS wall the two differ by a factor of about 100 from node "
            "to node, and the file alone cannot prove which it is.  Pass config= (the SU2 .cfg of the "
            "adjoint run) or normal='integrated' / normal='density'" + hint
        )
    config = Path(os.fspath(config))
    keys = read_su2_config(config)
    era, key = _config_era(config, keys)
    by_config = _by_config(config, era, key, whole_mesh)
    if from_header is not None:
        file_era, storage, evidence = from_header
        if by_config.normal != storage:
            warnings.warn(
                f"{path}: {evidence}, but {config} is an {era} configuration ({key}), which would mean "
                f"{by_config.normal}; reading the file as its header says ({storage}); pass normal= to "
                "choose otherwise",
                UserWarning,
                stacklevel=3,
            )
        return SU2Convention(storage, file_era, f"{evidence}; config {config.name}: {key}")
    return by_config


def _by_config(config: Path, era: str, key: str, whole_mesh: bool) -> SU2Convention:
    """The storage that the config's SU2 version implies for a file whose header is silent."""
    if era == "SU2 >= 7":
        return SU2Convention("integrated", era, f"{config.name}: {key}: SU2 7 and later store the "
                             "integrated value in every file")
    if whole_mesh:
        return SU2Convention("density", "SU2 <= 6 restart / solution file",
                             f"{config.name}: {key}, and the file has a row for every mesh node: an SU2 6 "
                             "restart / solution file, which stores a density")
    return SU2Convention("integrated", "SU2 <= 6 surface file",
                         f"{config.name}: {key}, and the file has rows for wall nodes only: an SU2 6 "
                         "surface file, which stores the integrated value")
