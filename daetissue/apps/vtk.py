"""VTK export of a run for ParaView: one ``.vtu`` (XML UnstructuredGrid, ASCII) per
output time and a ``.pvd`` collection that lists them with their times.

Each ``.vtu`` holds the nodes at their current positions (always 3 coordinates; z = 0
in 2D), one VTK_LINE cell per bar, point data ``displacement`` (from the reference)
and the nodal ``stress`` (9 components, 0 where undefined) with ``stress_defined``
(1/0, Appendix B), and cell data: every per-bar array of ``fields.npz`` (states,
length, tension, law fields) plus ``L_over_L0`` and ``l_over_L0`` (L/L0, l/L0) where
available.
Written by hand (no dependency); open the ``.pvd`` in ParaView.
"""

import io
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..analysis.fields import stress as nodal_stress
from ..results.rundir import load_run

VTK_LINE = 3


def _array(name, values, components=1, kind="Float64"):
    """One <DataArray>, ASCII, one tuple per line."""
    flat = np.asarray(values).reshape(-1, components)
    buf = io.StringIO()
    np.savetxt(buf, flat, fmt="%d" if kind.startswith(("Int", "UInt")) else "%.9g")
    name_attr = f" Name={quoteattr(name)}" if name else ""
    comps = f' NumberOfComponents="{components}"' if components > 1 else ""
    return (f'<DataArray type="{kind}"{name_attr}{comps} format="ascii">\n'
            f'{buf.getvalue().rstrip()}\n</DataArray>')


def vtu_text(points, bars, point_data, cell_data):
    """The XML text of one UnstructuredGrid of line cells."""
    n, m = len(points), len(bars)
    P = np.zeros((n, 3))
    P[:, :points.shape[1]] = points
    pd = "\n".join(_array(k, v, 1 if np.ndim(v) == 1 else np.shape(v)[1],
                          "UInt8" if np.asarray(v).dtype == np.uint8 else "Float64")
                   for k, v in point_data.items())
    cd = "\n".join(_array(k, v) for k, v in cell_data.items())
    return "\n".join([
        '<?xml version="1.0"?>',
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">',
        "<UnstructuredGrid>",
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{m}">',
        "<PointData>", pd, "</PointData>",
        "<CellData>", cd, "</CellData>",
        "<Points>", _array("", P, 3), "</Points>",
        "<Cells>",
        _array("connectivity", bars.ravel(), kind="Int64"),
        _array("offsets", 2 * np.arange(1, m + 1), kind="Int64"),
        _array("types", np.full(m, VTK_LINE), kind="UInt8"),
        "</Cells>",
        "</Piece>", "</UnstructuredGrid>", "</VTKFile>", ""])


def export_vtk(path, out=None, every=1, stress=True):
    """Write ``<name>_<k>.vtu`` for every ``every``-th output and ``<name>.pvd`` into
    ``out`` (default RUN_DIR/vtk).  Returns (pvd path, number of .vtu files)."""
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
        u = np.zeros((len(x), 3))
        u[:, :run.dim] = x - run.X
        point_data = {"displacement": u}
        if stress and "tension" in run.arrays:
            sigma, bad = nodal_stress(run, k)
            full = np.zeros((len(x), 3, 3))
            full[:, :run.dim, :run.dim] = np.where(bad[:, None, None], 0.0, sigma)
            point_data["stress"] = full.reshape(-1, 9)
            point_data["stress_defined"] = (~bad).astype(np.uint8)
        cell_data = {f.replace("/", "_over_"): run.bar_field(f)[k] for f in fields}
        file = f"{name}_{k:05d}.vtu"
        (out / file).write_text(vtu_text(x, run.bars, point_data, cell_data))
        entries.append(f'<DataSet timestep="{run.t[k]:.17g}" group="" part="0" '
                       f'file={quoteattr(file)}/>')
    pvd = out / f"{name}.pvd"
    pvd.write_text("\n".join(['<?xml version="1.0"?>',
                              '<VTKFile type="Collection" version="0.1" '
                              'byte_order="LittleEndian">', "<Collection>", *entries,
                              "</Collection>", "</VTKFile>", ""]))
    return pvd, len(entries)
