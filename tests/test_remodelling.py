"""Remodelling runs (issue 13): the bars follow the r/R-filtered Delaunay triangulation
of the current positions, changes located as roots by IDA and by the staggered update
of the theta-scheme; global bar ids, ``alive``, NaN, events and topology.csv.

Every expected number is computed here independently: the flip time of four
prescribed centres by brentq on the in-circle determinant, the rule's bars by SciPy's
Delaunay and the r/R filter written out below, the force before and after a change
from the Maxwell ODE of each bar solved by solve_ivp.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.spatial import Delaunay

import daetissue
from daetissue.dae.topology import HOLD_MARGIN, RATIO_MARGIN
from daetissue.results.rundir import read_summary
from daetissue.errors import DaetissueError
from daetissue.results.rundir import StreamedFields
from daetissue.scene.synthetic import make_tissue

MAXWELL = {"type": "maxwell", "k": 1.0, "eta": 2.0}
FILTER = 0.2
# four centres: two fixed at the bottom, two driven upwards; not an isosceles trapezoid
FOUR = np.array([[0.0, 0.0], [1.0, 0.0], [1.3, 0.64], [-0.14, 0.91]])
FOUR_FILTER = 0.05
RATE = 0.8                          # strain per second of the four-centre ramp


def remodelling_scene(data, tol=FILTER, boundary=True):
    """A scene with ``[remodelling]`` (its r/R threshold is ``geometry.filter``)."""
    scene = daetissue.scene_from_dict({**data, "remodelling": {"boundary": boundary}})
    assert scene.remodelling.tol == tol
    return scene


def points_data(tmp_path, P, law=MAXWELL, boundary=None, protocol=None, output=None,
                filter=FILTER, name="cells"):
    path = tmp_path / f"{name}.csv"
    np.savetxt(path, P, delimiter=",", header="x,y", comments="", fmt="%.17g")
    return {"geometry": {"type": "points", "file": str(path), "filter": filter},
            "law": law,
            "boundary": boundary or {"fixed": "bottom", "driven": "top", "direction": "y"},
            "protocol": protocol, "output": output or {"every": 0.1}}


# -- the rule, written out independently -------------------------------------------------
def ratio(x, tri):
    V = x[tri]
    a = np.linalg.norm(V[:, 1] - V[:, 2], axis=1)
    b = np.linalg.norm(V[:, 2] - V[:, 0], axis=1)
    c = np.linalg.norm(V[:, 0] - V[:, 1], axis=1)
    return (b + c - a) * (c + a - b) * (a + b - c) / (2 * a * b * c)


def rule_bars(x, tol):
    """Edges of the Delaunay triangulation of x after the repeated r/R boundary filter."""
    tri = Delaunay(x).simplices
    r = ratio(x, tri)
    keep = np.ones(len(tri), bool)
    while True:
        k = np.flatnonzero(keep)
        t = tri[k]
        edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        _, inverse, count = np.unique(edges, axis=0, return_inverse=True,
                                      return_counts=True)
        boundary = (count[inverse.ravel()] == 1).reshape(3, -1).any(axis=0)
        drop = boundary & (r[k] < tol)
        if not drop.any():
            break
        keep[k[drop]] = False
    t = tri[keep]
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    return {tuple(e) for e in np.unique(edges, axis=0).tolist()}


def quads_of(tri):
    """Interior edges of counterclockwise triangles as rows (a, b, c, d): triangles
    (a, b, c) and (b, a, d), and the rows of those two triangles."""
    side = {}
    for k, t in enumerate(tri.tolist()):
        for u, v, w in ((t[0], t[1], t[2]), (t[1], t[2], t[0]), (t[2], t[0], t[1])):
            side[(u, v)] = (k, w)
    rows = [(u, v, w, side[(v, u)][1], k, side[(v, u)][0])
            for (u, v), (k, w) in side.items() if (v, u) in side and u < v]
    rows = np.array(rows, np.int64).reshape(-1, 6)
    return rows[:, :4], rows[:, 4:]


def incircle_values(x, quads):
    """-incircle(a, b, c, d) / (|ab|^2 |cd|^2) per row: > 0 while edge a-b is Delaunay."""
    a, b, c, d = (x[quads[:, k]] for k in range(4))
    ad, bd, cd = a - d, b - d, c - d
    cross = lambda p, q: p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
    sq = lambda p: (p * p).sum(axis=1)
    det = sq(ad) * cross(bd, cd) - sq(bd) * cross(ad, cd) + sq(cd) * cross(ad, bd)
    return -det / (sq(b - a) * sq(d - c))


def rule_bars_within(x, tol, alive, margin=HOLD_MARGIN, ratio_margin=RATIO_MARGIN):
    """The stated rule where it cycles (docs/remodelling.md, "Where the rule cycles"),
    computed independently: the bars of the Delaunay triangulation of x with edges a-b
    flipped to c-d where a-b's quadrilateral is within ``margin`` of cocircular
    (0 <= value <= margin), then the repeated r/R filter, in which a triangle with r/R
    within ``ratio_margin`` of ``tol`` may be kept or removed.  The choices are read
    off ``alive`` (a set of bars): the bars it returns equal ``alive`` exactly when
    ``alive`` is the rule's up to such near-ties.  Also returns the largest value of a
    flipped edge and the number of flips and free filter decisions used."""
    tri = Delaunay(x).simplices.astype(np.int64)
    P = x[tri]
    u, v = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    turn = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    tri[turn < 0] = tri[turn < 0][:, [1, 0, 2]]
    worst, flips = 0.0, 0
    while True:
        quads, sides = quads_of(tri)
        value = incircle_values(x, quads)
        ab = [tuple(sorted(q)) not in alive for q in quads[:, :2].tolist()]
        cd = [tuple(sorted(q)) in alive for q in quads[:, 2:].tolist()]
        candidate = np.flatnonzero(np.array(ab) & np.array(cd) & (value <= margin))
        if candidate.size == 0:
            break
        e = candidate[0]
        a, b, c, d = quads[e]
        tri[sides[e, 0]], tri[sides[e, 1]] = (a, d, c), (b, c, d)
        worst, flips = max(worst, value[e]), flips + 1
    r = ratio(x, tri)
    edges_of = lambda t: np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]),
                                 axis=1)
    in_alive = np.array([tuple(e) in alive for e in edges_of(tri).tolist()]).reshape(3, -1)
    # near tol, a triangle is removed (once exposed) if and only if a bar of it is not
    # alive; elsewhere if and only if r/R < tol
    near = np.abs(r - tol) <= ratio_margin
    removable = np.where(near, ~in_alive.all(axis=0), r < tol)
    keep = np.ones(len(tri), bool)
    while True:
        k = np.flatnonzero(keep)
        _, inverse, count = np.unique(edges_of(tri[k]), axis=0, return_inverse=True,
                                      return_counts=True)
        exposed = (count[inverse.ravel()] == 1).reshape(3, -1).any(axis=0)
        drop = exposed & removable[k]
        if not drop.any():
            break
        keep[k[drop]] = False
    bars = {tuple(e) for e in np.unique(edges_of(tri[keep]), axis=0).tolist()}
    return bars, worst, flips, int((removable != (r < tol)).sum())


def incircle(a, b, c, d):
    """> 0 when d is inside the circle through a, b, c (counter-clockwise)."""
    ad, bd, cd = a - d, b - d, c - d
    cross = lambda p, q: p[0] * q[1] - p[1] * q[0]
    return ad @ ad * cross(bd, cd) - bd @ bd * cross(ad, cd) + cd @ cd * cross(ad, bd)


def four_positions(u):
    x = FOUR.copy()
    x[2:, 1] += u
    return x


H_FOUR = FOUR[2:, 1].mean() - FOUR[:2, 1].mean()


def flip_time():
    """When the four centres become cocircular (the driven pair lifted by RATE t H)."""
    g = lambda t: incircle(*four_positions(RATE * t * H_FOUR)[[0, 1, 2, 3]])
    return brentq(g, 0.05, 1.0, xtol=1e-14)


def four_scene(tmp_path, protocol=None, output=None):
    protocol = protocol or {"strain": [[0.0, 0.0], [1.0, RATE]], "end": 1.0}
    return remodelling_scene(points_data(
        tmp_path, FOUR, boundary={"fixed": [0, 1], "driven": [2, 3], "direction": "y"},
        protocol=protocol, output=output or {"every": 0.05}, filter=FOUR_FILTER,
        name="four"), tol=FOUR_FILTER)


def events_of(result, kind):
    return [e for e in result.events if e[1] == kind]


# -- four prescribed centres -----------------------------------------------------------
def test_four_centres_flip_at_the_cocircularity_time(tmp_path):
    t_flip = flip_time()
    scene = four_scene(tmp_path)
    result = daetissue.simulate(scene, "ida", rtol=1e-10, atol=1e-12, out=tmp_path / "ida")
    assert result.success, result.message
    removed, added = events_of(result, "bar_removed"), events_of(result, "bar_added")
    assert len(removed) == len(added) == 1
    assert abs(removed[0][0] - t_flip) < 1e-8 and added[0][0] == removed[0][0]
    # the diagonal 1-3 of t = 0 gives way to 0-2; ids: the initial bars, then the new one
    assert removed[0][3] == "1-3" and added[0][3] == "0-2"
    assert added[0][2] == len(scene.geometry.bars)
    assert [tuple(b) for b in result.bars[removed[0][2]:removed[0][2] + 1]] == [(1, 3)]
    after = result.fields_t > t_flip
    assert np.array_equal(result.alive[:, removed[0][2]], ~after)
    assert np.array_equal(result.alive[:, added[0][2]], after)
    assert np.isnan(result.states["ev"][after, removed[0][2]]).all()
    assert np.isnan(result.states["ev"][~after, added[0][2]]).all()
    summary = read_summary(tmp_path / "ida")
    assert (summary["topology_changes"], summary["bars_removed"], summary["bars_added"]) \
        == (1, 1, 1)
    # the staggered theta-scheme flips at the end of the step in which it happened
    fixed = daetissue.simulate(scene, "theta", dt=0.01)
    t_theta = events_of(fixed, "bar_removed")[0][0]
    assert t_flip <= t_theta < t_flip + 0.01 + 1e-12


def maxwell_bar_ev(i, j, t_end, x_of_t, L0):
    """ev(t_end) of a Maxwell bar between prescribed nodes i, j (eta evdot = k ee)."""
    k, eta = MAXWELL["k"], MAXWELL["eta"]

    def rhs(t, ev):
        x = x_of_t(t)
        l = np.linalg.norm(x[j] - x[i])
        return [k * ((l - L0) / L0 - ev[0]) / eta]
    return solve_ivp(rhs, (0.0, t_end), [0.0], rtol=1e-12, atol=1e-14).y[0, -1]


def driven_force(x, bars, ev, X):
    """The reaction on the driven nodes (2, 3) along y, positive in traction."""
    total = 0.0
    for (i, j), e in zip(bars, ev):
        L0 = np.linalg.norm(X[j] - X[i])
        d = x[j] - x[i]
        l = np.linalg.norm(d)
        N = MAXWELL["k"] * ((l - L0) / L0 - e)
        for node, sign in ((j, 1.0), (i, -1.0)):
            if node >= 2:
                total += N * sign * d[1] / l
    return total


def test_force_jump_is_that_of_the_rule(tmp_path):
    """force_before / force_after of topology.csv against the bars' ODEs solved apart and
    the transfer rule applied to their states at the flip: the jump is the rule's."""
    from daetissue.dae.transfer import transfer_states

    t_flip = flip_time()
    scene = four_scene(tmp_path)
    result = daetissue.simulate(scene, "ida", rtol=1e-10, atol=1e-12, out=tmp_path / "r")
    assert result.success, result.message
    rows = np.loadtxt(tmp_path / "r" / "topology.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape == (1, 5) and rows[0, 3:].tolist() == [1, 1]
    t_row = rows[0, 0]
    x_of_t = lambda t: four_positions(RATE * t * H_FOUR)
    X = FOUR
    old = [tuple(b) for b in scene.geometry.bars.tolist()]
    ev_old = np.array([maxwell_bar_ev(i, j, t_row, x_of_t, np.linalg.norm(X[j] - X[i]))
                       if (i < 2) != (j < 2) else 0.0 for i, j in old])
    x = x_of_t(t_row)
    new = sorted(rule_bars(x_of_t(t_flip + 1e-6), FOUR_FILTER))
    ev_new = transfer_states(x, np.array(old), ev_old[:, None], ("ev",), np.array(new))[:, 0]
    before, after = driven_force(x, old, ev_old, X), driven_force(x, new, ev_new, X)
    assert abs(rows[0, 1] - before) < 1e-7 * abs(before)
    assert abs(rows[0, 2] - after) < 1e-7 * abs(before)
    assert abs(after - before) > 1e-3 * abs(before)        # a jump worth the name


def test_ida_and_staggered_theta_agree_to_first_order(tmp_path):
    """The staggered update flips up to one step late: the flip time and the force at
    the end converge to IDA's at order 1 in dt (measured, with theta = 1/2).  The steps
    are chosen so that the flip falls in the middle of one (t_flip = (n + 1/2) dt, no
    output in between): the lag is dt/2 at every dt."""
    scene = four_scene(tmp_path, output={"every": 1.0})
    ida = daetissue.simulate(scene, "ida", rtol=1e-10, atol=1e-12)
    t_ida = events_of(ida, "bar_removed")[0][0]
    errors = []
    for dt in (t_ida / (n + 0.5) for n in (25, 50, 100)):
        fixed = daetissue.simulate(scene, "theta", dt=dt, theta=0.5)
        assert fixed.success, fixed.message
        assert 0 <= events_of(fixed, "bar_removed")[0][0] - t_ida <= dt + 1e-12
        errors.append(abs(fixed.force[-1] - ida.force[-1]))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 0.7) & (orders < 1.4)), (errors, orders)


# -- an irregular tissue ------------------------------------------------------------------
@pytest.fixture(scope="module")
def stretched(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stretched")
    P = make_tissue(80, packing="random", seed=3, jitter=0.1)
    scene = remodelling_scene(points_data(
        tmp, P, protocol={"strain": [[0.0, 0.0], [2.0, 0.4]], "end": 2.5}))
    runs = {"ida": daetissue.simulate(scene, "ida", out=tmp / "ida", keep_fields=False),
            "theta": daetissue.simulate(scene, "theta", dt=0.01, out=tmp / "theta")}
    return scene, tmp, runs


@pytest.mark.parametrize("method", ["ida", "theta"])
def test_alive_bars_are_the_rule_of_the_positions(stretched, method):
    scene, tmp, runs = stretched
    assert runs[method].success, runs[method].message
    with np.load(tmp / method / "fields.npz") as f:
        bars, alive, x = f["bars"], f["alive"], f["x"]
        ev = f["ev"]
        assert alive.dtype == bool and alive.shape == (len(f["t"]), len(bars))
    assert [tuple(b) for b in bars[:len(scene.geometry.bars)].tolist()] == \
        [tuple(b) for b in scene.geometry.bars.tolist()]
    assert len({tuple(b) for b in bars.tolist()}) <= len(bars)
    for k in range(len(x)):
        assert {tuple(b) for b in bars[alive[k]].tolist()} == rule_bars(x[k], FILTER), k
    assert np.isnan(ev[~alive]).all() and np.isfinite(ev[alive]).all()
    assert alive[-1].sum() != alive[0].sum() or (~alive).any()     # the bars did change
    summary = read_summary(tmp / method)
    events = np.genfromtxt(tmp / method / "events.csv", delimiter=",", names=True,
                           dtype=None, encoding=None)
    kinds = list(events["kind"])
    assert summary["bars_removed"] == kinds.count("bar_removed") > 0
    assert summary["bars_added"] == kinds.count("bar_added") == len(bars) - len(
        scene.geometry.bars)
    for row in events[events["kind"] == "bar_added"]:
        assert row["detail"] == "-".join(map(str, bars[row["bar"]]))


def test_streamed_and_in_memory_fields_agree(stretched, tmp_path):
    """``keep_fields=False`` (parts that grow with the bars) writes the same fields.npz
    as the run kept in memory."""
    scene, tmp, runs = stretched
    again = daetissue.simulate(scene, "ida", out=tmp_path / "mem")
    with np.load(tmp / "ida" / "fields.npz") as a, np.load(tmp_path / "mem" /
                                                          "fields.npz") as b:
        assert set(a.files) == set(b.files)
        for name in a.files:
            assert np.array_equal(a[name], b[name], equal_nan=True), name
    assert again.alive.shape == runs["ida"].alive.shape


def test_streamed_parts_pad_rows_that_grow(tmp_path):
    parts = StreamedFields(tmp_path)
    parts.append({"v": np.ones((2, 3))})
    parts.append({"v": np.full((1, 3), 7.0)}, provisional=True)
    parts.append({"v": np.full((1, 5), 2.0)})          # replaces the provisional row
    got = parts.arrays(pad=np.nan)["v"]
    want = np.array([[1, 1, 1, np.nan, np.nan]] * 2 + [[2.0] * 5])
    assert np.array_equal(got, want, equal_nan=True)
    with pytest.raises(ValueError):
        parts.arrays()
    parts.close()


# -- hard cases -----------------------------------------------------------------------
def shear_strain(data, shear):
    """The protocol strain that moves the top by ``shear`` x the height: the scene's
    strain is the displacement over H, the distance of the two sets' means along the
    stretch direction (here x, small), not the height."""
    scene = daetissue.scene_from_dict(data)
    b, X = scene.boundary, scene.geometry.X
    height = X[b.driven, 1].mean() - X[b.fixed, 1].mean()
    return shear * height / abs(b.H)


def test_simple_shear_of_a_monolayer(tmp_path):
    """50% simple shear (the top band moved along x by half the height): neighbours
    exchange, and the bars are the rule's at every output."""
    P = make_tissue(60, packing="random", seed=5, jitter=0.1)
    data = points_data(tmp_path, P, boundary={"fixed": "bottom", "driven": "top",
                                              "direction": "x"},
                       protocol={"strain": [[0.0, 0.0], [1.0, 1.0]], "end": 1.0},
                       output={"every": 0.1})
    strain = shear_strain(data, 0.5)
    data["protocol"] = {"strain": [[0.0, 0.0], [1.0, strain]], "end": 1.0}
    scene = remodelling_scene(data)
    result = daetissue.simulate(scene, "ida", out=tmp_path / "shear")
    assert result.success, result.message
    top = scene.boundary.driven
    moved = result.x[-1][top, 0] - scene.geometry.X[top, 0]
    height = scene.geometry.X[top, 1].mean() - scene.geometry.X[scene.boundary.fixed, 1].mean()
    assert abs(abs(moved.mean()) - 0.5 * height) < 1e-9 * height
    assert result.stats["topology_changes"] >= 5
    for k in range(len(result.fields_t)):
        assert {tuple(b) for b in result.bars[result.alive[k]].tolist()} == \
            rule_bars(result.x[k], FILTER)


def test_simultaneous_changes_are_one_event(tmp_path):
    """Two copies of the four centres side by side: both diagonals flip at the same
    instant, found by one root stop, logged as one change of two bars out and two in.
    (Not a mirror image: the quadrilateral across a mirror is an isosceles trapezoid,
    cocircular at every height, whose in-circle root is identically zero.)"""
    P = np.vstack([FOUR, FOUR + [2.6, 0.0]])
    scene = remodelling_scene(points_data(
        tmp_path, P, boundary={"fixed": [0, 1, 4, 5], "driven": [2, 3, 6, 7],
                               "direction": "y"},
        protocol={"strain": [[0.0, 0.0], [1.0, RATE]], "end": 1.0},
        filter=FOUR_FILTER, name="mirror"), tol=FOUR_FILTER)
    result = daetissue.simulate(scene, "ida", rtol=1e-10, atol=1e-12, out=tmp_path / "m")
    assert result.success, result.message
    rows = np.loadtxt(tmp_path / "m" / "topology.csv", delimiter=",", skiprows=1, ndmin=2)
    flips = rows[(rows[:, 3] == 2) & (rows[:, 4] == 2)]
    assert len(flips) >= 1
    removed = [e for e in events_of(result, "bar_removed") if e[0] == flips[0, 0]]
    assert sorted(e[3] for e in removed) == ["1-3", "5-7"]
    assert abs(flips[0, 0] - flip_time()) < 1e-8
    for k in range(len(result.fields_t)):
        assert {tuple(b) for b in result.bars[result.alive[k]].tolist()} == \
            rule_bars(result.x[k], FOUR_FILTER)


def test_oscillation_flips_the_same_edge_every_cycle(tmp_path):
    """The driven pair oscillates across the cocircular height: the diagonal flips
    there and back at every crossing, at the times brentq finds (two per cycle)."""
    amplitude, frequency, cycles = 0.1, 1.0, 3
    mean = RATE * flip_time() - 0.3 * amplitude           # below the flip, crossing it
    protocol = {"strain": [[0.0, 0.0], [0.5, mean]], "end": 0.5 + cycles,
                "oscillation": {"amplitude": amplitude, "frequency": frequency,
                                "start": 0.5}}
    scene = four_scene(tmp_path, protocol, {"every": 0.1})
    result = daetissue.simulate(scene, "ida", rtol=1e-10, atol=1e-12)
    assert result.success, result.message
    strain = lambda t: mean + amplitude * np.sin(2 * np.pi * frequency * (t - 0.5))
    g = lambda t: incircle(*four_positions(strain(t) * H_FOUR))
    grid = np.linspace(0.5, 0.5 + cycles, 601)
    values = np.array([g(t) for t in grid])
    crossings = [brentq(g, grid[k], grid[k + 1], xtol=1e-14)
                 for k in np.flatnonzero(values[:-1] * values[1:] < 0)]
    removed = events_of(result, "bar_removed")
    assert len(removed) == len(crossings) == 2 * cycles
    assert np.abs(np.array([e[0] for e in removed]) - crossings).max() < 1e-8
    assert [e[3] for e in removed] == ["1-3", "0-2"] * cycles
    assert result.stats["topology_changes"] == 2 * cycles


def test_square_lattice(tmp_path):
    """A square lattice: every square's four centres are cocircular, Delaunay is not
    unique, and the in-circle roots are zero (to rounding) at t = 0 and stay so while
    the squares stay rectangles.  The run neither stops on them nor fails; the bars
    it keeps have the rule's count at every output, and any bar where it differs from
    SciPy's choice is a diagonal of four centres cocircular to rounding."""
    n = 5
    P = np.array([[i, j] for j in range(n) for i in range(n)], float)
    scene = remodelling_scene(points_data(
        tmp_path, P, protocol={"strain": [[0.0, 0.0], [1.0, 0.2]], "end": 1.0},
        output={"every": 0.25}, name="lattice"))
    result = daetissue.simulate(scene, "ida")
    assert result.success, result.message
    for k in range(len(result.fields_t)):
        x = result.x[k]
        alive = {tuple(b) for b in result.bars[result.alive[k]].tolist()}
        rule = rule_bars(x, FILTER)
        assert len(alive) == len(rule)
        for i, j in alive ^ rule:
            # the other two corners of the square this diagonal crosses
            others = [m for m in range(len(x)) if m not in (i, j)
                      and abs(np.linalg.norm(x[m] - (x[i] + x[j]) / 2)
                              - np.linalg.norm(x[i] - x[j]) / 2) < 1e-6]
            assert len(others) == 2, (i, j)
            a, c = sorted(others)
            quad = x[[i, a, j, c]]
            area = 0.5 * np.cross(quad[1] - quad[0], quad[2] - quad[0])
            ccw = quad if area > 0 else quad[[0, 3, 2, 1]]
            assert abs(incircle(*ccw)) < 1e-9


def test_refusals(tmp_path):
    scene = four_scene(tmp_path)
    with pytest.raises(DaetissueError, match=r"\[remodelling\]: sensitivities"):
        daetissue.simulate(scene, "ida", sensitivities=["law.k"])
    with pytest.raises(DaetissueError, match=r"\[remodelling\]: a remodelling run cannot"):
        daetissue.simulate(scene, "ida", out=tmp_path / "x", resume=True)


def test_without_remodelling_nothing_changes(tmp_path):
    """The same scene without remodelling: no alive, no topology.csv, the bars of t = 0."""
    data = points_data(tmp_path, FOUR, boundary={"fixed": [0, 1], "driven": [2, 3],
                                                 "direction": "y"},
                       protocol={"strain": [[0.0, 0.0], [1.0, RATE]], "end": 1.0},
                       filter=FOUR_FILTER, name="plain")
    result = daetissue.simulate(daetissue.scene_from_dict(data), "ida", out=tmp_path / "p")
    with np.load(tmp_path / "p" / "fields.npz") as f:
        assert "alive" not in f.files
    assert not (tmp_path / "p" / "topology.csv").exists()
    assert result.alive is None and "topology_changes" not in result.summary()


@pytest.mark.parametrize("method", ["ida", "theta"])
def test_a_node_left_without_bars_is_detached(tmp_path, method):
    """A 3 x 3 lattice with a free node (10) outside its left side, in one triangle
    (3, 6, 10): stretched, the triangle flattens until the r/R filter removes it, which
    leaves node 10 without a bar (no equation: the equilibrium would be singular).  The
    node is detached (an event), held where it was, and the other bars stay the rule's."""
    P = np.array([[x, y] for y in (0.0, 0.5, 1.0) for x in (0.0, 1.0, 2.0)]
                 + [[2.5, 0.5], [-0.3, 0.75]], float)
    P[4] += [0.05, 0.03]
    data = points_data(tmp_path, P, boundary={"fixed": [0, 1, 2], "driven": [6, 7, 8],
                                              "direction": "y"},
                       protocol={"strain": [[0.0, 0.0], [0.45, 0.45]], "end": 0.45},
                       output={"every": 0.05})
    scene = remodelling_scene(data)
    result = (daetissue.simulate(scene, "ida", out=tmp_path / method) if method == "ida"
              else daetissue.simulate(scene, "theta", dt=0.005, out=tmp_path / method))
    assert result.success, result.message
    detached = [e for e in result.events if e[1] == "node_detached"]
    assert [e[3] for e in detached] == ["node 10"]
    t_off = detached[0][0]
    gone = {e[3] for e in result.events if e[1] == "bar_removed" and e[0] == t_off}
    assert gone == {"3-10", "6-10"}
    # the rule, independently: node 10 has bars before the detachment and none after
    for k, t in enumerate(result.fields_t):
        bars = rule_bars(result.x[k], FILTER)
        assert {tuple(b) for b in result.bars[result.alive[k]].tolist()} == bars, k
        assert any(10 in b for b in bars) == (t < t_off), k
    held = result.x[result.fields_t > t_off][:, 10]
    assert len(held) >= 2 and np.array_equal(held, np.repeat(held[:1], len(held), 0))
    assert read_summary(tmp_path / method)["nodes_detached"] == 1


@pytest.mark.parametrize("force_control", [False, True])
def test_assembled_system_is_the_graph(tmp_path, force_control):
    """A remodelling scene's System has no graph over its bars (daetissue.dae.assembled:
    numpy gathers, per-bar kernels over bar slots, scipy scatters); every evaluator and
    the condensed preconditioner's solve equal those of the CasADi graph of the same
    layout (an independent assembly of the same kernels), with and without the
    force-control row, on a tissue whose compiled kernels are padded (nb not a multiple
    of 128)."""
    from daetissue.dae.system import System

    P = make_tissue(80, packing="random", seed=3, jitter=0.1)
    data = points_data(tmp_path, P, protocol={"strain": [[0.0, 0.0], [2.0, 0.4]],
                                              "end": 2.0})
    if force_control:
        data["protocol"] = {"phase": [{"control": "force", "value": 0.01,
                                       "duration": 2.0}]}
    scene = remodelling_scene(data)
    graph = System(scene, assembled=False, force_control=force_control or None)
    flat = System(scene, force_control=force_control or None)
    assert flat.assembled and not graph.assembled and flat.nb % 128
    rng = np.random.default_rng(1)
    y, yd = rng.normal(size=graph.n) * 1e-2, rng.normal(size=graph.n) * 1e-2
    drive = np.array([0.05, 0.01, 0.7 if force_control else 0.0])
    close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-13,
                                                    atol=1e-14 * np.abs(b).max())
    for name in ("residual_eval", "observe_eval", "monitor_eval", "events_eval",
                 "drive_eval"):
        close(flat.evaluate(getattr(flat, name), y, yd, drive),
              graph.evaluate(getattr(graph, name), y, yd, drive))
    close(flat.blocks(y, yd, drive, 3.0)[0], graph.blocks(y, yd, drive, 3.0)[0])
    close(flat.jacobian(y, yd, drive, 3.0).toarray(),
          graph.jacobian(y, yd, drive, 3.0).toarray())
    solvers = [s.condensed_solver() for s in (flat, graph)]
    for s in solvers:
        s.setup(y, yd, drive, 3.0)
    r = rng.normal(size=graph.n)
    close(solvers[0].solve(r), solvers[1].solve(r))
    batch = [np.array([v, v]) for v in (y, yd, drive)]
    close(flat.evaluate_many(flat.f_observe, *batch),
          graph.evaluate_many(graph.f_observe, *batch))
