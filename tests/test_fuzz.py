"""Fuzzed scenes: every mutation of a valid scene runs or is refused in one line.

The bases are every scene of ``models/`` (the monolayer on the cells of its CSV inside
a 6 x 6 window) plus one phase protocol, each with its protocol cut to ``SHORT``
seconds so that an accepted mutant runs quickly.  A mutation deletes or renames a key,
gives it a value of another type, out of range, NaN or infinite, reorders, duplicates
or truncates a protocol table or phase list, or breaks the CSV of cell centres (bad
rows and columns, non-finite numbers, coincident or collinear or too few centres).

Each example must end in exactly one of
- a refusal: one :class:`SceneError` line that names the scene file and a key of the
  section mutated (or of a section that depends on it: the boundary sets on the
  geometry, the output times on the protocol's end);
- a run of the (short) protocol: a Result; or a stop, a :class:`SolverError` line or a
  failed Result with a one-line message;
- "accepted, long": a valid scene that asks for more than ``LONG`` seconds of protocol,
  ``MAX_ROWS`` output rows or ``MAX_BARS`` bars is not run (it is not an error to ask
  for a long run);
and never in another exception or a hang: hypothesis's deadline, and SIGALRM as a hard
limit.  ``DAETISSUE_FUZZ_EXAMPLES`` sets the number of examples (CI: 100, the same ones every
run), ``DAETISSUE_FUZZ_SEED`` draws others, ``DAETISSUE_FUZZ_COUNTS`` names a JSON file
that receives the counts (and a .log beside it, one line per example; docs/testing.md).
"""

import collections
import copy
import datetime
import json
import math
import os
from pathlib import Path
import signal
import tempfile
import tomllib

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

import daetissue  # noqa: E402
from daetissue.errors import SceneError, SolverError  # noqa: E402

from conftest import toml_text  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "models"
SHORT = 0.2                 # seconds of protocol in every base
LONG, MAX_ROWS = 5.0, 2000  # an accepted mutant asking for more is not run,
MAX_BARS = 3000             # nor one larger than the largest base (2433 bars)
EXAMPLES = int(os.environ.get("DAETISSUE_FUZZ_EXAMPLES", "100"))
SEED = os.environ.get("DAETISSUE_FUZZ_SEED")      # unset: the same examples every run
HARD_LIMIT = 120            # seconds per example (SIGALRM)
# a refusal may name a section that depends on the one mutated
DEPENDS = {"geometry": {"boundary"}, "protocol": {"output"}, "law": {"boundary"}}
COUNTS = collections.Counter()

PHASES = {"end": 1.0, "phase": [{"rate": 0.3, "duration": 0.1},
                                {"until": {"force_below": 0.9, "relative": True}},
                                {"control": "force", "duration": 0.05}]}


def shortened(protocol):
    """The protocol cut at SHORT seconds (knots after it dropped, one added there)."""
    p = copy.deepcopy(protocol)
    if "phase" in p:
        return p
    control = "strain" if "strain" in p else "force"
    knots = p[control]
    keep = [k for k in knots if k[0] < SHORT]
    value = np.interp(SHORT, [k[0] for k in knots], [k[1] for k in knots])
    p[control] = keep + [[SHORT, float(value)]]
    p["end"] = SHORT
    if "oscillation" in p:
        p["oscillation"] = dict(p["oscillation"], start=0.0, end=SHORT)
    return p


def bases(tmp):
    """(name, scene dict, CSV text or None) of every model, shortened; CSV files are
    written next to the scene, so ``file`` keeps its relative name."""
    out = []
    for path in sorted(MODELS.glob("*.toml")):
        data = tomllib.loads(path.read_text())
        data["protocol"] = shortened(data["protocol"])
        data["output"] = {"every": SHORT / 4}
        csv = None
        if data["geometry"]["type"] == "points":
            cells = np.loadtxt(MODELS / data["geometry"]["file"], delimiter=",", skiprows=1)
            window = cells[(cells[:, 0] < 6) & (cells[:, 1] < 6)]
            csv = "x,y\n" + "".join(f"{x:.6f},{y:.6f}\n" for x, y in window)
        out.append((path.stem, data, csv))
    phases = tomllib.loads((MODELS / "active_ramp_hold.toml").read_text())
    phases["protocol"], phases["output"] = PHASES, {"every": 0.05}
    creep = copy.deepcopy(phases)
    creep["protocol"] = {"force": [[0.0, 0.2], [0.1, 0.3]], "end": SHORT}
    return out + [("active_phases", phases, None), ("active_creep", creep, None)]


# ------------------------------------------------------------------------ mutations
def paths(node, prefix=()):
    """Every (path, value) below ``node``: table keys and array entries."""
    items = (node.items() if isinstance(node, dict) else
             enumerate(node) if isinstance(node, list) else ())
    for k, v in items:
        yield prefix + (k,), v
        yield from paths(v, prefix + (k,))


def dotted(path):
    return ".".join(f"[{p}]" if isinstance(p, int) else p for p in path).replace(".[", "[")


texts = st.text(st.characters(blacklist_categories=("Cs",)), max_size=8)
numbers = st.one_of(st.sampled_from([0, -1, 1, 2, 0.0, -1.0, 1e-300, -1e-12, 0.5, 1.5, 3,
                                     1e300, -1e300, math.nan, math.inf, -math.inf, 10**6]),
                    st.floats(-10, 10), st.integers(-3, 40))
values = st.one_of(numbers, st.booleans(), texts,
                   st.lists(numbers, max_size=3), st.lists(st.lists(numbers, max_size=3),
                                                           max_size=3),
                   st.dictionaries(st.sampled_from(["x", "type", "k", "amplitude"]), numbers,
                                   max_size=2))


@st.composite
def mutated_scene(draw, all_bases):
    """(scene dict, CSV text, description, sections a refusal may name) -- a valid
    base, mutated."""
    # the phase list and the force table are one base each among many: drawn more often
    extra = [b for b in all_bases if b[0] in ("active_phases", "active_creep")] * 3
    name, data, csv = draw(st.sampled_from(all_bases + extra))
    data = copy.deepcopy(data)
    if csv is not None and draw(st.booleans()):
        return data, mutate_csv(draw, csv), f"{name}: csv", {"geometry", "boundary"}
    where = draw(st.sampled_from(list(paths(data))))[0]
    parent = data
    for p in where[:-1]:
        parent = parent[p]
    last, old = where[-1], parent[where[-1]]
    ops = ["delete", "replace"] + (["rename"] if isinstance(parent, dict) else [])
    ops += ["reverse", "duplicate", "truncate"] if isinstance(old, list) and old else []
    op = draw(st.sampled_from(ops))
    sections = {where[0]} | DEPENDS.get(where[0], set())
    if op == "delete":
        del parent[last]
    elif op == "rename":
        new = draw(st.one_of(st.sampled_from([last + "s", last.upper(), "type", "k",
                                              "end", "phase", "every"]), texts))
        parent[new] = parent.pop(last)
        if len(where) == 1:                     # a renamed section is named as such
            sections.add(new)
    elif op == "replace":
        parent[last] = draw(values)
    elif op == "reverse":
        parent[last] = old[::-1]
    elif op == "duplicate":
        i = draw(st.integers(0, len(old) - 1))
        parent[last] = old[:i + 1] + old[i:]
    else:
        parent[last] = old[:draw(st.integers(0, len(old) - 1))]
    return data, csv, f"{name}: {op} {dotted(where)}", sections


def mutate_csv(draw, csv):
    header, *rows = csv.splitlines()
    op = draw(st.sampled_from(["bad row", "few", "coincident", "collinear", "column",
                               "empty"]))
    if op == "bad row":
        rows.insert(draw(st.integers(0, len(rows))), draw(st.sampled_from(
            ["a,b", "1", "1,2,3,4", "nan,1", "1,inf", "1,,2", "1;2", "0x1,2", "1e999,0"])))
    elif op == "few":
        rows = rows[:draw(st.integers(0, 4))]
    elif op == "coincident":
        i = draw(st.integers(0, len(rows) - 1))
        rows.insert(draw(st.integers(0, len(rows))), rows[i])
    elif op == "collinear":
        rows = [f"{i:.1f},{2 * i:.1f}" for i in range(draw(st.integers(3, 12)))]
    elif op == "column":
        i = draw(st.integers(0, len(rows) - 1))
        rows[i] += ",0.5"
    else:
        return ""
    return "\n".join([header] + rows) + "\n"


# --------------------------------------------------------------------------- oracle
class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang(f"no answer within {HARD_LIMIT} s")


def outcome(scene_path, csv_path):
    """Load, then run if accepted; returns ("refused", SceneError) or ("run"|"long",
    None).  Anything else raises."""
    try:
        scene = daetissue.load_scene(scene_path)
    except SceneError as error:
        return "refused", error
    rows = len(scene.output_times)
    if scene.protocol.end > LONG or rows > MAX_ROWS or scene.geometry.n_bars > MAX_BARS:
        return "long", None
    try:
        result = daetissue.simulate(scene)
    except SolverError as error:
        assert "\n" not in str(error) and str(error)
        return "stopped", None
    assert result.message and "\n" not in result.message
    if not result.success:           # e.g. a phase whose condition holds at its start
        return "stopped", None
    assert result.t.size >= 2 and result.t[-1] > 0
    return "run", None


@pytest.fixture(scope="module")
def all_bases(tmp_path_factory):
    return bases(tmp_path_factory.mktemp("bases"))


def test_every_base_scene_runs_its_short_protocol(all_bases, tmp_path):
    # the fuzz starts from valid scenes only: each base loads and runs
    for name, data, csv in all_bases:
        if csv is not None:
            (tmp_path / data["geometry"]["file"]).write_text(csv)
        path = tmp_path / f"{name}.toml"
        path.write_text(toml_text(data))
        result = daetissue.simulate(daetissue.load_scene(path))
        assert result.success, (name, result.message)
        on_condition = [e[0] for e in result.events if e[1] == "phase" and not
                        e[3].endswith(("its duration", "the end of the protocol"))]
        assert result.t[-1] == (SHORT if name != "active_phases" else pytest.approx(
            on_condition[-1] + 0.05)), name     # the phase that ends on its condition + 0.05 s


@settings(max_examples=EXAMPLES, deadline=datetime.timedelta(seconds=60),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture],
          derandomize=SEED is None, database=None)
@hypothesis.seed(int(SEED or 0))
@given(data=st.data())
def test_mutated_scenes_run_or_are_refused_in_one_line(all_bases, tmp_path, data):
    scene, csv, what, sections = data.draw(mutated_scene(all_bases), label="mutant")
    folder = Path(tempfile.mkdtemp(dir=tmp_path))
    scene_path = folder / "scene.toml"
    scene_path.write_text(toml_text(scene))
    csv_path = None
    geometry = scene.get("geometry")
    if csv is not None and isinstance(geometry, dict) and isinstance(geometry.get("file"), str):
        csv_path = folder / geometry["file"]
        if csv_path.parent == folder:
            csv_path.write_text(csv)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HARD_LIMIT)
    try:
        kind, error = outcome(scene_path, csv_path)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    COUNTS["tried"] += 1
    COUNTS[kind] += 1
    if error is not None:
        message = str(error)
        assert "\n" not in message, (what, message)
        assert error.source == str(scene_path), (what, message)
        assert message.startswith(f"{scene_path}: "), (what, message)
        assert error.key is not None, (what, message)
        assert any(error.key == s or error.key.startswith((s + ".", s + "["))
                   for s in sections), (what, message)
    out = os.environ.get("DAETISSUE_FUZZ_COUNTS")
    if out:
        Path(out).write_text(json.dumps(dict(COUNTS), indent=1))
        with open(Path(out).with_suffix(".log"), "a") as log:
            log.write(f"{what} -> {kind}{': ' + str(error) if error else ''}\n")


@pytest.mark.parametrize("change, expected", [
    # found by the fuzz: a key with a newline made a two-line message, an empty one
    # none at all, and a list as a type or direction an unhashable-type traceback
    ({"\n": 1}, "'\\n': unknown section (allowed: name, geometry, law, boundary, "
                "protocol, output, units, solver, initial, remodelling)"),
    ({"": 1}, "'': unknown section (allowed: name, geometry, law, boundary, protocol, "
              "output, units, solver, initial, remodelling)"),
    ({"geometry": {"type": []}}, "geometry.type: = []: must be one of 'bar', 'grid', "
                                 "'points', 'labels', 'synthetic'"),
    ({"law": {"type": {}}}, "law.type: = {}: unknown law (one of elastic, active, porous, "
                            "maxwell, generalized)"),
    ({"boundary": {"direction": ["x"]}}, "boundary.direction: = ['x']: must be one of x, y"),
    # and output.every = 1e-300 asked numpy for 1e300 output times (a ValueError)
    ({"output": {"every": 1e-300}}, "output.every: = 1e-300 gives 1e+300 output times "
                                    "over [0, 1] (at most 1e+07)"),
])
def test_odd_keys_and_types_are_refused_in_one_line(tmp_path, change, expected):
    data = {"geometry": {"type": "bar"}, "law": {"type": "elastic", "k": 1.0},
            "protocol": {"strain": [[0.0, 0.0], [1.0, 0.1]]}}
    for key, value in change.items():
        data[key] = dict(data[key], **value) if key in data else value
    path = tmp_path / "scene.toml"
    path.write_text(toml_text(data))
    with pytest.raises(SceneError) as info:
        daetissue.load_scene(path)
    assert str(info.value) == f"{path}: {expected}"


def test_a_run_that_stops_before_its_first_row_is_one_line_on_the_cli(tmp_path, capsys):
    # found by the fuzz: the first phase's condition already holds at t = 0 (a relative
    # threshold of a zero force); the command line then indexed an empty time array
    from daetissue.apps.cli import main
    data = {"geometry": {"type": "bar"}, "law": {"type": "active", "k": 1.0, "gamma": 0.5},
            "protocol": {"end": 1.0, "phase": [
                {"until": {"force_below": 0.9, "relative": True}},
                {"control": "force", "duration": 0.05}]}}
    path = tmp_path / "scene.toml"
    path.write_text(toml_text(data))
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err == ("daetissue: protocol.phase[0]: the end condition force_below 0.9 of its "
                   "value at the phase start is already met at the phase start (t = 0, "
                   f"force = 0, threshold 0) (no output row kept in {tmp_path / 'run'})\n")
