"""Pictures of a run (matplotlib, object-oriented :class:`~matplotlib.figure.Figure` API).

* :func:`series_figure`  -- force and applied strain against time;
* :func:`tissue_figure`  -- the tissue at one output time: bars coloured by a per-bar
  field (or cells coloured by a nodal stress component), with a colour bar and the
  cell boundaries (Voronoi or barycentric, 2D);
* :func:`write_gif`      -- the same picture over the run, as an animated GIF
  (matplotlib's PillowWriter), colour scale fixed over the run;
* :func:`plot_run`       -- what ``daetissue plot RUN_DIR`` writes.

Nodes whose bars do not span the plane (or space) have no stress (Appendix B): their
cells are left blank and crossed, and the picture says how many there are.
"""

import re

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ..errors import DaetissueError
from ..analysis import fields
from ..results.rundir import load_run

CMAP = "viridis"


def _label(name):
    return {"tension": "tension N", "effective_stiffness": "effective stiffness",
            "P": "porosity P", "L/L0": "resting length L/L0",
            "l/L0": "stretch l/L0"}.get(name, name.replace("_", " "))


def _slug(name):
    return re.sub(r"[^A-Za-z0-9]+", "_", name.replace("/", "_over_")).strip("_")


def series_figure(run):
    """Force and applied strain against time."""
    fig = Figure(figsize=(8, 5.5), layout="constrained")
    ax_f, ax_s = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    s = run.series
    if not s:
        raise DaetissueError(f"{run.path}: no series.csv to plot")
    ax_f.plot(s["t"], s["force"], lw=0.8, label="driven side")
    if "force_fixed" in s:
        ax_f.plot(s["t"], -s["force_fixed"], lw=0.8, ls="--", label="minus fixed side")
    ax_f.set_ylabel("reaction force")
    ax_f.legend(loc="best", fontsize=8)
    ax_s.plot(s["t"], s["strain"], lw=0.8, color="k")
    ax_s.set_ylabel("applied strain")
    ax_s.set_xlabel("t (s)")
    status = run.summary.get("status")
    fig.suptitle(f"{run.path.name}" + (f" ({status})" if status and status != "ok" else ""))
    return fig


def _field_values(run, field, k):
    return fields.field_values(run, field, k)


def field_range(run, field, indices):
    """Colour limits of a field over the given output indices (finite values)."""
    values = np.concatenate([np.ravel(_field_values(run, field, k)[0]) for k in indices])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    if hi - lo <= 1e-12 * max(abs(hi), 1.0):
        lo, hi = lo - 0.5 * max(abs(lo), 1e-3), hi + 0.5 * max(abs(hi), 1e-3)
    return lo, hi


def _triangles(run):
    from ..analysis.tessellation import network_triangles
    if not hasattr(run, "_tri"):
        run._tri = network_triangles(run.X, run.bars)
    return run._tri


def draw_tissue(ax, run, k, field="tension", cells="barycentric", norm=None):
    """Draw the tissue at output k into ``ax``; returns the mappable for a colour bar
    and a note (str) on what could not be shown."""
    x = run.x[k]
    note = []
    values, bad = _field_values(run, field, k)
    nodal = fields.is_nodal(field)
    norm = norm or Normalize(*field_range(run, field, [k]))
    if run.dim == 3:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection
        lines = Line3DCollection(x[run.bars], cmap=CMAP, norm=norm, lw=1.2)
        if nodal:
            lines.set_color("0.6")
            mappable = ax.scatter(*x.T, c=values, cmap=CMAP, norm=norm, s=12)
        else:
            lines.set_array(values)
            mappable = lines
        ax.add_collection3d(lines)
        lo, hi = x.min(axis=0), x.max(axis=0)
        ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(np.maximum(hi - lo, 1e-3 * (hi - lo).max()))
        ax.set_zticks([lo[2], hi[2]])         # a thin patch: ends only, no overlap
        if cells != "none":
            note.append("cell boundaries are drawn in 2D only")
    else:
        polys = []
        if cells != "none":
            from ..analysis.tessellation import cells as make_cells
            tri = _triangles(run)
            if len(tri):
                polys = make_cells(x, tri, cells)
            else:
                note.append("no triangles in the network: no cells")
        if nodal:
            has = np.array([len(p) > 0 for p in polys], bool)
            cmap = colormaps[CMAP].with_extremes(bad="white")
            pc = PolyCollection([p for p in polys if len(p)], cmap=cmap, norm=norm,
                                edgecolor="0.25", lw=0.6)
            pc.set_array(np.ma.masked_invalid(values[has] if polys else values[:0]))
            ax.add_collection(pc)
            ax.add_collection(LineCollection(x[run.bars], color="0.55", lw=0.4))
            mappable = pc
            if not polys:                       # no cells: colour the nodes
                mappable = ax.scatter(*x.T, c=values, cmap=CMAP, norm=norm, s=14, zorder=3)
        else:
            if polys:
                ax.add_collection(PolyCollection([p for p in polys if len(p)],
                                                 facecolor="0.95", edgecolor="0.1", lw=1.0))
            mappable = LineCollection(x[run.bars], cmap=CMAP, norm=norm, lw=1.6)
            mappable.set_array(values)
            ax.add_collection(mappable)
        ax.plot(*x.T, ".", color="k", ms=1.5)
        if bad is not None and bad.any():
            ax.plot(*x[bad].T, "x", color="crimson", ms=6, mew=1.5)
        ax.set_aspect("equal")
        ax.autoscale_view()
    if bad is not None and bad.any():
        ids = np.flatnonzero(bad)
        note.append(f"{ids.size} node{'s' if ids.size > 1 else ''} whose bars do not span "
                    f"the {'plane' if run.dim == 2 else 'space'} (or without a cell): "
                    f"stress not defined (x): {', '.join(map(str, ids[:8]))}"
                    f"{' ...' if ids.size > 8 else ''}")
    return mappable, "; ".join(note)


def tissue_figure(run, k, field="tension", cells="barycentric", norm=None):
    """The tissue at output index k (see :func:`draw_tissue`); returns (Figure, note)."""
    fig = Figure(figsize=(8, 7), layout="constrained")
    ax = fig.add_subplot(projection="3d" if run.dim == 3 else None)
    mappable, note = draw_tissue(ax, run, k, field, cells, norm)
    fig.colorbar(mappable, ax=ax, shrink=0.8, label=_label(field))
    strain = run.series.get("strain")
    eps = f", strain {strain[np.abs(run.series['t'] - run.t[k]).argmin()]:.4g}" \
        if strain is not None and len(strain) else ""
    ax.set_title(f"t = {run.t[k]:.4g} s{eps}", fontsize=11)
    if note:
        fig.text(0.01, 0.005, note, fontsize=8, color="crimson", ha="left", va="bottom",
                 wrap=True)
    return fig, note


def write_gif(run, path, field="tension", cells="barycentric", frames=40, fps=8, dpi=80):
    """An animated GIF of the tissue over the run (``frames`` output times, evenly
    spread), colour scale fixed over those times.  Returns the number of frames."""
    from matplotlib.animation import PillowWriter

    idx = np.unique(np.linspace(0, len(run.t) - 1, min(frames, len(run.t))).round()
                    .astype(int))
    norm = Normalize(*field_range(run, field, idx))
    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d" if run.dim == 3 else None)
    mappable, _ = draw_tissue(ax, run, idx[0], field, cells, norm)
    fig.colorbar(mappable, ax=ax, shrink=0.8, label=_label(field))
    # fixed axes over the run: the tissue moves inside a still frame
    if run.dim == 2:
        lo, hi = run.x[idx].min(axis=(0, 1)), run.x[idx].max(axis=(0, 1))
        pad = 0.08 * (hi - lo).max()
        limits = ((lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad))
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for k in idx:
            ax.clear()
            draw_tissue(ax, run, k, field, cells, norm)
            if run.dim == 2:
                ax.set_xlim(*limits[0]); ax.set_ylim(*limits[1])
            ax.set_title(f"t = {run.t[k]:.4g} s", fontsize=11)
            writer.grab_frame()
    return len(idx)


def default_times(run):
    """t = 0, the time of the largest applied strain, and the last output."""
    k = [0, len(run.t) - 1]
    s = run.series
    if s and "strain" in s and len(s["strain"]):
        k.append(int(run.index_of(s["t"][np.abs(s["strain"]).argmax()])[0]))
    return np.unique(k)


def plot_run(path, times=None, field="tension", cells=None, gif=False, frames=40,
             out=None):
    """Write the PNGs (and GIF) of a run directory; returns (written paths, notes).

    ``cells`` default: "barycentric" in 2D, "none" in 3D."""
    run = load_run(path)
    if cells is None:
        cells = "barycentric" if run.dim == 2 else "none"
    if field not in run.bar_fields() and field not in fields.nodal_fields(run):
        fields.field_values(run, field, 0)    # raises the one-line error with the lists
    out = run.path if out is None else out
    out.mkdir(parents=True, exist_ok=True)
    written, notes = [], []
    if run.series:
        fig = series_figure(run)
        written.append(out / "force.png")
        fig.savefig(written[-1], dpi=110)
    idx = default_times(run) if times is None else run.index_of(times)
    norm = Normalize(*field_range(run, field, idx))
    for k in idx:
        fig, note = tissue_figure(run, k, field, cells, norm)
        written.append(out / f"tissue_{_slug(field)}_t{run.t[k]:g}.png")
        fig.savefig(written[-1], dpi=110)
        if note:
            notes.append(f"t = {run.t[k]:g}: {note}")
    if gif:
        written.append(out / f"tissue_{_slug(field)}.gif")
        write_gif(run, written[-1], field, cells, frames)
    return written, notes
