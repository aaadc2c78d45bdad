"""Pictures read back from the figures' artists: the moduli against time with the
stretch marked, the force of many cycles as an envelope with zoom panels, axes in the
scene's units, no tissue picture for one bar, labelled 3D pictures, ``run --plot``."""

import json

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from daetissue.apps import plot
from daetissue.apps.cli import main
from daetissue.results.rundir import load_run

from conftest import POROUS_BAR, bar_scene

F, A = 0.75, 0.01          # oscillation (Hz) and force amplitude of the hand-made runs
SAMPLES = 16               # per cycle


def write_run(path, t, strain, force, x, bars, summary=None, moduli=None):
    """A run directory written by hand: series.csv, fields.npz, summary.json."""
    path.mkdir(parents=True, exist_ok=True)
    np.savetxt(path / "series.csv", np.column_stack([t, strain, force, -force]),
               delimiter=",", header="t,strain,force,force_fixed", comments="")
    tension = np.ones((len(t), len(bars))) * force[:, None]
    np.savez(path / "fields.npz", t=t, x=x, X=x[0], bars=bars, tension=tension,
             length=np.ones((len(t), len(bars))))
    (path / "summary.json").write_text(json.dumps(summary or {"status": "ok"}))
    if moduli is not None:
        np.savetxt(path / "moduli.csv", np.column_stack(list(moduli.values())),
                   delimiter=",", header=",".join(moduli), comments="")
    return path


@pytest.fixture(scope="module")
def cycles(tmp_path_factory):
    """One bar: a 10% stretch (ramp 0-1 s, hold to 3 s, release by 4 s), then 150
    cycles of force m(t) + A sin(2 pi F (t - 4)) with the mean m decaying."""
    t = np.concatenate([np.linspace(0, 4, 41)[:-1],
                        4 + np.arange(150 * SAMPLES + 1) / (SAMPLES * F)])
    stretch = 0.1 * np.interp(t, [0, 1, 3, 4], [0, 1, 1, 0])
    osc = np.where(t >= 4, np.sin(2 * np.pi * F * (t - 4)), 0.0)
    mean = 0.05 * np.exp(-t / 2000)
    force = mean + A * osc
    strain = stretch + 0.001 * osc
    x = np.zeros((len(t), 2, 2))
    x[:, 1, 0] = 1 + strain
    mt = 4 + (np.arange(146) + 2.0) / F
    moduli = {"t": mt, "G_storage": 1 + 0.001 * mt, "G_loss": 0.25 - 1e-5 * mt,
              "delta": 0.23 + 1e-6 * mt, "G_storage_n": (1 + 0.001 * mt) / 1.004}
    run = write_run(tmp_path_factory.mktemp("cycles") / "bar", t, strain, force, x,
                    np.array([[0, 1]]), {"status": "ok", "units": {"force": "nN"}},
                    moduli)
    return run, t, force, mean, moduli


def test_force_of_many_cycles_is_an_envelope_with_its_mean(cycles):
    run, t, force, mean, _ = cycles
    fig = plot.series_figure(load_run(run))
    main_ax = fig.axes[0]
    band = next(c for c in main_ax.collections if isinstance(c, PolyCollection))
    xy = band.get_paths()[0].vertices
    line = next(l for l in main_ax.lines if l.get_label() == "running mean")
    c, m = line.get_xdata(), line.get_ydata()
    assert len(c) == int(t[-1] * F)               # one bin per period: 204 s of 4/3 s
    late = c > 10                                  # bins of the oscillation alone
    m_true = 0.05 * np.exp(-c / 2000)
    # the mean of whole swings is the slow mean; the band is mean +- A
    assert np.abs(m[late] - m_true[late]).max() < 0.1 * A
    upper, lower = _side(xy, c, upper=True), _side(xy, c, upper=False)
    # a bin of a period (15 or 16 of the 16 samples per cycle) holds a sample within
    # one sample spacing (pi/8 of phase) of each extreme: A cos(pi/8) <= swing <= A
    tiny = 0.05 / 2000 / F                   # what the slow mean moves over a period
    swing_up, swing_down = upper[late] - m_true[late], m_true[late] - lower[late]
    for swing in (swing_up, swing_down):
        assert np.all(swing <= A + tiny) and np.all(swing >= A * np.cos(np.pi / 8) - tiny)
    assert main_ax.get_ylabel() == "reaction force (nN)"


def _side(xy, c, upper):
    """The upper or lower boundary of a fill_between polygon at the times c: the
    largest or smallest vertex there (robust to the order of the vertices)."""
    pick = np.max if upper else np.min
    return np.array([pick(xy[xy[:, 0] == ci, 1]) for ci in c])


def test_zoom_panels_hold_three_cycles_of_the_samples_at_the_chosen_times(cycles):
    run, t, force, _, _ = cycles
    fig = plot.series_figure(load_run(run), zoom=[50.0, 150.0])
    zooms = [ax for ax in fig.axes if ax.get_title().startswith("t = ")]
    assert [ax.get_title() for ax in zooms] == ["t = 50 s (3 cycles)",
                                                "t = 150 s (3 cycles)"]
    for ax, centre in zip(zooms, (50.0, 150.0)):
        tx, fx = ax.lines[0].get_xdata(), ax.lines[0].get_ydata()
        inside = np.abs(t - centre) <= 1.5 / F
        assert np.array_equal(tx, t[inside]) and np.array_equal(fx, force[inside])
        assert abs((tx[-1] - tx[0]) - 3 / F) <= 1 / (SAMPLES * F) + 1e-9
    # default: the oscillation's start, middle and end, inside it
    default = [ax for ax in plot.series_figure(load_run(run)).axes
               if ax.get_title().startswith("t = ")]
    starts = [ax.lines[0].get_xdata()[0] for ax in default]
    ends = [ax.lines[0].get_xdata()[-1] for ax in default]
    assert len(default) == 3 and min(starts) >= 4 and max(ends) <= t[-1]
    assert 4 <= starts[0] < 4 + 2 / F and ends[-1] > t[-1] - 2 / F


def test_a_zoom_outside_the_run_is_refused(cycles, capsys):
    run = cycles[0]
    assert main(["plot", str(run), "--zoom", "10", "500"]) == 2
    assert capsys.readouterr().err == (f"daetissue: error: {run}: --zoom 500 lies "
                                       f"outside the run [0, 204] s\n")


def test_moduli_panels_show_the_file_and_mark_the_stretch(cycles):
    run, _, _, _, moduli = cycles
    fig = plot.moduli_figure(load_run(run))
    panels = fig.axes[:4]
    for ax, key in zip(panels, ("G_storage", "G_loss", "delta", "G_storage_n")):
        data = next(l for l in ax.lines if l.get_label() == key)
        assert np.array_equal(data.get_xdata(), moduli["t"])
        assert np.array_equal(data.get_ydata(), moduli[key])
        # the stretch |strain| >= 0.05 is t in [0.5, 3.5] s: marked at its middle
        mark = [l for l in ax.lines if l.get_linestyle() == "--"]
        assert len(mark) == 1 and mark[0].get_xdata()[0] == pytest.approx(2.0)
    assert panels[0].get_ylabel() == "G' storage (nN)"
    assert panels[2].get_ylabel() == "delta (rad)"
    assert "stretch (0.5-3.5 s)" in [t.get_text() for t in panels[0].get_legend().texts]


def test_plot_of_one_bar_draws_force_and_moduli_but_no_tissue(cycles, capsys):
    run = cycles[0]
    assert main(["plot", str(run)]) == 0
    said = capsys.readouterr().out
    assert "note: a single bar: no tissue picture" in said
    assert "wrote 2 files" in said
    assert sorted(p.name for p in run.glob("*.png")) == ["force.png", "moduli.png"]


def test_tissue_axes_carry_the_scene_units(tmp_path):
    t = np.array([0.0, 1.0])
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    bars = np.array([[0, 1], [0, 2], [1, 3], [2, 3], [0, 3]])
    x = np.stack([X, 1.1 * X])
    force = np.array([0.0, 1.0])
    with_units = write_run(tmp_path / "um", t, t, force, x, bars,
                           {"status": "ok", "units": {"length": "um"}})
    fig, _ = plot.tissue_figure(load_run(with_units), 1, cells="none")
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (um)", "y (um)")
    plain = write_run(tmp_path / "plain", t, t, force, x, bars)
    ax = plot.tissue_figure(load_run(plain), 1, cells="none")[0].axes[0]
    assert ax.get_xlabel() == "x (length units)"
    # the bars drawn are the run's bars at that time
    segments = ax.collections[-1].get_segments()
    assert np.allclose(np.array(segments), x[1][bars])


def test_3d_picture_is_labelled_and_its_thin_side_stretched(tmp_path):
    g = np.array([[i, j, k] for k in (0.0, 0.05) for j in (0.0, 1.0) for i in (0.0, 1.0)])
    bars = np.array([[0, 1], [0, 2], [1, 3], [2, 3], [4, 5], [4, 6], [5, 7], [6, 7],
                     [0, 4], [1, 5], [2, 6], [3, 7]])
    run = write_run(tmp_path / "p3", np.array([0.0, 1.0]), np.zeros(2), np.zeros(2),
                    np.stack([g, g]), bars, {"status": "ok", "units": "mm"})
    ax = plot.tissue_figure(load_run(run), 0)[0].axes[0]
    assert ax.get_xlabel() == "x (mm)"
    # extent 1 x 1 x 0.05: z drawn 4 times thicker, so that the box is 1 x 1 x 0.2
    assert ax.get_zlabel() == "z (mm), drawn x4"
    box = ax.get_box_aspect()
    assert box[2] / box[0] == pytest.approx(plot.MIN_DEPTH)
    assert list(ax.get_zticks()) == [0.0, 0.05]


def test_run_plot_draws_the_pictures_at_the_end(write_scene, tmp_path, capsys):
    protocol = {"strain": [[0.0, 0.0], [1.0, 0.05], [2.0, 0.0]], "end": 10.0,
                "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 2.0,
                                "end": 10.0}}
    scene = write_scene(bar_scene(POROUS_BAR, protocol, {"every": 0.05}))
    out = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--plot"]) == 0
    said = capsys.readouterr().out
    assert (out / "force.png").exists() and (out / "moduli.png").exists()
    assert f"wrote 2 files: {out / 'force.png'}, {out / 'moduli.png'}" in said


def test_a_stress_picture_of_a_network_without_triangles_is_refused(tmp_path, capsys):
    X = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    run = write_run(tmp_path / "chain", np.array([0.0, 1.0]), np.zeros(2), np.zeros(2),
                    np.stack([X, 1.1 * X]), np.array([[0, 1], [1, 2]]))
    assert main(["plot", str(run), "--field", "stress_mean"]) == 2
    assert capsys.readouterr().err == (f"daetissue: error: {run}: stress_mean: the "
                                       f"network has no triangle, so no node has a "
                                       f"stress (Appendix B); draw a bar field\n")
    assert main(["plot", str(run), "--field", "tension", "--times", "1"]) == 0
    assert "no triangles in the network: no cells" in capsys.readouterr().out
