"""From the lab to the scene (issue 16): segmentations, mapped CSVs, traces, units,
per-bar parameters -- at the scene level, and end to end where the run needs them."""

import logging
from pathlib import Path

import numpy as np
import pytest

import daetissue
import daetissue.scene.labels
from daetissue import SceneError
from daetissue.scene.labels import contact_pairs
from daetissue.scene.synthetic import make_tissue
from daetissue.scene.traces import breakpoints

DATA = Path(__file__).parent / "data"
ELASTIC = {"type": "elastic", "k": 1.0}
ACTIVE = {"type": "active", "k": 1.0, "gamma": 0.2}
RAMP = {"strain": [[0.0, 0.0], [1.0, 0.02]], "end": 3.0}


def scene(tmp_path, geometry, law=ELASTIC, protocol=RAMP, **sections):
    data = {"geometry": geometry, "law": law, "protocol": protocol, **sections}
    return daetissue.scene_from_dict(data, str(tmp_path / "scene.toml"), tmp_path)


def refused(tmp_path, expected, geometry, **kwargs):
    with pytest.raises(SceneError) as info:
        scene(tmp_path, geometry, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    assert expected in message, message
    return message


def blocks(shape=(3, 4), size=(5, 7), gap=0):
    """A label image of rectangular cells, label 1 + i + rows*j at block (i, j), each
    block ``size`` pixels with ``gap`` background pixels between blocks."""
    rows, cols = shape
    h, w = size
    image = np.zeros((rows * (h + gap), cols * (w + gap)), np.uint16)
    for i in range(rows):
        for j in range(cols):
            image[i * (h + gap):i * (h + gap) + h, j * (w + gap):j * (w + gap) + w] = \
                1 + i + rows * j
    return image


# -- label images -------------------------------------------------------------------

def test_label_centroids_are_the_known_centres_times_the_pixel_size(tmp_path):
    image = blocks(gap=2)
    np.save(tmp_path / "seg.npy", image)
    s = scene(tmp_path, {"type": "labels", "file": "seg.npy", "pixel_size": 0.65})
    # block (i, j) spans rows i*7 .. i*7+4, columns j*9 .. j*9+6: centre (j*9+3, i*7+2)
    i, j = np.meshgrid(np.arange(3), np.arange(4), indexing="ij")
    label = (1 + i + 3 * j).ravel()
    centre = np.column_stack([(j * 9 + 3).ravel(), (i * 7 + 2).ravel()]) * 0.65
    order = np.argsort(label)
    np.testing.assert_array_equal(s.geometry.labels, label[order])
    np.testing.assert_allclose(s.geometry.X, centre[order], rtol=0, atol=1e-13)


def test_a_3d_stack_puts_plane_row_column_at_z_y_x(tmp_path):
    image = np.zeros((4, 6, 8), np.int32)
    image[0:2, 0:2, 0:2] = 5          # centre (plane, row, col) = (0.5, 0.5, 0.5)
    image[2:4, 0:2, 6:8] = 9          # (2.5, 0.5, 6.5)
    image[0:2, 4:6, 6:8] = 2          # (0.5, 4.5, 6.5)
    image[2:4, 4:6, 0:4] = 7          # (2.5, 4.5, 1.5)
    np.save(tmp_path / "stack.npy", image)
    s = scene(tmp_path, {"type": "labels", "file": "stack.npy", "pixel_size": 2.0},
              boundary={"fixed": [0, 1], "driven": [2, 3], "direction": "x"})
    np.testing.assert_array_equal(s.geometry.labels, [2, 5, 7, 9])
    expected = 2.0 * np.array([[6.5, 4.5, 0.5], [0.5, 0.5, 0.5], [1.5, 4.5, 2.5],
                               [6.5, 0.5, 2.5]])
    np.testing.assert_allclose(s.geometry.X, expected, atol=1e-13)
    # the four blocks above are apart; in a stack labels touch across planes too
    stack = np.zeros((2, 1, 3), np.int32)
    stack[0, 0, :2], stack[1, 0, :] = 4, 6        # plane 0: 4 4 8, plane 1: 6 6 6
    stack[0, 0, 2] = 8
    np.testing.assert_array_equal(contact_pairs(stack), [[4, 6], [4, 8], [6, 8]])
    np.testing.assert_array_equal(contact_pairs(image), np.zeros((0, 2)))


def test_contacts_connectivity_gives_exactly_the_touching_pairs(tmp_path):
    image = blocks((3, 3), (4, 4))          # a 3 x 3 checkerboard of touching squares
    image[0, 0] = 0                         # background pixels change nothing
    # face neighbours only: blocks touching at a corner are not in contact
    expected = set()
    for i in range(3):
        for j in range(3):
            a = 1 + i + 3 * j
            if i < 2:
                expected.add((a, a + 1))
            if j < 2:
                expected.add((a, a + 3))
    np.testing.assert_array_equal(contact_pairs(image), sorted(expected))
    np.save(tmp_path / "seg.npy", image)
    s = scene(tmp_path, {"type": "labels", "file": "seg.npy", "connectivity": "contacts"},
              law=ELASTIC)
    pairs = {tuple(sorted(p)) for p in s.geometry.labels[s.geometry.bars]}
    assert pairs == expected


def test_a_real_segmentation_drops_its_stray_cell_and_runs_a_stretch(tmp_path, caplog):
    """Nuclei of scikit-image's immunohistochemistry image (tests/data/make_ihc_nuclei.py):
    188 labels, one of which the r/R filter leaves without a bar."""
    geometry = {"type": "labels", "file": str(DATA / "ihc_nuclei.tif"), "pixel_size": 0.5}
    with pytest.raises(SceneError) as info:
        scene(tmp_path, {**geometry, "isolated": "error"}, law=ACTIVE)
    message = str(info.value)
    assert "geometry.file: the cell centre on node 116 (x = " in message
    assert "is left without a bar by the boundary filter r/R < 0.2" in message
    with caplog.at_level(logging.WARNING, logger="daetissue.scene"):
        s = scene(tmp_path, geometry, law=ACTIVE,
                  protocol={"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 2.0},
                  output={"every": 0.5})
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1
    assert warnings[0].endswith("geometry.file: dropped 1 of 188 cells: labels 117 left "
                                "without a bar by the boundary filter r/R < 0.2")
    np.testing.assert_array_equal(s.geometry.labels, np.setdiff1d(np.arange(1, 189), [117]))
    caplog.clear()
    areas = np.bincount(daetissue.scene.labels.read_label_image(geometry["file"]).ravel())
    small_labels = np.flatnonzero(areas[1:] < 30) + 1
    with caplog.at_level(logging.WARNING, logger="daetissue.scene"):
        small = scene(tmp_path, {**geometry, "min_area": 30}, law=ACTIVE)
    (warning,) = [r.getMessage() for r in caplog.records]     # one line for both causes
    assert f"dropped {small_labels.size + 1} of 188 cells: labels " \
           f"{', '.join(map(str, small_labels[:20]))} and {small_labels.size - 20} more " \
           f"smaller than min_area = 30 pixels; labels 117 left without a bar" in warning
    np.testing.assert_array_equal(
        small.geometry.labels, np.setdiff1d(np.arange(1, 189), [*small_labels, 117]))
    result = daetissue.simulate(s)
    assert result.success, result.message
    assert result.force[2] > 0          # stretched: the tissue pulls back


def test_label_image_refusals(tmp_path):
    one = np.zeros((10, 10), np.uint8)
    one[2:5, 2:5] = 3
    np.save(tmp_path / "one.npy", one)
    refused(tmp_path, "geometry.file: holds 1 labelled cell: a 2D tissue needs at least 3",
            {"type": "labels", "file": "one.npy"})
    np.save(tmp_path / "float.npy", one.astype(float))
    refused(tmp_path, "float.npy: holds float64 values; a label image holds integers",
            {"type": "labels", "file": "float.npy"})
    (tmp_path / "seg.png").write_bytes(b"")
    refused(tmp_path, "seg.png: a label image must be a TIFF (.tif, .tiff) or a NumPy "
                      "array (.npy)", {"type": "labels", "file": "seg.png"})
    np.save(tmp_path / "seg.npy", blocks(gap=1))
    refused(tmp_path, "geometry.file: no two labels touch: connectivity = 'contacts' "
                      "gives no bar",
            {"type": "labels", "file": "seg.npy", "connectivity": "contacts"})
    refused(tmp_path, "geometry.connectivity: = 'voronoi': must be one of 'delaunay', "
                      "'contacts'",
            {"type": "labels", "file": "seg.npy", "connectivity": "voronoi"})


# -- mapped CSV columns ---------------------------------------------------------------

def test_a_column_mapping_and_a_scale_reproduce_the_plain_csv_run(tmp_path):
    P = make_tissue(40, "rect", "random", seed=5, jitter=0.1, spacing=1.0)
    np.savetxt(tmp_path / "plain.csv", P, delimiter=",", fmt="%.17g", header="x,y",
               comments="")
    pixel = 0.65
    labels = 100 + 3 * np.arange(len(P))
    table = np.column_stack([labels, P[:, 1] / pixel, np.ones(len(P)), P[:, 0] / pixel])
    np.savetxt(tmp_path / "nuclei.csv", table, delimiter=",", fmt="%.17g",
               header="label,centroid-0,area,centroid-1", comments="")
    plain = scene(tmp_path, {"type": "points", "file": "plain.csv"}, law=ACTIVE)
    mapped = scene(tmp_path, {"type": "points", "file": "nuclei.csv", "scale": pixel,
                              "columns": {"x": "centroid-1", "y": "centroid-0",
                                          "label": "label"}}, law=ACTIVE)
    np.testing.assert_allclose(mapped.geometry.X, plain.geometry.X, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(mapped.geometry.bars, plain.geometry.bars)
    np.testing.assert_array_equal(mapped.geometry.labels, labels)
    assert plain.geometry.labels is None
    # the fixed-step theta-scheme takes the same steps on both: differences are round-off
    a, b = (daetissue.simulate(s, method="theta", dt=0.05) for s in (plain, mapped))
    assert a.success and b.success
    np.testing.assert_allclose(b.force, a.force, rtol=1e-9, atol=1e-13)


def test_bad_csv_columns_are_refused_in_one_line(tmp_path):
    (tmp_path / "n.csv").write_text("label,cx,cy\n1,0,0\n2,1,0\n3,0,oops\n")
    geometry = {"type": "points", "file": "n.csv"}
    refused(tmp_path, "geometry.columns.x: = 'centroid-1': no such column in n.csv "
                      "(columns: label, cx, cy)",
            {**geometry, "columns": {"x": "centroid-1", "y": "cy"}})
    refused(tmp_path, "geometry.file: n.csv, line 4, column 'cy': 'oops' is not a number",
            {**geometry, "columns": {"x": "cx", "y": "cy"}})
    refused(tmp_path, "geometry.columns.w: unknown column role (allowed: x, y, z, label)",
            {**geometry, "columns": {"x": "cx", "y": "cy", "w": "label"}})
    refused(tmp_path, "geometry.columns.y: missing (x and y are needed)",
            {**geometry, "columns": {"x": "cx"}})


# -- measured traces ------------------------------------------------------------------

def test_kinks_of_a_sampled_ramp_and_hold_are_its_knots():
    t = np.linspace(0.0, 10.0, 201)
    v = np.interp(t, [0, 2, 6, 10], [0, 0.1, 0.1, 0.04])
    np.testing.assert_array_equal(t[breakpoints(t, v)], [0, 2, 6, 10])


def test_a_trace_driven_run_equals_the_protocol_typed_as_knots(tmp_path):
    t = np.linspace(0.0, 4.0, 81)
    percent = np.interp(t, [0.0, 1.0, 4.0], [0.0, 5.0, 2.0])
    np.savetxt(tmp_path / "trace.csv", np.column_stack([t, percent, 0 * t]), delimiter=",",
               fmt="%.17g", header="time_s,stretch,force_uN", comments="")
    grid = {"type": "grid", "nx": 3, "ny": 3}
    knots = scene(tmp_path, grid, law=ACTIVE,
                  protocol={"strain": [[0.0, 0.0], [1.0, 0.05], [4.0, 0.02]], "end": 5.0})
    trace = scene(tmp_path, grid, law=ACTIVE,
                  protocol={"strain_file": "trace.csv", "end": 5.0, "scale": 0.01,
                            "columns": {"t": "time_s", "value": "stretch"}})
    assert len(trace.protocol.phases) == len(knots.protocol.phases) == 3
    every = scene(tmp_path, grid, law=ACTIVE,
                  protocol={"strain_file": "trace.csv", "end": 5.0, "scale": 0.01,
                            "breakpoints": "all"})
    assert len(every.protocol.phases) == 81        # 80 intervals and the hold
    a, b = daetissue.simulate(knots), daetissue.simulate(trace)
    np.testing.assert_allclose(b.strain, a.strain, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.force, a.force, rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("text, expected", [
    ("t,v\n0,0\n1,0.1\n1,0.2\n", "trace.csv, line 4: t = 1 is not after t = 1 (times must "
                                 "increase)"),
    ("t,v\n0,0\n1,nan\n", "trace.csv, line 3: v = 'nan' is not a finite number"),
    ("t,v\n0.5,0\n1,0.1\n", "trace.csv, line 2: the trace starts at t = 0.5; it must start "
                            "at t = 0"),
    ("t,v\n0,0\n1,x\n", "trace.csv, line 3: v = 'x' is not a number"),
])
def test_bad_traces_are_refused_with_the_line_number(tmp_path, text, expected):
    (tmp_path / "trace.csv").write_text(text)
    message = refused(tmp_path, expected, {"type": "bar"},
                      protocol={"strain_file": "trace.csv"})
    assert "protocol.strain_file: " in message


# -- units ----------------------------------------------------------------------------

def test_units_and_the_monolayer_stress_scale(tmp_path):
    grid = {"type": "grid", "nx": 3, "ny": 4, "spacing": 2.0}
    s = scene(tmp_path, grid, units={"length": "um", "time": "s", "stress": "Pa",
                                     "thickness": 5.0})
    # the driven (top) row spans x = 0 .. 4: stress = force / (4 um x 5 um)
    assert s.stress_scale == pytest.approx(1 / 20.0, rel=1e-15)
    assert s.units == {"length": "um", "time": "s", "stress": "Pa", "thickness": 5.0,
                       "force": "pN"}
    plain = scene(tmp_path, grid)
    assert plain.stress_scale is None and plain.units["length"] is None


@pytest.mark.parametrize("units, expected", [
    ({"length": "inch"}, "units.length: = 'inch': unknown unit (one of m, mm, um, nm)"),
    ({"length": "um", "stress": "psi"}, "units.stress: = 'psi': unknown unit (one of Pa, "
                                        "kPa, MPa)"),
    ({"thickness": 5.0}, "units.thickness: needs units.length"),
    ({"length": "um", "mass": "g"}, "units.mass: unknown key"),
])
def test_unknown_units_are_refused(tmp_path, units, expected):
    refused(tmp_path, expected, {"type": "grid", "nx": 2, "ny": 2}, units=units)


def test_a_thickness_on_one_bar_is_refused(tmp_path):
    refused(tmp_path, "units.thickness: the driven boundary (1 node) has no length across "
                      "the stretch", {"type": "bar"},
            units={"length": "um", "thickness": 5.0})


# -- per-bar parameters ----------------------------------------------------------------

def test_regions_give_the_bars_whose_midpoint_satisfies_the_predicate(tmp_path):
    law = {**ACTIVE, "region": [{"where": {"x_below": 1.0}, "k": 2.0},
                                {"where": {"y_above": 2.0, "x_below": 1.0}, "gamma": 0.5}]}
    s = scene(tmp_path, {"type": "grid", "nx": 3, "ny": 3}, law=law)
    X, bars = s.geometry.X, s.geometry.bars
    mid = X[bars].mean(axis=1)
    k = np.where(mid[:, 0] <= 1.0, 2.0, 1.0)
    gamma = np.where((mid[:, 0] <= 1.0) & (mid[:, 1] >= 2.0), 0.5, 0.2)
    assert s.law.param_names == ("k", "gamma", "ec")
    np.testing.assert_array_equal(s.bar_params, np.column_stack([k, gamma, 0 * k]))
    assert scene(tmp_path, {"type": "grid", "nx": 3, "ny": 3}, law=ACTIVE).bar_params is None


def test_bar_parameters_from_a_file(tmp_path):
    geometry = {"type": "grid", "nx": 2, "ny": 2}
    n = 5
    (tmp_path / "params.csv").write_text("gamma\n" + "\n".join(f"{0.1 * i}" for i in
                                                              range(n)) + "\n")
    s = scene(tmp_path, geometry, law={**ACTIVE, "bar_parameters": "params.csv"})
    np.testing.assert_array_equal(s.bar_params[:, 1], 0.1 * np.arange(n))
    np.testing.assert_array_equal(s.bar_params[:, 0], np.ones(n))
    (tmp_path / "params.csv").write_text("gamma\n0.1\n0.2\n")
    refused(tmp_path, "law.bar_parameters: params.csv: 2 rows for 5 bars", geometry,
            law={**ACTIVE, "bar_parameters": "params.csv"})
    (tmp_path / "params.csv").write_text("k\n1\n1\n-1\n1\n1\n")
    refused(tmp_path, "law.bar_parameters: params.csv, line 4: k = -1 breaks the law's "
                      "rule (positive)", geometry,
            law={**ACTIVE, "bar_parameters": "params.csv"})


def test_region_refusals(tmp_path):
    grid = {"type": "grid", "nx": 3, "ny": 3}
    refused(tmp_path, "law.region[0].where: = {'x_below': -1.0}: selects no bar (bar "
                      "midpoints span x 0..2, y 0..2)", grid,
            law={**ACTIVE, "region": [{"where": {"x_below": -1.0}, "k": 2.0}]})
    refused(tmp_path, "law.region[0].eta: not a parameter of this active law (its "
                      "parameters: k, gamma, ec)", grid,
            law={**ACTIVE, "region": [{"where": {"x_below": 1.0}, "eta": 2.0}]})
    refused(tmp_path, "law.region[0].k: = -2: must be > 0", grid,
            law={**ACTIVE, "region": [{"where": {"x_below": 1.0}, "k": -2.0}]})
    refused(tmp_path, "law.region[0].where.w_below: unknown predicate", grid,
            law={**ACTIVE, "region": [{"where": {"w_below": 1.0}, "k": 2.0}]})


def test_regions_of_a_generalized_law_use_its_parameter_names(tmp_path):
    law = {"type": "generalized", "k_spring": 0.5,
           "branch": [{"type": "maxwell", "k": 1.0, "eta": 2.0},
                      {"type": "active", "k": 1.0, "gamma": 0.1}],
           "region": [{"where": {"y_below": 0.5}, "1.gamma": 0.3, "k_spring": 1.5}]}
    s = scene(tmp_path, {"type": "grid", "nx": 2, "ny": 3}, law=law)
    names = s.law.param_names
    low = s.geometry.X[s.geometry.bars].mean(axis=1)[:, 1] <= 0.5
    assert low.sum() == 4               # the bottom row, its two verticals and diagonal
    np.testing.assert_array_equal(s.bar_params[low, names.index("1.gamma")], 0.3)
    np.testing.assert_array_equal(s.bar_params[~low, names.index("1.gamma")], 0.1)
    np.testing.assert_array_equal(s.bar_params[low, names.index("k_spring")], 1.5)


def _truss_force(X, bars, k, fixed, driven, strain, axis=1):
    """Independent reference: the linear truss, K = sum k/L0 n n^T per bar, solved for
    the free nodes with the fixed and driven nodes prescribed; the reaction on the
    driven nodes along ``axis``."""
    n, dim = X.shape
    d = X[bars[:, 1]] - X[bars[:, 0]]
    L0 = np.linalg.norm(d, axis=1)
    nn = d / L0[:, None]
    K = np.zeros((n * dim, n * dim))
    for b, (i, j) in enumerate(bars):
        kb = k[b] / L0[b] * np.outer(nn[b], nn[b])
        for p, q, sgn in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            K[p * dim:(p + 1) * dim, q * dim:(q + 1) * dim] += sgn * kb
    u = np.zeros(n * dim)
    H = X[driven, axis].mean() - X[fixed, axis].mean()
    u[driven * dim + axis] = strain * H
    prescribed = np.zeros(n * dim, bool)
    prescribed[np.concatenate([fixed * dim + a for a in range(dim)])] = True
    prescribed[np.concatenate([driven * dim + a for a in range(dim)])] = True
    free = ~prescribed
    u[free] = np.linalg.solve(K[np.ix_(free, free)], -K[np.ix_(free, prescribed)]
                              @ u[prescribed])
    return (K @ u)[driven * dim + axis].sum()


def test_two_regions_with_k_doubled_in_one_half_stiffen_as_the_truss_does(tmp_path):
    grid = {"type": "grid", "nx": 3, "ny": 4}
    half = {**ELASTIC, "region": [{"where": {"x_below": 1.0}, "k": 2.0}]}
    strain = 1e-6
    protocol = {"strain": [[0.0, 0.0], [1.0, strain]], "end": 1.0}
    two = scene(tmp_path, grid, law=half, protocol=protocol)
    one = scene(tmp_path, grid, protocol=protocol)
    g, b = two.geometry, two.boundary
    expected = [_truss_force(g.X, g.bars, k, b.fixed, b.driven, strain)
                for k in (two.bar_params[:, 0], np.ones(g.n_bars))]
    ratio = expected[0] / expected[1]
    assert 1.2 < ratio < 2.0            # stiffer, not twice: half the bars are doubled
    run = lambda s: daetissue.simulate(s, rtol=1e-10, atol=1e-14).force[-1]
    uniform = run(one)                  # the reference is right where no hook is needed
    assert uniform == pytest.approx(expected[1], rel=1e-4)
    assert run(two) == pytest.approx(expected[0], rel=1e-4)
    assert run(two) / uniform == pytest.approx(ratio, rel=1e-4)


# -- Scene.updated and [output] fields_every -------------------------------------------

def test_updated_accepts_the_fit_spellings_and_refuses_others(tmp_path):
    law = {"type": "generalized", "k_spring": 0.5,
           "branch": [{"type": "maxwell", "k": 1.0, "eta": 2.0},
                      {"type": "active", "k": 1.0, "gamma": 0.1}]}
    s = scene(tmp_path, {"type": "bar"}, law=law)
    from daetissue.apps.fitting import scene_key

    u = s.updated({scene_key("1.gamma"): 0.3, scene_key("k_spring"): 0.7,
                   "protocol.end": 4.0})
    assert u.law.params["1.gamma"] == 0.3 and u.law.params["k_spring"] == 0.7
    assert u.protocol.end == 4.0
    for bad in ("law.branch.1.gamma", "law..k", "k", "law.k_spring.x", "law.branch[x].k"):
        with pytest.raises(SceneError) as info:
            s.updated({bad: 0.1})
        message = str(info.value)
        assert f"{bad}: " in message and "\n" not in message
        assert "accepted: 'section.key' (law.k, protocol.end)" in message or \
               "is a value, not a table" in message, message
    with pytest.raises(SceneError, match=r"law.branch\[5\].k: no entry branch\[5\] "
                                         r"\(the scene has 2 branch tables\)"):
        s.updated({"law.branch[5].k": 1.0})


def test_fields_every(tmp_path):
    s = scene(tmp_path, {"type": "bar"}, output={"every": 0.1, "fields_every": 0.5})
    assert s.fields_every == 0.5
    assert scene(tmp_path, {"type": "bar"}).fields_every is None
    refused(tmp_path, "output.fields_every: = -1: must be > 0", {"type": "bar"},
            output={"fields_every": -1.0})


def test_a_plain_csv_drops_a_stray_centre_only_when_asked(tmp_path, caplog):
    P = np.array([[x, y] for y in range(4) for x in range(4)], float)
    P = np.vstack([P, [[40.0, 1.5]]])            # far away: only flat triangles reach it
    np.savetxt(tmp_path / "c.csv", P, delimiter=",", header="x,y", comments="")
    refused(tmp_path, "geometry.file: the cell centre on line 18 (x = 40, y = 1.5) is left "
                      "without a bar", {"type": "points", "file": "c.csv"})
    with caplog.at_level(logging.WARNING, logger="daetissue.scene"):
        s = scene(tmp_path, {"type": "points", "file": "c.csv", "isolated": "drop"})
    assert caplog.records[-1].getMessage().endswith(
        "geometry.file: dropped 1 of 17 cells: lines 18 left without a bar by the "
        "boundary filter r/R < 0.2")
    np.testing.assert_array_equal(s.geometry.X, P[:16])


def test_run_directory_carries_labels_units_and_stress(tmp_path):
    """End to end (needs the recorder hooks): fields.npz's labels, summary.json's units,
    series.csv's stress = force x stress_scale, moduli.csv's E = G x stress_scale."""
    image = blocks((3, 4), (6, 6), gap=1)
    np.save(tmp_path / "seg.npy", image)
    s = scene(tmp_path, {"type": "labels", "file": "seg.npy", "pixel_size": 2.0},
              law={**ACTIVE, "type": "active"},
              protocol={"strain": [[0.0, 0.0], [1.0, 0.02]], "end": 5.0,
                        "oscillation": {"amplitude": 0.001, "frequency": 1.0,
                                        "start": 1.0, "end": 5.0}},
              boundary={"fixed": "bottom", "driven": "top", "direction": "y",
                        "tolerance": 1.0},
              output={"every": 0.05},
              units={"length": "um", "time": "s", "stress": "Pa", "thickness": 4.0})
    # the centres of the driven row lie at x = 2.5 .. 23.5 pixels: 42 um across
    assert s.stress_scale == pytest.approx(1 / (42.0 * 4.0), rel=1e-12)
    import json

    result = daetissue.simulate(s, out=tmp_path / "run")
    assert result.success
    with np.load(tmp_path / "run" / "fields.npz") as f:
        np.testing.assert_array_equal(f["labels"], np.arange(1, 13))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["units"]["stress"] == "Pa" and summary["units"]["force"] == "pN"
    series = np.genfromtxt(tmp_path / "run" / "series.csv", delimiter=",", names=True)
    np.testing.assert_allclose(series["stress"], series["force"] * s.stress_scale,
                               rtol=1e-12, atol=1e-300)
    moduli = np.genfromtxt(tmp_path / "run" / "moduli.csv", delimiter=",", names=True)
    np.testing.assert_allclose(moduli["E_storage"], moduli["G_storage"] * s.stress_scale,
                               rtol=1e-12)
    np.testing.assert_allclose(moduli["E_loss"], moduli["G_loss"] * s.stress_scale,
                               rtol=1e-12)
