r"""Adjoint sensitivities on wall nodes: SU2 files and plain arrays.

An adjoint solver gives the derivative of an objective F with respect to the
wall node coordinates.  Every reader here returns it as a pair
``(indices, dFdx)``: ``indices`` are 0-based node numbers of the mesh (the
node numbers of the ``.su2`` file, which is what SU2 calls ``PointID``) of the
chosen wall marker(s), sorted as `Mesh.marker_nodes` sorts them, and
``dFdx`` is an (n, dim) float64 array defined so that

.. math::  \delta F \approx \sum_i \frac{dF}{dx_i} \cdot \delta x_i

for a small displacement :math:`\delta x_i` of the wall nodes.  That is the
vector `jaxmorph.design` chains through ``jax.vjp`` into dF/db.

Readers
-------
* :func:`read_su2_sensitivity`: SU2 output.

  - CSV with named columns: the v7+ surface file ``surface_adjoint.csv``
    (``PointID``, ``x``, ``y``, [``z``], ``Sensitivity_x/y/z``,
    ``Surface_Sensitivity``), restart / solution CSVs (one row per mesh node,
    old quoted headers, rows that may end in a trailing comma) and the legacy
    (v4-v6) surface CSV (``"Point","Sensitivity",...,"x_coord","y_coord"``,
    optionally ``x_Sens``, ``y_Sens``, after a ``SENS_AOA=`` line).  Column
    names are matched without regard to case or quotes.
  - ``surface_sensitivity.dat`` (SU2_DOT's ``DV_SENS_FILENAME``): rows of
    ``x y [z] dJ/dx dJ/dy [dJ/dz]``, whitespace separated, with or without a
    Tecplot-like header (``TITLE=``, ``VARIABLES=``, ``ZONE``).  In 2-D SU2
    writes four columns; six columns with z = 0 are accepted too.

* :func:`read_sensitivity`: plain arrays, ``.npy`` (an (n, 2 dim) array of
  coordinates then components), ``.npz`` (``dFdx`` with ``indices`` and/or
  ``points``) and text/CSV with ``x y [z]`` and the components;
  :func:`write_sensitivity` writes them.

Matching rows to nodes
----------------------
With a ``PointID`` (or legacy ``Point``) column, a row belongs to that mesh
node; when the row also has coordinates they must lie within ``tolerance``
of the node (a check that the file belongs to this mesh).  Without one, each
row is matched to the nearest mesh node, which must be within ``tolerance``
and at most half as far as the second-nearest node (coincident nodes, or
rounded coordinates between near-wall RANS nodes, are refused rather than
guessed).  Rows of other markers or of volume nodes are
ignored; every wall node must get exactly one row.  Missing wall nodes,
duplicate rows, rows that match no node, NaNs, non-numeric entries and
missing columns raise ``ValueError`` naming the file and the line / column.
The default tolerance is 1e-7 times the diagonal of the mesh's bounding box.

SU2's ``Surface_Sensitivity``: storage and sign
-----------------------------------------------
``Surface_Sensitivity`` (legacy name ``Sensitivity``) is a *normal*
sensitivity, one number :math:`s_i` per wall node.  It is the derivative of
F with respect to a displacement :math:`\alpha_i = \hat n_i\cdot\delta x_i`
of node i along the unit normal :math:`\hat n_i` pointing **out of the flow
domain** (into the body for an airfoil or a wing).  So a positive
:math:`s_i` means F grows when the wall at node i moves into the body.

SU2 stores it in two ways under the same column name, decided by the SU2
writer and not by the solver (the evidence, from SU2's source and from the
two restarts in the tests, is in the notes of ``_su2_convention.py``):

* ``normal="integrated"``: :math:`dF/dx_i = s_i \hat n_i`.  The value
  already carries the node's share of the wall length / area.  SU2 7 and
  later write this in every file, and so does SU2 6's ``surface_adjoint.csv``.
* ``normal="density"``: :math:`dF/dx_i = s_i |N_i| \hat n_i`, a value per
  unit length / area.  :math:`|N_i|` is the length of the node's median-dual
  normal, which SU2 calls the vertex area.  SU2 6 and earlier write this in
  restart and solution files.

A file read through its normal column therefore needs ``config=`` (the
run's ``.cfg``, from which `su2_convention` decides) or ``normal=``.  With
neither, the reader raises a ``ValueError`` that says why; it never guesses.

Where the sign comes from: SU2 stores at every boundary vertex a normal whose
length is the vertex's dual area and which points *into* the flow domain.
SU2_DOT (``SetProjection_FD``) turns the surface file into a design gradient
as ``sum(Sensitivity * dalpha)`` with ``dalpha = -(Normal/|Normal|) . dx``,
which is exactly the integrated formula above.  The discrete adjoint's
``Surface_Sensitivity`` is its nodal derivative projected on the same unit
normal (integrated).  Its ``Sensitivity_x/y/z`` columns are dF/dx itself.

A continuous-adjoint file also has ``Sensitivity_x/y`` columns, all zero
(SU2 fills them only in discrete-adjoint runs).  ``field="auto"`` therefore
uses the vector columns only where they are not all zero on the wall, and
falls back to ``Surface_Sensitivity`` otherwise.  The vector built from a
normal sensitivity has no tangential part: to first order, a tangential
motion of the wall nodes does not change the shape.

:func:`wall_normals` gives the unit normals out of the flow domain and the
node lengths / areas (half the adjacent edges), which weight wall norms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._files import atomic_output, path_first
from ._sensitivity_rows import (
    as_path,
    check_choice,
    column_roles,
    match_rows,
    match_tolerance,
    parse_columns,
    read_positional,
    read_table,
    vector_2d,
)
from ._su2_convention import NORMALS, read_su2_config, su2_convention
from ._wall_normals import as_mesh, marker_names, vertex_normals, wall_nodes

__all__ = ["read_sensitivity", "read_su2_sensitivity", "write_sensitivity"]

_SHOWN = {"point_id": "PointID", "x": "x", "y": "y", "z": "z", "normal": "Surface_Sensitivity",
          "vx": "Sensitivity_x", "vy": "Sensitivity_y", "vz": "Sensitivity_z"}
_FIELDS = ("auto", "vector", "normal")
_MATCHES = ("auto", "point_id", "coordinates")


# ---------------------------------------------------------------- SU2


def read_su2_sensitivity(
    path,
    mesh,
    marker,
    *,
    config=None,
    normal: str | None = None,
    tolerance: float | None = None,
    field: str = "auto",
    match: str = "auto",
    return_convention: bool = False,
):
    r"""Read an SU2 adjoint file as wall-node indices and dF/dx.

    Args:
        path: ``surface_adjoint.csv`` (v7+ or legacy), a restart / solution
            CSV (or an ASCII restart with a named header), or
            ``surface_sensitivity.dat`` (``x y [z] dJ/dx dJ/dy [dJ/dz]``).
        mesh: the `Mesh` the file was computed on, or the path of its mesh
            file (``.su2``, or any `read_mesh` format).
        marker: the wall marker name, or a list of names.
        config: the SU2 ``.cfg`` of the adjoint run (path).  Needed, or
            ``normal``, when the file's dF/dx comes from its normal column:
            SU2 stores that column integrated over each node's dual area or
            as a density depending on the writer (`su2_convention` and the
            module notes of ``_su2_convention.py``).  With a config, the
            file's header decides when it names its writer, else the
            config's SU2 version (``SOLVER=``: 7 and later,
            ``PHYSICAL_PROBLEM=``: 6 and earlier).
        normal: ``"integrated"`` (:math:`dF/dx_i = s_i \hat n_i`) or
            ``"density"`` (:math:`dF/dx_i = s_i |N_i| \hat n_i`, with
            :math:`|N_i|` the vertex's dual length / area): the same choice
            made explicitly; it wins over ``config``.
        tolerance: largest distance between a row's coordinates and its mesh
            node; default 1e-7 times the mesh's bounding-box diagonal.
        field: which columns give dF/dx.  ``"vector"``: ``Sensitivity_x/y/z``
            (or ``dJ/dx ...``, legacy ``x_Sens ...``), taken as dF/dx as is.
            ``"normal"``: ``Surface_Sensitivity`` (legacy ``Sensitivity``)
            :math:`s_i` along the unit wall normal :math:`\hat n_i`
            pointing **out of the flow domain** (into the body), stored as
            ``config`` / ``normal`` say.  ``"auto"``
            (default): the vector columns where they exist and are not all
            zero on the wall, else the normal column (continuous-adjoint
            files carry all-zero ``Sensitivity_x/y``).
        match: ``"point_id"`` (by the ``PointID`` / ``Point`` column; the
            coordinates, if present, are checked against the mesh),
            ``"coordinates"`` (nearest mesh node within ``tolerance``) or
            ``"auto"`` (``PointID`` when the file has it).
        return_convention: also return the `SU2Convention` used for the
            normal column (None when the vector columns were read).

    Returns:
        ``(indices, dFdx)``: the (n,) node numbers of the marker(s), sorted
        as `Mesh.marker_nodes` gives them, and (n, dim) float64 dF/dx with
        :math:`\delta F \approx \sum_i dF/dx_i \cdot \delta x_i`;
        ``(indices, dFdx, convention)`` with ``return_convention=True``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: a missing column (the message lists the file's), a row
            that matches no node or a node that has no row, duplicate rows,
            NaN or non-numeric entries (file, line and column are named),
            ``field="vector"`` on a file whose vector columns are all zero
            while its normal column is not, unknown ``field`` / ``match`` /
            ``normal``, or a normal sensitivity read with neither ``config``
            nor ``normal`` (the message says why the file cannot tell).
    """
    path = as_path(path, "path")
    check_choice(field, _FIELDS, "field")
    check_choice(match, _MATCHES, "match")
    if normal is not None:
        check_choice(normal, NORMALS, "normal")
    if config is not None:
        read_su2_config(config)  # a missing or empty configuration is named even for a vector file
    mesh = as_mesh(mesh)
    names = marker_names(mesh, marker)
    nodes = wall_nodes(mesh, names)
    tolerance = match_tolerance(mesh, tolerance)
    dim = mesh.dim
    table = read_table(path)
    roles = column_roles(table.names) if table.names else {}
    named = table.names is not None and bool({"normal", "vx", "vy", "point_id"} & set(roles))
    if not named:
        found = read_positional(table, mesh, nodes, tolerance, match, "surface_sensitivity.dat")
        return (*found, None) if return_convention else found

    def need(role_list, why):
        absent = [r for r in role_list if r not in roles]
        if absent:
            raise ValueError(f"{path}: no {_SHOWN[absent[0]]!r} column ({why}); the file has {table.names}")

    coord_roles = ["x", "y", "z"][:dim]
    vec_roles = ["vx", "vy", "vz"][:dim]
    if match == "point_id":
        need(["point_id"], "match='point_id'")
    if match == "coordinates" or "point_id" not in roles:
        need(coord_roles, "rows are matched to nodes by coordinates when there is no PointID")
    if field == "vector":
        need(vec_roles, "field='vector'")
    if field == "normal":
        need(["normal"], "field='normal'")
    has_vector = all(r in roles for r in vec_roles)
    if field == "auto" and not has_vector and "normal" not in roles:
        axes = "/".join("xyz"[:dim])
        legacy = "/".join(a + "_Sens" for a in "xyz"[:dim])
        raise ValueError(
            f"{path}: no sensitivity columns: expected Sensitivity_{axes} or Surface_Sensitivity "
            f"(legacy: {legacy} or Sensitivity); the file has {table.names}"
        )

    wanted = [r for r in ["point_id", *coord_roles, "normal", *vec_roles] if r in roles]
    if dim == 2 and "vz" in roles and has_vector:
        wanted.append("vz")
    data = parse_columns(table, [roles[r] for r in wanted], [table.names[roles[r]] for r in wanted])
    column = {r: data[:, i] for i, r in enumerate(wanted)}
    by_id = "point_id" in column and match != "coordinates"
    coords = None
    if all(r in column for r in coord_roles):
        coords = np.column_stack([column[r] for r in coord_roles])
    rows = match_rows(
        path, table.numbers, mesh, nodes, tolerance, column["point_id"] if by_id else None, coords
    )

    vector = np.column_stack([column[r][rows] for r in vec_roles]) if has_vector else None
    if vector is not None and dim == 2 and "vz" in column:
        vector = vector_2d(path, np.column_stack([vector, column["vz"][rows]]), table.numbers[rows],
                            table.names[roles["vz"]])
    s_normal = column["normal"][rows] if "normal" in column else None
    use_vector = field == "vector" or (
        field == "auto" and vector is not None and (s_normal is None or np.any(vector != 0))
    )
    if use_vector:
        if field == "vector" and s_normal is not None and not np.any(vector) and np.any(s_normal):
            raise ValueError(
                f"{path}: the vector sensitivity columns are all zero on the wall but "
                f"{table.names[roles['normal']]!r} is not (a continuous-adjoint file); use field='normal' "
                "or 'auto'"
            )
        vector = np.ascontiguousarray(vector, dtype=np.float64)
        return (nodes, vector, None) if return_convention else (nodes, vector)
    convention = su2_convention(path, names=table.names, config=config, normal=normal,
                                whole_mesh=len(table.lines) >= len(mesh.points))
    _, vertex, _ = vertex_normals(mesh, names)  # the same sorted nodes
    length = np.linalg.norm(vertex, axis=1)
    factor = length if convention.normal == "density" else np.ones_like(length)
    dFdx = (s_normal * factor / length)[:, None] * vertex
    return (nodes, dFdx, convention) if return_convention else (nodes, dFdx)


# ---------------------------------------------------------------- plain arrays


def read_sensitivity(path, mesh, marker, *, tolerance: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read dF/dx from plain arrays, matched to the wall nodes like `read_su2_sensitivity`.

    Args:
        path: ``.npy``: an (n, 2 dim) array, coordinates then dF/dx
            components per row.  ``.npz``: ``dFdx`` (n, dim) with ``indices``
            (n,) mesh node numbers and/or ``points`` (n, dim) coordinates
            (both: the points are checked against the nodes).  Anything else
            is read as text (CSV or whitespace, optional header lines):
            columns ``x y [z]`` and the dim components.  On a 2-D mesh three
            coordinates and components are accepted when z and the z
            component are 0.
        mesh: a `Mesh` or the path of a mesh file.
        marker: a marker name or a list of names.
        tolerance: largest distance from a row to its node (default 1e-7 times
            the mesh's bounding-box diagonal).

    Returns:
        ``(indices, dFdx)`` as `read_su2_sensitivity`: the marker's sorted
        node numbers and the (n, dim) float64 dF/dx there.

    Raises:
        ValueError: wrong shapes or keys (named), NaNs, rows that match no
            node, wall nodes without a row, duplicate rows.
    """
    path = as_path(path, "path")
    mesh = as_mesh(mesh)
    names = marker_names(mesh, marker)
    nodes = wall_nodes(mesh, names)
    tolerance = match_tolerance(mesh, tolerance)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".npz"):
        return read_positional(read_table(path), mesh, nodes, tolerance, "coordinates", "sensitivity")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    dim = mesh.dim
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable NumPy {suffix} file ({type(exc).__name__}: {exc})") from exc
    if suffix == ".npy":
        array = np.asarray(loaded, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] not in (2 * dim, 6):
            raise ValueError(
                f"{path}: expected an (n, {2 * dim}) array (coordinates then dF/dx components), "
                f"got shape {array.shape}"
            )
        half = array.shape[1] // 2
        points, values, ids = array[:, :half], array[:, half:], None
    else:
        with loaded:
            keys = set(loaded.files)
            if "dFdx" not in keys or not keys & {"indices", "points"}:
                raise ValueError(
                    f"{path}: an .npz sensitivity needs 'dFdx' and 'indices' and/or 'points', "
                    f"has {sorted(keys)}"
                )
            values = np.asarray(loaded["dFdx"], dtype=np.float64)
            points = np.asarray(loaded["points"], dtype=np.float64) if "points" in keys else None
            ids = np.asarray(loaded["indices"]) if "indices" in keys else None
        if values.ndim != 2 or values.shape[1] not in (dim, 3):
            raise ValueError(f"{path}: 'dFdx' must have shape (n, {dim}), got {values.shape}")
        if points is not None and (points.ndim != 2 or points.shape != (len(values), values.shape[1])):
            raise ValueError(f"{path}: 'points' must have shape {values.shape}, got {points.shape}")
        if ids is not None:
            if ids.shape != (len(values),) or not np.issubdtype(ids.dtype, np.integer):
                raise ValueError(
                    f"{path}: 'indices' must be ({len(values)},) integers, got {ids.dtype} {ids.shape}"
                )
            ids = ids.astype(np.float64)
    numbers = np.arange(1, len(values) + 1)  # "line" = row number (1-based) for arrays
    labels = ["points", "dFdx"]
    for label, block in zip(labels, (points, values)):
        if block is not None and not np.all(np.isfinite(block)):
            row, col = np.argwhere(~np.isfinite(block))[0]
            raise ValueError(f"{path}: row {row + 1} of {label!r} (component {col}) is {block[row, col]}")
    if points is not None and points.shape[1] > dim:
        points = vector_2d(path, points, numbers, "z")
    rows = match_rows(path, numbers, mesh, nodes, tolerance, ids, points)
    values = values[rows]
    if values.shape[1] > dim:
        values = vector_2d(path, values, numbers[rows], "the z component of dFdx")
    return nodes, np.ascontiguousarray(values)


def write_sensitivity(sensitivity, path, *old, indices=None) -> Path:
    """Write dF/dx at points (and node indices) as ``.npz``, ``.npy`` or ``.csv``, atomically.

    Args:
        sensitivity: the ``(points, dFdx)`` pair: (n, dim) node coordinates,
            dim 2 or 3, and the (n, dim) sensitivities there.
        path: ``.npz`` (keys ``points``, ``dFdx`` and, when given,
            ``indices``), ``.npy`` (one (n, 2 dim) array: coordinates then
            components; ``indices`` are not stored) or ``.csv`` (header
            ``x,y[,z],dFdx_x,dFdx_y[,dFdx_z]``, 17 significant digits).
        indices: optional (n,) mesh node numbers (``.npz`` only).

    The order before this one, ``write_sensitivity(path, points, dFdx)``,
    still works for one release (a DeprecationWarning).

    Returns the written path; what it writes, `read_sensitivity` reads back.
    """
    if path_first("write_sensitivity", sensitivity, "(points, dFdx), path"):
        if len(old) != 1:
            raise TypeError(f"write_sensitivity(path, points, dFdx): {2 + len(old)} positional arguments")
        sensitivity, path = (path, old[0]), sensitivity
    elif old:
        raise TypeError(f"write_sensitivity(sensitivity, path): {2 + len(old)} positional arguments "
                        "(indices is a keyword)")
    if not (isinstance(sensitivity, tuple) and len(sensitivity) == 2):
        raise TypeError(f"sensitivity must be a (points, dFdx) pair, got {type(sensitivity).__name__}")
    points, dFdx = sensitivity
    path = as_path(path, "path")
    points = np.asarray(points, dtype=np.float64)
    dFdx = np.asarray(dFdx, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (n, 2) or (n, 3), got {points.shape}")
    if dFdx.shape != points.shape:
        raise ValueError(f"dFdx must have the shape of points {points.shape}, got {dFdx.shape}")
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".npy", ".csv"):
        raise ValueError(f"{path}: write_sensitivity writes .npz, .npy or .csv, got {path.suffix!r}")
    if indices is not None:
        indices = np.asarray(indices)
        if indices.shape != (len(points),) or not np.issubdtype(indices.dtype, np.integer):
            raise ValueError(
                f"indices must be ({len(points)},) integers, got {indices.dtype} {indices.shape}"
            )
        if suffix != ".npz":
            raise ValueError(f"{path}: indices are stored in .npz files only")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (writing {path.name})")
    with atomic_output(path, suffix=suffix) as tmp:
        if suffix == ".npz":
            arrays = {"points": points, "dFdx": dFdx}
            if indices is not None:
                arrays["indices"] = indices.astype(np.int64)
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
        elif suffix == ".npy":
            with open(tmp, "wb") as f:
                np.save(f, np.column_stack([points, dFdx]))
        else:
            axes = "xyz"[: points.shape[1]]
            header = ",".join([*axes, *(f"dFdx_{a}" for a in axes)])
            np.savetxt(tmp, np.column_stack([points, dFdx]), fmt="%.17g", delimiter=",", header=header,
                       comments="")
    return path
