"""VTK export of a run for ParaView: one ``.vtu`` (XML UnstructuredGrid) per output time
and a ``.pvd`` collection that lists them with their times.

Each ``.vtu`` holds the nodes at their current positions (always 3 coordinates; z = 0
in 2D), one VTK_LINE cell per bar, point data ``displacement`` (from the reference)
and the nodal ``stress`` (9 components, 0 where undefined) with ``stress_defined``
(1/0, Appendix B), and cell data: every per-bar array of ``fields.npz`` (states,
length, tension, law fields) plus ``L_over_L0`` and ``l_over_L0`` (L/L0, l/L0) where
available.

A remodelling run (``alive`` in ``fields.npz``, issue 13) has its own connectivity in
every frame: the cells of a ``.vtu`` are the bars alive at its time (so a frame's
cell data hold no NaN of absent bars), the nodal stress is fitted to those bars, and
the cell data ``bar`` (Int64) gives each cell's row in ``fields.npz``'s ``bars``, so
that a bar can be followed from frame to frame (ParaView: threshold or select on it).

Arrays are written inline in VTK's ``binary`` format, zlib-compressed
(``compressor="vtkZLibDataCompressor"``, ``header_type="UInt64"``, little-endian): the
raw bytes are cut into blocks of :data:`BLOCK` bytes, each block compressed, and the
header ``[blocks, block size, size of the last partial block (0 if full), compressed
size of each block]`` (UInt64) base64-encoded apart from the concatenated compressed
blocks, as VTK's own writer does.  ``fmt="ascii"`` writes plain text instead (for
reading by eye).  Written by hand (no dependency); open the ``.pvd`` in ParaView.
"""

import base64
import io
from pathlib import Path
from xml.sax.saxutils import quoteattr
import zlib

import numpy as np

from ..analysis.fields import stress as nodal_stress, triangles
from ..errors import DaetissueError
from ..results.rundir import load_run
from ..options import VTK_FORMATS

VTK_LINE = 3
FORMATS = VTK_FORMATS
BLOCK = 1 << 15           # uncompressed bytes per compressed block (VTK's default)
# zlib level: at 10,000 cells level 1 wrote a frame in a quarter of level 6's time for
# 1% more bytes (studies/vtk_frames.py --simulate)
LEVEL = 1
_TYPES = {"Float64": "<f8", "Int64": "<i8", "UInt8": "u1", "UInt64": "<u8"}


def encode_binary(values: np.ndarray, kind: str = "Float64") -> str:
    """The text of a compressed inline ``binary`` DataArray: base64 of the UInt64 block
    header, then base64 of the zlib-compressed blocks of the little-endian bytes."""
    raw = np.ascontiguousarray(values, dtype=_TYPES[kind]).tobytes()
    blocks = [zlib.compress(raw[i:i + BLOCK], LEVEL) for i in range(0, len(raw), BLOCK)]
    last = len(raw) % BLOCK
    header = np.array([len(blocks), BLOCK, last, *map(len, blocks)], dtype="<u8")
    return (base64.b64encode(header.tobytes()) + base64.b64encode(b"".join(blocks))
            ).decode("ascii")


def _array(name, values, components=1, kind="Float64", fmt="binary"):
    """One <DataArray> of ``values`` (tuples of ``components``)."""
    flat = np.asarray(values).reshape(-1, components)
    name_attr = f" Name={quoteattr(name)}" if name else ""
    comps = f' NumberOfComponents="{components}"' if components > 1 else ""
    if fmt == "ascii":
        buf = io.StringIO()
        np.savetxt(buf, flat, fmt="%d" if kind.startswith(("Int", "UInt")) else "%.9g")
        text = buf.getvalue().rstrip()
    else:
        text = encode_binary(flat, kind)
    return (f'<DataArray type="{kind}"{name_attr}{comps} format="{fmt}">\n'
            f'{text}\n</DataArray>')


def vtu_text(points: np.ndarray, bars: np.ndarray, point_data: dict, cell_data: dict,
             fmt: str = "binary") -> str:
    """The XML text of one UnstructuredGrid of line cells.

    Parameters
    ----------
    points : (nodes, dim) array
        Node positions (length units); z = 0 is added in 2D.
    bars : (bars, 2) int array
        Node pairs, one VTK_LINE cell each.
    point_data, cell_data : dict of name -> array
        Per-node arrays (a 2D array is one tuple per node; ``uint8`` stays UInt8) and
        per-bar arrays (one value per bar; an integer array is written as Int64).
    fmt : {"binary", "ascii"}
        Compressed inline binary (the default) or plain text.

    Returns
    -------
    str
        The whole ``.vtu`` file.
    """
    n, m = len(points), len(bars)
    P = np.zeros((n, 3))
    P[:, :points.shape[1]] = points
    pd = "\n".join(_array(k, v, 1 if np.ndim(v) == 1 else np.shape(v)[1],
                          "UInt8" if np.asarray(v).dtype == np.uint8 else "Float64", fmt)
                   for k, v in point_data.items())
    cd = "\n".join(_array(k, v, kind="Int64" if np.asarray(v).dtype.kind in "iu"
                           else "Float64", fmt=fmt) for k, v in cell_data.items())
    compressor = ' compressor="vtkZLibDataCompressor"' if fmt == "binary" else ""
    return "\n".join([
        '<?xml version="1.0"?>',
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
        f'header_type="UInt64"{compressor}>',
        "<UnstructuredGrid>",
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{m}">',
        "<PointData>", pd, "</PointData>",
        "<CellData>", cd, "</CellData>",
        "<Points>", _array("Points", P, 3, fmt=fmt), "</Points>",
        "<Cells>",
        _array("connectivity", np.asarray(bars).ravel(), kind="Int64", fmt=fmt),
        _array("offsets", 2 * np.arange(1, m + 1), kind="Int64", fmt=fmt),
        _array("types", np.full(m, VTK_LINE), kind="UInt8", fmt=fmt),
        "</Cells>",
        "</Piece>", "</UnstructuredGrid>", "</VTKFile>", ""])


def export_vtk(path: Path, out: Path | None = None, every: int = 1, stress: bool = True,
               fmt: str = "binary") -> tuple[Path, int]:
    """Write ``<name>_<k>.vtu`` for every ``every``-th output (and the last) and
    ``<name>.pvd`` into ``out``.

    Parameters
    ----------
    path : Path
        Run directory.
    out : Path, optional
        Directory of the files (default ``RUN_DIR/vtk``).
    every : int
        Write every ``every``-th output time.
    stress : bool
        Include the nodal stress (Appendix B) as point data.
    fmt : {"binary", "ascii"}
        See :func:`vtu_text`.

    Returns
    -------
    (Path, int)
        The ``.pvd`` file and the number of ``.vtu`` files.
    """
    if fmt not in FORMATS:
        raise DaetissueError(f"export-vtk: format {fmt!r}: must be 'binary' or 'ascii'")
    run = load_run(path)
    out = Path(out) if out is not None else run.path / "vtk"
    out.mkdir(parents=True, exist_ok=True)
    name = run.path.name or "run"
    idx = list(range(0, len(run.t), max(int(every), 1)))
    if idx[-1] != len(run.t) - 1:
        idx.append(len(run.t) - 1)
    fields = run.bar_fields()
    entries = []
    for k in idx:
        x = run.x[k]
        # a 2D network without a triangle (one bar, a chain) has no cell, so no node a
        # stress (Appendix B): written as undefined everywhere
        cellless = run.dim == 2 and not len(triangles(run, k))
        u = np.zeros((len(x), 3))
        u[:, :run.dim] = x - run.X
        point_data = {"displacement": u}
        if stress and "tension" in run.arrays:
            sigma, bad = ((np.zeros((len(x), run.dim, run.dim)), np.ones(len(x), bool))
                          if cellless else nodal_stress(run, k))
            full = np.zeros((len(x), 3, 3))
            full[:, :run.dim, :run.dim] = np.where(bad[:, None, None], 0.0, sigma)
            point_data["stress"] = full.reshape(-1, 9)
            point_data["stress_defined"] = (~bad).astype(np.uint8)
        cell_data = {f.replace("/", "_over_"): run.bar_field(f)[k] for f in fields}
        bars = run.bars
        if run.alive is not None:           # this frame's network: the alive bars
            alive = run.alive[k]
            cell_data = {f: v[alive] for f, v in cell_data.items()}
            cell_data["bar"] = np.flatnonzero(alive)
            bars = run.bars[alive]
        file = f"{name}_{k:05d}.vtu"
        (out / file).write_text(vtu_text(x, bars, point_data, cell_data, fmt))
        entries.append(f'<DataSet timestep="{run.t[k]:.17g}" group="" part="0" '
                       f'file={quoteattr(file)}/>')
    pvd = out / f"{name}.pvd"
    pvd.write_text("\n".join(['<?xml version="1.0"?>',
                              '<VTKFile type="Collection" version="0.1" '
                              'byte_order="LittleEndian">', "<Collection>", *entries,
                              "</Collection>", "</VTKFile>", ""]))
    return pvd, len(entries)
