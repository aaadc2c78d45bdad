"""Everything that reads a run, or uses a run's bars, when bars come and go (issue 13
point 5): run directories in the remodelling format of interface.md, written here by
hand -- a sheared monolayer whose bars at every output are the r/R-filtered Delaunay
triangulation of its positions -- read back, drawn, exported and restarted from."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from matplotlib.collections import LineCollection, PolyCollection

import daetissue
from daetissue.analysis import fields
from daetissue.analysis.stress import _N, tributary_volume
from daetissue.apps import plot
from daetissue.apps.vtk import export_vtk
from daetissue.errors import DaetissueError, SceneError
from daetissue.results.dataset import to_xarray, write_netcdf
from daetissue.results.result import Result
from daetissue.results.rundir import load_run, read_events
from daetissue.scene.points import points_geometry, write_points
from daetissue.scene.synthetic import make_tissue

from test_pictures import decode

K = 2.0                   # stiffness of the hand-made tension k (l - L0)
SHEAR = 0.8               # simple shear at the last output
TIMES = np.linspace(0.0, 4.0, 9)


def keys(bars, n):
    b = np.sort(np.asarray(bars), axis=1)
    return b[:, 0] * n + b[:, 1]


def sheared_run(path, n=40, seed=3):
    """A run directory of n cells sheared by SHEAR over TIMES, remodelling: the bars
    at each output are ``points_geometry`` of the positions there; ``bars`` lists the
    initial ones first, then each new one in order of creation (interface.md)."""
    X = make_tissue(n, "rect", "random", seed=seed)
    height = X[:, 1] - X[:, 1].min()
    x = np.stack([X + np.column_stack([SHEAR * t / TIMES[-1] * height, 0 * height])
                  for t in TIMES])
    nets = [points_geometry(xk).bars for xk in x]
    bars = [tuple(b) for b in nets[0]]
    for net in nets[1:]:
        seen = set(bars)
        bars += [tuple(b) for b in net if tuple(b) not in seen]
    bars = np.array(bars, np.int64)
    alive = np.stack([np.isin(keys(bars, n), keys(net, n)) for net in nets])
    L0 = np.linalg.norm(X[bars[:, 1]] - X[bars[:, 0]], axis=1)
    length = np.linalg.norm(x[:, bars[:, 1]] - x[:, bars[:, 0]], axis=2)
    nan = np.where(alive, 1.0, np.nan)
    tension = K * (length - L0) * nan
    events = []
    for k in range(1, len(TIMES)):
        for kind, which in (("bar_removed", alive[k - 1] & ~alive[k]),
                            ("bar_added", alive[k] & ~alive[k - 1])):
            events += [(TIMES[k], kind, b, f"{bars[b, 0]}-{bars[b, 1]}")
                       for b in np.flatnonzero(which)]
    path.mkdir(parents=True)
    np.savez(path / "fields.npz", t=TIMES, x=x, X=X, bars=bars, alive=alive,
             L=L0 * nan, length=length * nan, tension=tension)
    strain = SHEAR * TIMES / TIMES[-1]
    np.savetxt(path / "series.csv", np.column_stack([TIMES, strain, strain, -strain]),
               delimiter=",", header="t,strain,force,force_fixed", comments="")
    (path / "events.csv").write_text("t,kind,bar,detail\n" + "".join(
        f"{t:.17g},{kind},{b},{d}\n" for t, kind, b, d in events))
    (path / "summary.json").write_text(json.dumps({"status": "ok", "events": len(events)}))
    return path, nets


@pytest.fixture(scope="module")
def sheared(tmp_path_factory):
    path, nets = sheared_run(tmp_path_factory.mktemp("remodel") / "run")
    run = load_run(path)
    # the stand-in must remodel for the tests to mean anything
    assert (~run.alive[-1]).sum() >= 3 and (~run.alive[0]).sum() >= 3
    return run, nets


def test_run_reads_alive_and_the_bars_of_each_output(sheared):
    run, nets = sheared
    assert run.remodels and run.alive.dtype == bool
    assert run.alive.shape == (len(TIMES), len(run.bars))
    assert "alive" not in run.arrays and "tension" in run.arrays
    n = len(run.X)
    for k, net in enumerate(nets):
        assert set(keys(run.bars_at(k), n)) == set(keys(net, n))
        assert np.isnan(run.arrays["tension"][k][~run.alive_at(k)]).all()
    ev = read_events(run.path)
    assert len(ev["t"]) == run.summary["events"]
    added = {b for kind, b in zip(ev["kind"], ev["bar"]) if kind == "bar_added"}
    removed = {b for kind, b in zip(ev["kind"], ev["bar"]) if kind == "bar_removed"}
    assert added == set(np.flatnonzero(~run.alive[0]))          # every later bar
    assert set(np.flatnonzero(run.alive[0] & ~run.alive[-1])) <= removed
    assert all(d == f"{run.bars[b, 0]}-{run.bars[b, 1]}"
               for b, d in zip(ev["bar"], ev["detail"]))


def test_a_run_without_remodelling_has_every_bar_alive(tmp_path):
    path = tmp_path / "plain"
    path.mkdir()
    x = np.zeros((2, 3, 2))
    x[:, 1, 0] = x[:, 2, 1] = 1.0
    np.savez(path / "fields.npz", t=np.array([0.0, 1.0]), x=x,
             bars=np.array([[0, 1], [1, 2], [2, 0]]), tension=np.ones((2, 3)))
    run = load_run(path)
    assert run.alive is None and not run.remodels
    assert run.alive_at(1).all() and run.bars_at(1) is run.bars


def test_a_wrong_alive_array_is_refused_in_one_line(tmp_path, sheared):
    run, _ = sheared
    path = tmp_path / "bad"
    path.mkdir()
    with np.load(run.path / "fields.npz") as data:
        arrays = {k: data[k] for k in data.files}
    arrays["alive"] = arrays["alive"][:, :-1]
    np.savez(path / "fields.npz", **arrays)
    with pytest.raises(DaetissueError) as err:
        load_run(path)
    b = len(arrays["bars"])
    assert str(err.value) == (f"{path / 'fields.npz'}: alive has shape "
                              f"({len(TIMES)}, {b - 1}); it must be (times, bars) = "
                              f"({len(TIMES)}, {b})")


def test_triangles_of_each_output_are_the_kept_delaunay_triangles(sheared):
    run, _ = sheared
    for k in (0, len(TIMES) // 2, len(TIMES) - 1):
        kept = points_geometry(run.x[k]).simplices
        assert {tuple(sorted(t)) for t in fields.triangles(run, k)} == \
            {tuple(sorted(t)) for t in kept}


def reference_stress(x, bars, tension):
    """Nodal stress (3.29)-(3.30) by a separate least squares at each node over the
    rows T n_j = N_j l_j n_j (one lstsq per node), scaled by m_i / (2 d V_i)."""
    d = x[bars[:, 1]] - x[bars[:, 0]]
    l = np.linalg.norm(d, axis=1)
    e = d / l[:, None]
    V = tributary_volume(x, bars)
    out = np.full((len(x), 2, 2), np.nan)
    for i in range(len(x)):
        mine = np.flatnonzero((bars == i).any(axis=1))
        if len(mine) < 2 or not V[i] > 0:
            continue
        sign = np.where(bars[mine, 0] == i, 1.0, -1.0)[:, None]
        n = e[mine] * sign
        A = _N(n).reshape(-1, 3)
        b = ((tension[mine] * l[mine])[:, None] * n).ravel()
        sxx, syy, sxy = np.linalg.lstsq(A, b, rcond=None)[0]
        out[i] = np.array([[sxx, sxy], [sxy, syy]]) * len(mine) / (4.0 * V[i])
    return out


def test_nodal_stress_at_a_time_uses_only_the_alive_bars(sheared):
    run, _ = sheared
    k = len(TIMES) - 1
    sigma, bad = fields.stress(run, k)
    alive = run.alive[k]
    expected = reference_stress(run.x[k], run.bars[alive], run.arrays["tension"][k][alive])
    ok = ~bad
    assert ok.sum() >= 0.8 * len(run.X)        # the NaN of absent bars never entered
    assert np.allclose(sigma[ok], expected[ok], rtol=1e-10, atol=1e-12)
    assert np.isnan(expected[bad]).all() or np.all(np.isnan(sigma[bad]))


def test_vtk_frames_hold_the_alive_bars_of_their_time(sheared, tmp_path):
    run, _ = sheared
    pvd, count = export_vtk(run.path, tmp_path / "vtk")
    assert count == len(TIMES)
    sets = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    for k, d in enumerate(sets):
        piece = ET.parse(tmp_path / "vtk" / d.get("file")).getroot().find(
            "UnstructuredGrid/Piece")
        alive = run.alive[k]
        assert int(piece.get("NumberOfCells")) == alive.sum()
        cells = {a.get("Name"): decode(a) for a in piece.find("Cells")}
        assert np.array_equal(cells["connectivity"].reshape(-1, 2), run.bars[alive])
        assert np.array_equal(cells["offsets"], 2 * np.arange(1, alive.sum() + 1))
        data = {a.get("Name"): decode(a) for a in piece.find("CellData")}
        assert np.array_equal(data["bar"], np.flatnonzero(alive))
        assert np.array_equal(data["tension"], run.arrays["tension"][k][alive])
        assert all(np.isfinite(v).all() for v in data.values())
        point = {a.get("Name"): decode(a) for a in piece.find("PointData")}
        sigma, bad = fields.stress(run, k)
        assert np.array_equal(point["stress_defined"], (~bad).astype(np.uint8))
        assert np.array_equal(point["stress"][~bad][:, [0, 4, 1]],
                              sigma[~bad][:, [0, 1, 0], [0, 1, 1]])


def test_netcdf_holds_alive_and_the_nan_of_absent_bars(sheared, tmp_path):
    import xarray as xr
    run, _ = sheared
    file = write_netcdf(to_xarray(run.path), tmp_path / "run.nc")
    with xr.open_dataset(file) as ds:
        assert ds.alive.dims == ("time", "bar") and ds.sizes["bar"] == len(run.bars)
        assert np.array_equal(ds.alive.values.astype(bool), run.alive)
        tension = ds.tension.values
        assert np.array_equal(np.isnan(tension), ~run.alive)
        assert np.array_equal(tension[run.alive], run.arrays["tension"][run.alive])
    result = Result(run.t, run.series["strain"], run.series["force"],
                    run.series["force_fixed"], run.x, {"L": run.arrays["L"]},
                    {"tension": run.arrays["tension"]}, run.bars, True, "ok", "", "ida",
                    alive=run.alive)
    ds = to_xarray(result)
    assert np.array_equal(ds.alive.values.astype(bool), run.alive)
    mean_L = np.nanmean(run.arrays["L"], axis=1)
    assert np.allclose(ds.mean_L.values, mean_L) and np.isfinite(mean_L).all()


def segments(collection):
    return {tuple(np.round(s, 12).ravel()) for s in collection.get_segments()}


def test_picture_marks_new_bars_and_dashes_removed_ones(sheared):
    run, _ = sheared
    j, k = 2, len(TIMES) - 1
    fig, note = plot.tissue_figure(run, k, "tension", "barycentric", since=j, removed=True)
    ax = fig.axes[0]
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    by_label = {c.get_label(): c for c in lines}
    new = run.alive[k] & ~run.alive[j]
    gone = run.alive[j] & ~run.alive[k]
    halo = by_label[f"{new.sum()} bars new (since t = {TIMES[j]:.4g} s)"]
    dashed = by_label[f"{gone.sum()} bars removed"]
    x = run.x[k]
    assert segments(halo) == segments(LineCollection(x[run.bars[new]]))
    assert segments(dashed) == segments(LineCollection(x[run.bars[gone]]))
    assert dashed.get_linestyle()[0][1] is not None            # dashed, not solid
    field = next(c for c in lines if c.get_array() is not None)
    assert segments(field) == segments(LineCollection(x[run.bars_at(k)]))
    assert np.array_equal(field.get_array(), run.arrays["tension"][k][run.alive[k]])
    # the halo lies under the field's lines
    assert ax.collections.index(halo) < ax.collections.index(field)
    cells = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(cells[0].get_paths()) == len(np.unique(fields.triangles(run, k)))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [halo.get_label(),
                                                                  dashed.get_label()]
    # without `removed` no dashed bars; at t = 0 nothing is new
    fig, _ = plot.tissue_figure(run, k, "tension", since=j)
    assert not any("removed" in c.get_label() for c in fig.axes[0].collections)
    fig, _ = plot.tissue_figure(run, 0, "stress_mean")
    assert fig.axes[0].get_legend() is None


def test_gif_of_a_remodelling_run(sheared, tmp_path):
    from PIL import Image
    run, _ = sheared
    assert plot.write_gif(run, tmp_path / "t.gif", "stress_mean", frames=3,
                          removed=True) == 3
    with Image.open(tmp_path / "t.gif") as gif:
        assert gif.n_frames == 3

ACTIVE = {"type": "active", "k": 1.0, "gamma": 0.5}
OSCILLATION = {"strain": [[0.0, 0.0], [1.0, 0.0]], "end": 1.0, "probe": "linear",
               "oscillation": {"amplitude": 1e-3, "frequency": 1.0, "start": 0.0,
                               "end": 1.0}}


def points_scene(base, X, protocol, **extra):
    write_points(base / "cells.csv", X)
    return daetissue.scene_from_dict(
        {"geometry": {"type": "points", "file": "cells.csv"}, "law": dict(ACTIVE),
         "protocol": protocol, "output": {"every": 0.5}, **extra}, "tissue.toml", base)


def test_probe_tap_follows_a_rebuild_and_keeps_its_reference(tmp_path):
    """After ``rebuilt``, the tap probes the new system: G* of the tissue without one
    bar equals that of a System built from a scene whose geometry lacks the bar."""
    import dataclasses
    from daetissue.analysis.linear_probe import LinearProbe, ProbeTap
    from daetissue.dae.system import System

    X = make_tissue(14, "disc", "random", seed=5)
    scene = points_scene(tmp_path, X, OSCILLATION)
    system = System(scene)
    tap = ProbeTap(system)
    tap.take(0.25, system.layout.initial_y(), np.zeros(system.n), np.zeros(3))
    g = scene.geometry
    inner = np.flatnonzero(np.bincount(g.bars.ravel())[g.bars].min(axis=1) >= 5)[0]
    bars = np.delete(g.bars, inner, axis=0)
    L0 = np.linalg.norm(g.X[bars[:, 1]] - g.X[bars[:, 0]], axis=1)
    rebuilt = System(scene, layout=system.layout.rebuilt(g.X, bars, L0, L0[:, None]))
    tap.rebuilt(rebuilt)
    tap.take(0.5, rebuilt.layout.initial_y(), np.zeros(rebuilt.n), np.zeros(3))
    other = dataclasses.replace(scene, geometry=dataclasses.replace(g, bars=bars))
    fresh = System(other)
    expected = LinearProbe(fresh).modulus(fresh.layout.initial_y(), np.zeros(fresh.n),
                                          np.zeros(3), 1.0)[0]
    first = LinearProbe(system).modulus(system.layout.initial_y(), np.zeros(system.n),
                                        np.zeros(3), 1.0)[0]
    (t0, G0, L0_), (t1, G1, L1) = tap.rows
    assert (t0, t1) == (0.25, 0.5)
    assert np.isclose(G0 + 1j * L0_, first, rtol=1e-12)
    assert np.isclose(G1 + 1j * L1, expected, rtol=1e-10)
    assert abs(G1 - G0) > 1e-3 * abs(G0)           # the missing bar shows
    assert tap.reference.system is system


def test_initial_from_a_remodelling_run_starts_from_its_alive_bars(tmp_path, sheared):
    """Every alive bar starts at its length (L = l, at rest): the restart is in
    equilibrium with no force, and its bars are those alive at the file's end."""
    run, nets = sheared
    L = np.where(run.alive, np.linalg.norm(run.x[:, run.bars[:, 1]] -
                                           run.x[:, run.bars[:, 0]], axis=2), np.nan)
    np.savez(tmp_path / "fields.npz", t=run.t, x=run.x, X=run.X, bars=run.bars,
             alive=run.alive, L=L)
    hold = {"strain": [[0.0, 0.0], [1.0, 0.0]], "end": 1.0}
    scene = points_scene(tmp_path, run.X, hold, initial="fields.npz")
    assert np.array_equal(scene.geometry.bars, run.bars_at(-1))
    assert {tuple(sorted(t)) for t in scene.geometry.simplices} == \
        {tuple(sorted(t)) for t in points_geometry(run.x[-1]).simplices}
    assert np.array_equal(scene.initial["L"], L[-1][run.alive[-1]])
    result = daetissue.simulate(scene)
    assert result.success and np.array_equal(result.bars, run.bars_at(-1))
    assert np.allclose(result.x, run.x[-1][None], atol=1e-9)
    assert np.allclose(result.force, 0.0, atol=1e-9)


def test_initial_with_a_wrong_alive_array_is_refused_in_one_line(tmp_path, sheared):
    run, _ = sheared
    np.savez(tmp_path / "fields.npz", t=run.t, x=run.x, bars=run.bars,
             alive=run.alive[:, :5], L=run.arrays["L"])
    with pytest.raises(SceneError) as err:
        points_scene(tmp_path, run.X, {"strain": [[0.0, 0.0], [1.0, 0.0]], "end": 1.0},
                     initial="fields.npz")
    assert str(err.value).endswith(
        f"initial: 'fields.npz': alive must be (times, bars) = ({len(run.t)}, "
        f"{len(run.bars)}) booleans, not bool ({len(run.t)}, 5)")


# -- end to end: runs that remodel (the driver and recorder of the "remodel" branch) -----

def remodelling_scene(base, X, protocol, every=0.25):
    """A points scene of centres X with ``[remodelling]`` (the defaults)."""
    data = {"geometry": {"type": "points", "file": "cells.csv"}, "law": dict(ACTIVE),
            "protocol": protocol, "output": {"every": every}, "remodelling": {}}
    write_points(base / "cells.csv", X)
    return daetissue.scene_from_dict(data, "tissue.toml", base)


STRETCH_40 = {"strain": [[0.0, 0.0], [2.0, 0.4]], "end": 3.0}


@pytest.fixture(scope="module")
def remodelled(tmp_path_factory):
    """30 cells stretched by 40% in 2 s and held: a few flips near t = 0.8 s."""
    base = tmp_path_factory.mktemp("remodelled")
    scene = remodelling_scene(base, make_tissue(30, "rect", "random", seed=4), STRETCH_40)
    result = daetissue.simulate(scene, out=base / "run")
    assert result.success and result.alive is not None
    run = load_run(base / "run")
    assert (run.alive[0] & ~run.alive[-1]).sum() >= 2      # it did remodel
    return run


def test_vtk_of_a_remodelling_run_is_each_frames_filtered_delaunay(remodelled, tmp_path):
    run = remodelled
    pvd, count = export_vtk(run.path, tmp_path)
    n = len(run.X)
    for k, d in enumerate(ET.parse(pvd).getroot().find("Collection").findall("DataSet")):
        piece = ET.parse(tmp_path / d.get("file")).getroot().find("UnstructuredGrid/Piece")
        points = decode(piece.find("Points/DataArray"))[:, :2]
        cells = decode(piece.find("Cells/DataArray")).reshape(-1, 2)
        assert np.array_equal(cells, run.bars[run.alive[k]])
        assert set(keys(cells, n)) == set(keys(points_geometry(points).bars, n))
        data = {a.get("Name"): decode(a) for a in piece.find("CellData")}
        assert np.isfinite(data["tension"]).all()


def test_nodal_stress_of_a_remodelled_tissue_uses_its_alive_bars(remodelled):
    run = remodelled
    k = len(run.t) - 1
    sigma, bad = fields.stress(run, k)
    alive = run.alive[k]
    expected = reference_stress(run.x[k], run.bars[alive], run.arrays["tension"][k][alive])
    assert (~bad).sum() >= 0.8 * len(run.X)
    assert np.allclose(sigma[~bad], expected[~bad], rtol=1e-9, atol=1e-12)


def test_plot_of_a_remodelling_run_counts_its_new_bars(remodelled, tmp_path):
    run = remodelled
    written, _ = plot.plot_run(run.path, times=[0.0, 3.0], out=tmp_path, removed=True)
    assert {p.name for p in written} >= {"tissue_tension_t0.png", "tissue_tension_t3.png"}
    fig, _ = plot.tissue_figure(run, len(run.t) - 1, since=0, removed=True)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    new = (run.alive[-1] & ~run.alive[0]).sum()
    gone = (run.alive[0] & ~run.alive[-1]).sum()
    assert labels == [f"{new} bars new (since t = 0 s)", f"{gone} bars removed"]


def test_linear_probe_across_rebuilds_and_a_restart_from_the_alive_bars(tmp_path):
    """probe = "linear" through the flips: G* at the last output equals G* of a
    restart (``initial`` = that run's fields.npz: its alive bars, positions, states)
    at its start, computed by a new System."""
    from daetissue.analysis.linear_probe import LinearProbe
    from daetissue.dae.system import System

    X = make_tissue(30, "rect", "random", seed=4)
    osc = {**STRETCH_40, "end": 2.0, "probe": "linear",
           "oscillation": {"amplitude": 1e-3, "frequency": 2.0, "start": 0.0, "end": 2.0}}
    scene = remodelling_scene(tmp_path, X, osc, every=0.1)
    result = daetissue.simulate(scene, out=tmp_path / "run")
    assert result.success and result.stats["topology_changes"] >= 1
    m = result.moduli
    assert np.array_equal(m["t"], result.t) and np.isfinite(m["G_storage"]).all()
    hold = {"strain": [[0.0, 0.0], [1.0, 0.0]], "end": 1.0}
    write_points(tmp_path / "cells.csv", X)
    restart = daetissue.scene_from_dict(
        {"geometry": {"type": "points", "file": "cells.csv"}, "law": dict(ACTIVE),
         "protocol": hold, "initial": "run/fields.npz"}, "restart.toml", tmp_path)
    assert np.array_equal(restart.geometry.bars, result.bars[result.alive[-1]])
    system = System(restart)
    G = LinearProbe(system).modulus(system.layout.initial_y(), np.zeros(system.n),
                                    np.zeros(3), 2.0)[0]
    assert np.isclose(m["G_storage"][-1] + 1j * m["G_loss"][-1], G, rtol=1e-6)
    assert np.isclose(m["G_storage_n"][0], 1.0, rtol=1e-9)
