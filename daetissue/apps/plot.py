"""Pictures of a run (matplotlib, object-oriented :class:`~matplotlib.figure.Figure` API).

* :func:`series_figure`  -- force and applied strain against time; through many cycles
  of an oscillation the force is drawn as its envelope and running mean, with zoom
  panels of a few cycles at chosen times;
* :func:`moduli_figure`  -- G', G'', delta and G'_n against time (``moduli.csv``), the
  stretch marked;
* :func:`tissue_figure`  -- the tissue at one output time: bars coloured by a per-bar
  field (or cells coloured by a nodal stress component), with a colour bar and the
  cell boundaries (Voronoi or barycentric, 2D), axes in the scene's length unit;
* :func:`write_gif`      -- the same picture over the run, as an animated GIF
  (matplotlib's PillowWriter), colour scale fixed over the run;
* :func:`plot_run`       -- what ``daetissue plot RUN_DIR`` writes.

Nodes whose bars do not span the plane (or space) have no stress (Appendix B): their
cells are left blank and crossed, and the picture says how many there are.

A remodelling run (``alive`` in ``fields.npz``, issue 13) is drawn with the bars alive
at each picture's time and the cells of that network; the bars created since the
previous picture (the first picture: since t = 0) are marked by a :data:`NEW_COLOUR`
halo, and with ``removed`` the bars that existed then and no longer do are drawn
dashed in :data:`REMOVED_COLOUR`.  The legend counts both.
"""

from pathlib import Path
import re

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ..errors import DaetissueError
from ..analysis import fields
from ..results.dataset import read_moduli, units_of
from ..results.rundir import Run, load_run

CMAP = "viridis"
MANY_TURNS = 200          # turning points of the strain making the force an envelope
BINS = 400                # envelope bins across the run
ZOOM_CYCLES = 3           # cycles in each zoom panel
STRETCH = 0.5             # the stretch: where |strain| is at least this share of its peak
MIN_DEPTH = 0.2           # thinnest side of a 3D picture's box, relative to its largest
NEW_COLOUR = "magenta"    # halo of the bars created since the previous picture
REMOVED_COLOUR = "0.45"   # dashed: the bars of the previous picture that were removed
HALO = 3.2                # line width of the halo (the field's lines are 1.6)


def _label(name):
    return {"tension": "tension N", "effective_stiffness": "effective stiffness",
            "P": "porosity P", "L/L0": "resting length L/L0",
            "l/L0": "stretch l/L0"}.get(name, name.replace("_", " "))


def _slug(name):
    return re.sub(r"[^A-Za-z0-9]+", "_", name.replace("/", "_over_")).strip("_")


def _turns(strain):
    """Indices of the strain's turning points (sign changes of its increments)."""
    return np.flatnonzero(np.diff(np.sign(np.diff(strain))) != 0) + 1


def period_of(t: np.ndarray, strain: np.ndarray) -> float | None:
    """The oscillation's period, s: twice the median time between turning points of
    the applied strain (None with fewer than four)."""
    k = _turns(strain)
    return 2.0 * float(np.median(np.diff(t[k]))) if k.size >= 4 else None


def envelope(t: np.ndarray, force: np.ndarray, bins: int = BINS):
    """Running minimum, mean and maximum of ``force`` over ``bins`` bins of consecutive
    samples.

    Parameters
    ----------
    t, force : (n,) arrays
        Output times (s) and the force there.
    bins : int
        Number of bins (at most n).

    Returns
    -------
    (centre, lower, mean, upper) : arrays of the bins
        Mid time of each bin (s), and the smallest, mean and largest force in it.
    """
    edges = np.unique(np.linspace(0, len(t), min(bins, len(t)) + 1).round().astype(int))
    lo, hi = edges[:-1], edges[1:]
    centre = 0.5 * (t[lo] + t[hi - 1])
    lower = np.minimum.reduceat(force, lo)
    upper = np.maximum.reduceat(force, lo)
    mean = np.add.reduceat(force, lo) / (hi - lo)
    return centre, lower, mean, upper


def default_zoom(t: np.ndarray, strain: np.ndarray) -> list[float]:
    """Zoom times: the start, the middle and the end of the oscillation (its first
    and last turning points a half period from the next: centred ZOOM_CYCLES / 2
    periods inside them)."""
    k, period = _turns(strain), period_of(t, strain)
    half = np.diff(t[k])
    regular = np.flatnonzero(np.abs(half - 0.5 * period) <= 0.1 * period)
    if not regular.size:                  # no steady swing: the turning points' span
        regular = np.array([0, len(k) - 2])
    first, last = t[k[regular[0]]], t[k[regular[-1] + 1]]
    pad = 0.5 * ZOOM_CYCLES * period
    return [float(first + pad), float(0.5 * (first + last)), float(last - pad)]


def _stretch_spans(t, strain):
    """Time intervals where |strain| >= STRETCH times its peak (none if that holds over
    a quarter of the run or more: an oscillation alone has no stretch to mark)."""
    a = np.abs(strain)
    on = a >= STRETCH * a.max() if a.size and a.max() > 0 else np.zeros(a.size, bool)
    if not on.any() or on.mean() > 0.25:
        return []
    d = np.diff(np.concatenate([[0], on.astype(int), [0]]))
    return [(float(t[i]), float(t[j - 1])) for i, j in
            zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def series_figure(run: Run, zoom: list[float] | None = None) -> Figure:
    """Force and applied strain against time.

    Through more than ``MANY_TURNS / 2`` cycles of an oscillation the force is drawn
    as its envelope (running min and max over at most :data:`BINS` bins, each a period
    at least) and running mean, with a zoom panel of :data:`ZOOM_CYCLES` cycles of the
    sampled force at each time of ``zoom`` (default :func:`default_zoom`), their spans
    shaded on the main axes.

    Parameters
    ----------
    run : Run
        A run directory read by :func:`~daetissue.results.rundir.load_run`.
    zoom : list of float, optional
        Centre times (s) of the zoom panels.

    Returns
    -------
    matplotlib.figure.Figure
    """
    s = run.series
    if not s:
        raise DaetissueError(f"{run.path}: no series.csv to plot")
    t, force, strain = s["t"], s["force"], s["strain"]
    units = units_of(run.summary)
    many = _turns(strain).size > MANY_TURNS
    zoom = (default_zoom(t, strain) if zoom is None else list(zoom)) if many else []
    outside = [z for z in zoom if not t[0] <= z <= t[-1]]
    if outside:
        raise DaetissueError(f"{run.path}: --zoom {outside[0]:g} lies outside the run "
                             f"[{t[0]:g}, {t[-1]:g}] s")
    fig = Figure(figsize=(9, 7.5 if zoom else 5.5), layout="constrained")
    rows = (2.2, 1.4, 1) if zoom else (2, 1)
    grid = fig.add_gridspec(len(rows), max(len(zoom), 1), height_ratios=rows)
    ax_f = fig.add_subplot(grid[0, :])
    ax_s = fig.add_subplot(grid[-1, :], sharex=ax_f)
    if many:
        period = period_of(t, strain)
        # a bin spans one period at least, so that each holds a whole swing
        bins = min(BINS, max(1, int((t[-1] - t[0]) / period)))
        c, lower, mean, upper = envelope(t, force, bins)
        ax_f.fill_between(c, lower, upper, color="C0", alpha=0.35, lw=0,
                          label="envelope (min, max)")
        ax_f.plot(c, mean, color="C0", lw=1.2, label="running mean")
        for j, tz in enumerate(zoom):
            a, b = tz - 0.5 * ZOOM_CYCLES * period, tz + 0.5 * ZOOM_CYCLES * period
            inside = (t >= a) & (t <= b)
            ax_z = fig.add_subplot(grid[1, j])
            ax_z.plot(t[inside], force[inside], ".-", ms=2, lw=0.8, color="C0")
            ax_z.set_title(f"t = {tz:.4g} s ({ZOOM_CYCLES} cycles)", fontsize=9)
            ax_z.set_xlabel("t (s)")
            if j == 0:
                ax_z.set_ylabel(f"force ({units['force']})")
            ax_f.axvspan(a, b, color="C1", alpha=0.3, lw=0)
    else:
        ax_f.plot(t, force, lw=0.8, label="driven side")
        if "force_fixed" in s:
            ax_f.plot(t, -s["force_fixed"], lw=0.8, ls="--", label="minus fixed side")
    ax_f.set_ylabel(f"reaction force ({units['force']})")
    ax_f.legend(loc="best", fontsize=8)
    ax_s.plot(t, strain, lw=0.8, color="k")
    ax_s.set_ylabel("applied strain")
    ax_s.set_xlabel("t (s)")
    status = run.summary.get("status")
    fig.suptitle(f"{run.path.name}" + (f" ({status})" if status and status != "ok" else ""))
    return fig


MODULI_PANELS = (("G_storage", "G' storage"), ("G_loss", "G'' loss"),
                 ("delta", "delta (rad)"), ("G_storage_n", "G'_n (G' / G' at rest)"))


def moduli_figure(run: Run, moduli: dict | None = None) -> Figure:
    """G', G'', delta and G'_n against time, one panel each, with the stretch (where
    |strain| is at least half its peak) shaded and the applied strain below.

    Parameters
    ----------
    run : Run
        A run directory read by :func:`~daetissue.results.rundir.load_run`.
    moduli : dict, optional
        Columns ``t``, ``G_storage``, ``G_loss`` (force units), ``delta`` (rad),
        ``G_storage_n`` (1); default the run's ``moduli.csv``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    m = read_moduli(run.path) if moduli is None else moduli
    if m is None:
        raise DaetissueError(f"{run.path}: no moduli.csv to plot")
    units = units_of(run.summary)
    panels = [(k, label) for k, label in MODULI_PANELS if k in m]
    fig = Figure(figsize=(8, 2.0 * len(panels) + 1.8), layout="constrained")
    axes = fig.subplots(len(panels) + 1, 1, sharex=True,
                        height_ratios=[2] * len(panels) + [1])
    s = run.series
    spans = _stretch_spans(s["t"], s["strain"]) if s else []
    for ax, (key, label) in zip(axes, panels):
        ax.plot(m["t"], m[key], ".-", ms=3, lw=1.0, label=key)
        unit = (f" ({units['force']})" if key in ("G_storage", "G_loss") else "")
        ax.set_ylabel(label + unit, fontsize=9)
    for ax in axes:            # a line too: a short stretch is visible at any scale
        for j, (a, b) in enumerate(spans):
            ax.axvspan(a, b, color="C3", alpha=0.25, lw=0)
            ax.axvline(0.5 * (a + b), color="C3", lw=0.8, ls="--",
                       label=f"stretch ({a:.3g}-{b:.3g} s)" if ax is axes[0] else None)
    if spans:
        axes[0].legend(loc="best", fontsize=8)
    if s:
        axes[-1].plot(s["t"], s["strain"], lw=0.6, color="k")
    axes[-1].set_ylabel("applied strain", fontsize=9)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{run.path.name}: moduli from the signals")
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


def _changed_bars(ax, run, k, since, removed, lines):
    """Mark the bars created between outputs ``since`` and ``k`` (a halo under the
    field's lines) and, with ``removed``, draw the bars removed then (dashed);
    ``lines`` makes the collection (2D or 3D).  Returns the legend's handles."""
    new, gone = fields.changes(run, k, since)
    x, handles = run.x[k], []
    plural = lambda mask: f"{mask.sum()} " + ("bars" if mask.sum() > 1 else "bar")
    if new.any():
        handles.append(lines(x[run.bars[new]], color=NEW_COLOUR, lw=HALO,
                             label=f"{plural(new)} new (since t = {run.t[since]:.4g} s)"))
    if removed and gone.any():
        handles.append(lines(x[run.bars[gone]], color=REMOVED_COLOUR, lw=1.0,
                             linestyle="--", label=f"{plural(gone)} removed"))
    add = ax.add_collection3d if run.dim == 3 else ax.add_collection
    for h in handles:
        add(h)
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.8)
    return handles


def draw_tissue(ax, run, k, field="tension", cells="barycentric", norm=None,
                since=None, removed=False):
    """Draw the tissue at output k into ``ax``; returns the mappable for a colour bar
    and a note (str) on what could not be shown.

    A remodelling run draws the bars alive at k; ``since`` (an output index, default
    0) is the time from which created bars are marked, and ``removed`` also draws the
    bars that existed at ``since`` and no longer do (dashed)."""
    x = run.x[k]
    note = []
    values, bad = _field_values(run, field, k)
    nodal = fields.is_nodal(field)
    norm = norm or Normalize(*field_range(run, field, [k]))
    bars = run.bars_at(k)
    if not nodal and run.alive is not None:
        values = values[run.alive[k]]

    def mark(lines):                      # remodelling: what changed since `since`
        if run.alive is not None:
            _changed_bars(ax, run, k, 0 if since is None else since, removed, lines)
    if run.dim == 3:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection
        lines = Line3DCollection(x[bars], cmap=CMAP, norm=norm, lw=1.2)
        if nodal:
            lines.set_color("0.6")
            mappable = ax.scatter(*x.T, c=values, cmap=CMAP, norm=norm, s=12)
        else:
            lines.set_array(values)
            mappable = lines
        ax.add_collection3d(lines)
        lo, hi = x.min(axis=0), x.max(axis=0)
        ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_zlim(lo[2], hi[2])
        # a thin patch drawn to scale is a line: its thinnest side is stretched to at
        # least MIN_DEPTH of the largest (the z label says by how much)
        extent = np.maximum(hi - lo, 1e-9)
        box = np.maximum(extent, MIN_DEPTH * extent.max())
        ax.set_box_aspect(box)
        ax.stretch = box / extent / (box / extent).min()
        ax.set_zticks([lo[2], hi[2]])         # ends only: no overlapping labels
        ax.view_init(elev=28, azim=-58)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_pane_color((1.0, 1.0, 1.0, 0.0))
        if cells != "none":
            note.append("cell boundaries are drawn in 2D only")
        mark(Line3DCollection)
    else:
        polys = []
        if cells != "none":
            from ..analysis.tessellation import cells as make_cells
            tri = fields.triangles(run, k)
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
            mark(LineCollection)
            ax.add_collection(LineCollection(x[bars], color="0.55", lw=0.4))
            mappable = pc
            if not polys:                       # no cells: colour the nodes
                mappable = ax.scatter(*x.T, c=values, cmap=CMAP, norm=norm, s=14, zorder=3)
        else:
            if polys:
                ax.add_collection(PolyCollection([p for p in polys if len(p)],
                                                 facecolor="0.95", edgecolor="0.1", lw=1.0))
            mark(LineCollection)           # under the field's lines: a halo
            mappable = LineCollection(x[bars], cmap=CMAP, norm=norm, lw=1.6)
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


def label_axes(ax, unit):
    """x, y (and z) labels in the length unit; a stretched 3D axis says by how much."""
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    if hasattr(ax, "set_zlabel"):
        stretch = getattr(ax, "stretch", np.ones(3))
        ax.set_zlabel(f"z ({unit})" + (f", drawn x{stretch[2]:.2g}"
                                       if stretch[2] > 1.05 else ""), labelpad=12)
        ax.zaxis.set_major_formatter("{x:.3g}")


def tissue_figure(run: Run, k: int, field: str = "tension", cells: str = "barycentric",
                  norm: Normalize | None = None, since: int | None = None,
                  removed: bool = False) -> tuple[Figure, str]:
    """The tissue at output index ``k`` (see :func:`draw_tissue`), axes in the scene's
    length unit.

    Parameters
    ----------
    run : Run
        A run directory read by :func:`~daetissue.results.rundir.load_run`.
    k : int
        Output index.
    field : str
        Bar field or node field coloured.
    cells : {"voronoi", "barycentric", "none"}
        Cell boundaries (2D).
    norm : matplotlib.colors.Normalize, optional
        Colour limits (default: the field's range at ``k``).
    since : int, optional
        Remodelling: the output from which created bars are marked (default 0).
    removed : bool
        Remodelling: also draw the bars removed since ``since``, dashed.

    Returns
    -------
    (Figure, str)
        The picture and a note on what could not be drawn ("" if nothing).
    """
    # a 3D box is flat: a wide figure leaves no empty band above and below it
    fig = Figure(figsize=(9, 5.5) if run.dim == 3 else (8, 7), layout="constrained")
    ax = fig.add_subplot(projection="3d" if run.dim == 3 else None)
    mappable, note = draw_tissue(ax, run, k, field, cells, norm, since, removed)
    label_axes(ax, units_of(run.summary)["length"])
    fig.colorbar(mappable, ax=ax, shrink=0.6 if run.dim == 3 else 0.8, label=_label(field))
    strain = run.series.get("strain")
    eps = f", strain {strain[np.abs(run.series['t'] - run.t[k]).argmin()]:.4g}" \
        if strain is not None and len(strain) else ""
    ax.set_title(f"t = {run.t[k]:.4g} s{eps}", fontsize=11)
    if note:
        fig.text(0.01, 0.005, note, fontsize=8, color="crimson", ha="left", va="bottom",
                 wrap=True)
    return fig, note


def write_gif(run: Run, path: Path, field: str = "tension", cells: str = "barycentric",
              frames: int = 40, fps: int = 8, dpi: int = 80, removed: bool = False) -> int:
    """An animated GIF of the tissue over the run (``frames`` output times, evenly
    spread), colour scale fixed over those times.  Returns the number of frames.
    A remodelling run marks in each frame the bars created since the previous frame
    (and, with ``removed``, draws those removed since then dashed)."""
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
        for j, k in enumerate(idx):
            ax.clear()
            draw_tissue(ax, run, k, field, cells, norm, idx[max(j - 1, 0)], removed)
            if run.dim == 2:
                ax.set_xlim(*limits[0]); ax.set_ylim(*limits[1])
            label_axes(ax, units_of(run.summary)["length"])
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


def plot_run(path: Path, times: list[float] | None = None, field: str = "tension",
             cells: str | None = None, gif: bool = False, frames: int = 40,
             out: Path | None = None, zoom: list[float] | None = None,
             removed: bool = False) -> tuple[list[Path], list[str]]:
    """Write the pictures of a run directory; returns (written paths, notes).

    Parameters
    ----------
    path : Path
        Run directory.
    times : list of float, optional
        Output times of the tissue pictures (default :func:`default_times`).
    field : str
        Bar or node field coloured in the tissue pictures.
    cells : {"voronoi", "barycentric", "none"}, optional
        Cell boundaries; default "barycentric" in 2D, "none" in 3D.
    gif : bool
        Also an animated GIF of ``frames`` frames.
    out : Path, optional
        Directory of the pictures (default: the run directory).
    zoom : list of float, optional
        Times of the force plot's zoom panels (:func:`series_figure`).
    removed : bool
        Remodelling: draw the bars removed since the previous picture, dashed (the
        bars created since then are always marked; the first picture's changes are
        counted from t = 0).

    Returns
    -------
    (list of Path, list of str)
        ``force.png``, ``moduli.png`` when ``moduli.csv`` exists, and the tissue
        pictures (none for a single bar); notes on what could not be drawn.
    """
    run = load_run(path)
    if cells is None:
        cells = "barycentric" if run.dim == 2 else "none"
    if field not in run.bar_fields() and field not in fields.nodal_fields(run):
        fields.field_values(run, field, 0)    # raises the one-line error with the lists
    out = run.path if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written, notes = [], []
    if run.series:
        written.append(out / "force.png")
        series_figure(run, zoom).savefig(written[-1], dpi=110)
    if read_moduli(run.path) is not None:
        written.append(out / "moduli.png")
        moduli_figure(run).savefig(written[-1], dpi=110)
    if len(run.bars) < 2:
        notes.append("a single bar: no tissue picture")
        return written, notes
    if fields.is_nodal(field) and run.dim == 2 and not len(fields.triangles(run, 0)):
        raise DaetissueError(f"{run.path}: {field}: the network has no triangle, so no "
                             f"node has a stress (Appendix B); draw a bar field")
    idx = default_times(run) if times is None else run.index_of(times)
    norm = Normalize(*field_range(run, field, idx))
    for j, k in enumerate(idx):
        fig, note = tissue_figure(run, k, field, cells, norm, idx[j - 1] if j else 0,
                                  removed)
        written.append(out / f"tissue_{_slug(field)}_t{run.t[k]:g}.png")
        fig.savefig(written[-1], dpi=110)
        if note:
            notes.append(f"t = {run.t[k]:g}: {note}")
    if gif:
        written.append(out / f"tissue_{_slug(field)}.gif")
        write_gif(run, written[-1], field, cells, frames, removed=removed)
    return written, notes
