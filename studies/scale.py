"""Issue 18's targets at scale, each lever side by side with the code before it.

Four parts, each written to its own table under docs/figures (``scale_*.csv``):

- ``help``: ``python -m daetissue --help`` and ``python -c "import daetissue.apps.cli"``
  (and, for the floor, ``import numpy`` and an empty interpreter), medians of
  ``--repeats-help`` (5) fresh interpreters, on this tree, on ``--old`` (default
  /work/main: the eager ``daetissue/__init__.py``), on any ``--trees NAME=PATH`` and,
  with ``--hooked``, on a copy of this tree with the two start-up hooks of
  docs/performance.md applied (a lazy ``daetissue/scene/__init__.py``, the ``labels``
  import of ``apps/segment.py`` inside its function), alternately;
- ``factor``: the positions-only matrix IDA's preconditioner factorises (the porous grid
  of studies/scaling.py at n x n nodes, its top stretched by 10%, states at rest,
  cj = 50 /s), factorised and solved by every candidate, alternately, medians of
  ``--repeats`` (5): SuperLU ordering at every setup (the old path), SuperLU with the
  ordering reused (pivot threshold 1 and 0.01), cholespy's CHOLMOD, MKL's PARDISO
  (where the mkl wheel is installed) in double and single precision, and pyamg's smoothed
  aggregation (setup; CG to a relative residual of 1e-8 per solve);
- ``target``: the 100 x 100 grid (10,000 cells, 29,601 bars), the transient stretch
  and 150 s of recovery at rtol 1e-6 (atol 1e-9), each factorisation in its own process
  (peak memory its own), alternately, ``--repeats`` (3) each: wall time of ``simulate``
  after a warm-up, steps, preconditioner setups, VmHWM, and the largest force difference
  from the old path's first run, relative to its largest force;
- ``big``: the same at 316 x 316 (99,856 cells, 298,305 bars) on the default path,
  once, with its peak memory; and the exponent of wall time in bars over 10 x 10 to
  316 x 316 (the default path, ``linear_solver = "auto"``: the whole-matrix sparse
  solver at 100 cells, the condensed path above).

- ``reuse`` (by name): refactorising at every preconditioner setup (REFACTOR_TOL = 0,
  the code before) against keeping the factor within REFACTOR_TOL, alternately, at
  ``--reuse-sizes`` (100), with the force error against an rtol 1e-9 run;
- ``probe`` (by name): the Fig. 4.7 protocol with ``probe = "linear"`` (moduli every
  10 s) at ``--probe-n``, COLAMD at every probe (the code before) and/or the
  ordered-once symmetric factorisation (``--probe-modes``);
- ``pivot`` (by name): SuperLU's pivot threshold 1 against PIVOT_THRESHOLD on the
  softened (indefinite) and stretched (positive definite) grids of
  studies/factorisation_levers.py;
- ``versus`` (by name): this tree against ``--old`` (default /work/main), alternately,
  each run in its own process: the 10,000-cell target (``--repeats``) and the Fig. 4.7
  protocol with ``probe = "linear"`` at ``--probe-n`` (``--repeats-probe``), CPU and
  wall time, counts, force and moduli against the old tree's;
- ``levers`` (by name): each lever of 23 and 24 Dec that a constant turns off (LEVERS:
  the consistent start's large-system path, PARDISO for IDA's preconditioner where
  MKL loads, its factor in single precision) off and on, alternately,
  each run in its own process: the 10,000-cell target (or ``--target-n``), CPU and
  wall, counts, force;
- ``maps`` (by name): the compiled per-bar maps of ``--old`` against this tree's, in
  one process: residual and condensed kernel per call, and whether they agree;
- ``solve`` (by name): the condensed solve's per-bar products, the code before against
  today's (the triangular solve left out), CPU per call;
- ``candidates`` (by name): today's code against each alternative of CANDIDATES not
  taken (IDA's largest order 4 and 3), alternately, at ``--target-n``;
- ``threads`` (by name): both cores -- CasADi's "thread" map of a compiled kernel
  against its serial map, and PARDISO on 1 and on 2 threads (the target, alternately);
- ``huge`` (by name): the 100,000-cell run once per ``--huge-factorisations``
  ("auto,cholmod"), CPU, wall, counts, peak memory;
- ``jv`` (by name): IDA's Jacobian-vector product on the condensed path, the residual's
  difference quotient against the preconditioner's own matrix (``ida.JV_PRODUCT``),
  at ``--jv-n`` (30), with REFACTOR_TOL and with 0.

Every run reports its process CPU time beside its wall time (``cpu_s``).
The machine is shared: ``uptime``'s load is recorded at the start and end of each part.
Ratios within one part are what to read.

    python studies/scale.py [--quick] [--parts help,factor,target,big] [--repeats 3]
    python studies/scale.py --parts reuse [--reuse-sizes 100,316] [--repeats 2]
    python studies/scale.py --parts probe [--probe-n 50] [--probe-modes colamd,reuse]
    python studies/scale.py --parts pivot
    python studies/scale.py --parts versus [--old /work/main] [--repeats 3] [--repeats-probe 1]
    python studies/scale.py --parts solve,jv
    python studies/scale.py --parts levers,maps [--levers consistent,pardiso,single] [--old TREE]
    python studies/scale.py --parts levers --levers single --target-n 50 --repeats 3
    python studies/scale.py --parts huge [--huge-factorisations auto,cholmod]
    python studies/scale.py --parts threads [--repeats 2]
    python studies/scale.py --parts candidates [--target-n 50] [--candidates order4,order3]
    python studies/scale.py --parts levers --levers loop,exact --repeats 2
    python studies/scale.py --parts candidates --candidates threads2 --repeats 2
    python studies/scale.py --parts candidates --candidates assembled1k --target-n 20 --repeats 3
    python studies/scale.py --parts target --cholmod --repeats 3

Run it with PYTHONPATH set to this tree (the in-process parts import ``daetissue``).
"""

import argparse
import csv
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OLD = Path("/work/main")

WORKER = r"""
import json, sys, time
sys.path.insert(0, {root!r})
import numpy as np
import daetissue
from daetissue.dae import condensation
n, solver, factorisation, out = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
refactor_tol = float(sys.argv[5]) if len(sys.argv) > 5 else condensation.REFACTOR_TOL
rtol = float(sys.argv[6]) if len(sys.argv) > 6 else 1e-6
if len(sys.argv) > 7:
    from daetissue.solvers import ida
    ida.JV_PRODUCT = sys.argv[7]
condensation.FACTORISATION = factorisation
condensation.REFACTOR_TOL = refactor_tol
import importlib, os
for name, value in json.loads(os.environ.get("SCALE_PATCHES", "{{}}")).items():
    module, attribute = name.rsplit(".", 1)        # a lever turned off (part "levers")
    setattr(importlib.import_module(module), attribute, value)
grid = daetissue.load_scene({root!r} + "/models/fluidisation_grid.toml")
scene = grid.updated({{"protocol.oscillation": None, "protocol.end": 154.0,
                      "output.every": 7.7, "geometry.nx": n, "geometry.ny": n}})
daetissue.simulate(scene.updated({{"protocol.end": 0.2, "protocol.strain": [[0.0, 0.0]]}}),
                   linear_solver=solver)                    # compile the kernels first
start, cpu = time.perf_counter(), time.process_time()
r = daetissue.simulate(scene, rtol=rtol, atol=rtol * 1e-3, linear_solver=solver, profile=True)
wall, cpu = time.perf_counter() - start, time.process_time() - cpu
np.save(out, r.force)
status = open("/proc/self/status").read().split("\n")
hwm = [line.split()[1] for line in status if line.startswith("VmHWM")][0]
print(json.dumps({{"n": n, "cells": scene.geometry.n_nodes, "bars": scene.geometry.n_bars,
                  "unknowns": r.n_unknowns, "linear_solver": r.options["linear_solver"],
                  "factorisation": factorisation, "refactor_tol": refactor_tol, "rtol": rtol,
                  "status": r.status, "wall_s": wall, "cpu_s": cpu,
                  "factorisations": r.stats.get("preconditioner_factorisations"),
                  "preconditioner_solves": r.stats.get("preconditioner_solves"),
                  "steps": r.steps, "setups": r.jacobian_evals,
                  "residual_evals": r.residual_evals, "residual_s": r.timing["residual"],
                  "setup_s": r.timing["jacobian"], "ida_s": r.timing["solve"],
                  "peak_mb": int(hwm) / 1024}}))
"""


def load():
    """The 1-minute load average (uptime)."""
    return os.getloadavg()[0]


def write(rows, path):
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}", flush=True)


def median_time(argv, env, repeats, cwd):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(argv, env=env, capture_output=True, check=True, cwd=cwd)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


# the two hooks the start-up needs in files this branch does not own (docs/performance.md)
LAZY_SCENE = '''"""Layer 2, scene input (lazy: the names are imported on first use)."""
import importlib
__all__ = ["Boundary", "Scene", "load_scene", "scene_from_dict"]


def __getattr__(name):
    if name in __all__:
        return getattr(importlib.import_module(".reading", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
'''
LABELS_IMPORT = "from ..scene.labels import labels_geometry, read_label_image\n"


def hooked_tree(tmp):
    """A copy of this tree's package with the two hooks applied, or None if the files
    no longer have the lines the hooks replace."""
    import shutil
    dest = Path(tmp) / "hooked"
    shutil.copytree(ROOT / "daetissue", dest / "daetissue")
    segment = dest / "daetissue" / "apps" / "segment.py"
    text = segment.read_text()
    call = "    image = read_label_image("
    if LABELS_IMPORT not in text or call not in text:
        return None
    segment.write_text(text.replace(LABELS_IMPORT, "").replace(
        call, "    " + LABELS_IMPORT + call, 1))
    (dest / "daetissue" / "scene" / "__init__.py").write_text(LAZY_SCENE)
    return dest


def part_help(args, figures, tmp):
    """Start-up time of the command line, this tree against the old one."""
    rows, load0 = [], load()
    trees = {"new": ROOT, "old": args.old}
    if args.hooked:
        hooked = hooked_tree(tmp)
        if hooked is None:
            print("start-up: the hooks no longer apply, skipped", flush=True)
        else:
            trees["hooked"] = hooked
    for item in args.trees or []:                  # more trees: NAME=PATH
        name, path = item.split("=", 1)
        trees[name] = Path(path)
    for name in [t for t, path in trees.items() if not (path / "daetissue").is_dir()]:
        print(f"start-up: no daetissue package in {trees.pop(name)}, skipped", flush=True)
    commands = {"help": [sys.executable, "-m", "daetissue", "--help"],
                "import_cli": [sys.executable, "-c", "import daetissue.apps.cli"],
                "import_numpy": [sys.executable, "-c", "import numpy"],   # the floor
                "python": [sys.executable, "-c", "pass"]}
    times = {(t, c): [] for t in trees for c in commands}
    for k in range(args.repeats_help):                # alternately, one each per round
        for tree in (list(trees) if k % 2 == 0 else list(trees)[::-1]):
            env = dict(os.environ, PYTHONPATH=str(trees[tree]))
            for c, argv in commands.items():
                # in the tree itself: -c and -m put the working directory first
                times[tree, c].append(median_time(argv, env, 1, trees[tree]))
    for (tree, c), ts in times.items():
        rows.append(dict(tree=tree, path=str(trees[tree]), command=c,
                         median_s=statistics.median(ts), load=load0))
        print(f"start-up {tree:3s} {c:10s} median {statistics.median(ts):.3f} s", flush=True)
    write(rows, figures / "scale_help.csv")


def positions_matrix(n):
    """The condensed positions-only matrix of the n x n porous grid, top stretched by
    10%, states at rest, cj = 50 /s (CSC)."""
    import daetissue
    from daetissue.dae.condensation import CondensedSolver
    from daetissue.dae.system import System
    grid = daetissue.load_scene(str(ROOT / "models" / "fluidisation_grid.toml"))
    system = System(grid.updated({"protocol.oscillation": None, "geometry.nx": n,
                                  "geometry.ny": n}))
    solver = CondensedSolver(system)
    y = system.layout.initial_y()
    drive = np.array([0.1 * (n - 1), 0.0, 0.0])
    data = solver.condensed(y, np.zeros_like(y), drive, 50.0)[0]
    return solver.condensation.matrix(data.copy())


def part_factor(args, figures):
    """Every candidate factorisation of the same matrix, alternately."""
    from daetissue.dae import condensation as C
    rows = []
    for n in args.factor_sizes:
        load0 = load()
        K = positions_matrix(n)
        K.sort_indices()
        b = np.random.default_rng(0).standard_normal(K.shape[0])
        # the factor objects (their index maps) are made once, as CondensedSolver does
        factors = {"superlu": C.PositionsFactor(K.indices, K.indptr, "superlu"),
                   "reuse_pivot_1": C.PositionsFactor(K.indices, K.indptr, "reuse", pivot=1.0),
                   f"reuse_pivot_{C.PIVOT_THRESHOLD:g}": C.PositionsFactor(K.indices,
                                                                        K.indptr, "reuse")}
        for name in list(factors)[1:]:
            factors[name](K.data.copy())                      # the ordering, once
        if C.cholespy is not None:
            factors["cholmod"] = C.PositionsFactor(K.indices, K.indptr, "cholmod")
        if C.mkl() is not None:
            for name in C.PARDISO_METHODS:      # double, and single precision (24 Dec)
                factors[name] = C.PositionsFactor(K.indices, K.indptr, name)
                factors[name](K.data.copy())                  # the analysis, once
        names = list(factors) + (["amg_cg"] if amg_available() else [])
        times = {name: ([], []) for name in names}
        cpu = {name: ([], []) for name in names}
        residuals = {}
        for k in range(args.repeats):
            for name in (names if k % 2 == 0 else names[::-1]):
                tf, ts = times[name]
                cf, cs = cpu[name]
                start, c0 = time.perf_counter(), time.process_time()
                solve = amg(K) if name == "amg_cg" else factors[name](K.data.copy()).solve
                tf.append(time.perf_counter() - start)
                cf.append(time.process_time() - c0)
                start, c0 = time.perf_counter(), time.process_time()
                x = solve(b)
                ts.append(time.perf_counter() - start)
                cs.append(time.process_time() - c0)
                residuals[name] = np.linalg.norm(K @ x - b) / np.linalg.norm(b)
        base = statistics.median(times["superlu"][0]), statistics.median(times["superlu"][1])
        for name, (tf, ts) in times.items():
            residual = residuals[name]
            mf, ms = statistics.median(tf), statistics.median(ts)
            rows.append(dict(n=n, unknowns=K.shape[0], nnz=K.nnz, method=name, factor_s=mf,
                             solve_s=ms, factor_vs_superlu=mf / base[0],
                             solve_vs_superlu=ms / base[1], residual=residual, load=load0,
                             factor_cpu_s=statistics.median(cpu[name][0]),
                             solve_cpu_s=statistics.median(cpu[name][1])))
            print(f"factor n {n:3d} {name:17s} factor {mf * 1e3:8.1f} ms ({mf / base[0]:.2f}x) "
                  f"solve {ms * 1e3:7.2f} ms ({ms / base[1]:.2f}x) residual {residual:.1e}",
                  flush=True)
    write(rows, figures / "scale_factor.csv")


def amg_available():
    try:
        import pyamg  # noqa: F401
    except ImportError:
        return False
    return True


def amg(K):
    """pyamg smoothed aggregation (2 x 2 blocks, the rigid-body modes of the plane as
    near null space) as CG's preconditioner: the setup, and a solve function."""
    import pyamg
    import scipy.sparse.linalg as spla
    n = K.shape[0]
    B = np.zeros((n, 3))
    B[0::2, 0] = B[1::2, 1] = 1.0
    B[0::2, 2], B[1::2, 2] = -np.arange(n // 2), np.arange(n // 2)      # a rotation-like mode
    ml = pyamg.smoothed_aggregation_solver(K.tobsr(blocksize=(2, 2)), B=B)
    M = ml.aspreconditioner()

    def solve(b):
        x, info = spla.cg(K, b, rtol=1e-8, M=M, maxiter=500)
        return x
    return solve


def run(n, solver, factorisation, out, *more, root=ROOT, patches=None):
    code = WORKER.format(root=str(root))
    env = dict(os.environ, SCALE_PATCHES=json.dumps(patches or {}))
    done = subprocess.run([sys.executable, "-c", code, str(n), solver, factorisation, out,
                           *map(str, more)],
                          capture_output=True, text=True, timeout=7200, cwd=ROOT, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"{n} {solver} {factorisation}: {done.stderr[-800:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_probe(n, mode, out, root=ROOT):
    code = PROBE_WORKER.format(root=str(root))
    done = subprocess.run([sys.executable, "-c", code, str(n), mode, out],
                          capture_output=True, text=True, timeout=7200, cwd=root)
    if done.returncode != 0:
        raise RuntimeError(f"probe {n} {mode}: {done.stderr[-800:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def relative(F, ref):
    return float(np.abs(F - ref).max() / np.abs(ref).max())


def median_change(rows, side, before, after):
    """"median cpu A -> B s (B/A), wall A -> B s (B/A)" over the rows whose ``side(row)``
    is ``before`` and ``after``."""
    med = {(key, which): statistics.median(r[key] for r in rows if side(r) == which)
           for key in ("cpu_s", "wall_s") for which in (before, after)}
    return ", ".join(f"{word} {med[key, before]:.2f} -> {med[key, after]:.2f} s "
                     f"({med[key, after] / med[key, before]:.2f})"
                     for word, key in (("median cpu", "cpu_s"), ("wall", "wall_s")))


def compared(rows, selected, side, sides, values, key):
    """Of the rows ``selected(r)``, whose ``r[side]`` is one of ``sides`` (before, after):
    the relative difference of ``values[after]`` from ``values[before]`` (also stored
    under ``key`` in each), and their median_change."""
    before, after = sides
    diff = relative(values[after], values[before])
    for r in rows:
        if selected(r):
            r[key] = diff
    return diff, median_change(rows, lambda r: r[side] if selected(r) else None, before, after)


def part_reuse(args, figures, tmp):
    """Refactorising at every preconditioner setup (REFACTOR_TOL = 0, the code before)
    against keeping the factor while Kc stays within REFACTOR_TOL, alternately, each run
    in its own process; up to 10,000 cells also the force error of both against a run
    at rtol 1e-9 (refactorising at every setup)."""
    from daetissue.dae.condensation import REFACTOR_TOL
    rows = []
    for n in args.reuse_sizes:
        ref = None
        if n <= args.target_n:
            out = str(Path(tmp) / f"force_ref_{n}.npy")
            run(n, "condensed", "reuse", out, 0.0, 1e-9)
            ref = np.load(out)
        load0 = load()
        forces = {}
        for k in range(args.repeats if n <= args.target_n else 1):
            for tol in ((0.0, REFACTOR_TOL) if k % 2 == 0 else (REFACTOR_TOL, 0.0)):
                out = str(Path(tmp) / f"force_reuse_{n}_{tol}_{k}.npy")
                row = run(n, "condensed", "reuse", out, tol)
                F = forces.setdefault(tol, np.load(out))
                row.update(repeat=k, load=load0,
                           force_error=relative(F, ref) if ref is not None else float("nan"))
                rows.append(row)
                print(f"reuse n {n} tol {tol:g} wall {row['wall_s']:7.2f} s cpu "
                      f"{row['cpu_s']:7.2f} s steps "
                      f"{row['steps']} setups {row['setups']} factorisations "
                      f"{row['factorisations']} solves {row['preconditioner_solves']} setup "
                      f"{row['setup_s']:.2f} s error {row['force_error']:.1e} peak "
                      f"{row['peak_mb']:.0f} MB load {load0:.1f}", flush=True)
        change = median_change(rows, lambda r: r["refactor_tol"] if r["n"] == n else None,
                               0.0, REFACTOR_TOL)
        print(f"reuse n {n}: {change}; forces differ by "
              f"{relative(forces[REFACTOR_TOL], forces[0.0]):.1e}", flush=True)
    write(rows, figures / f"scale_reuse{'_quick' if args.quick else ''}.csv")


def part_pivot(args, figures):
    """SuperLU's diagonal pivot threshold, 1 (SciPy's) against PIVOT_THRESHOLD, on the
    positions-only matrix of studies/factorisation_levers.py's "softened" grid (Maxwell
    bars past their tension peak: Kc indefinite) and "stretched" porous grid (positive
    definite), both at n x n nodes: the first factorisation (it orders) and a reused
    one, alternately, medians of ``--repeats``."""
    sys.path.insert(0, str(ROOT / "studies"))
    import factorisation_levers as FL
    from daetissue.dae import condensation as C
    from daetissue.dae.system import System
    rows, n = [], args.pivot_n
    for case, law in (("softened", FL.SOFT_LAW), ("stretched", None)):
        load0 = load()
        system = System(FL.grid_scene(n, law))
        y, drive = FL.affine(system, FL.STRETCH)
        K = FL.condensed_stiffness(system, y, drive)[0]
        b = np.ones(K.shape[0])
        times = {p: ([], []) for p in (1.0, C.PIVOT_THRESHOLD)}
        for k in range(args.repeats):
            for pivot in (list(times) if k % 2 == 0 else list(times)[::-1]):
                factor = C.PositionsFactor(K.indices, K.indptr, "reuse", pivot=pivot)
                start = time.perf_counter()
                first = factor(K.data.copy())
                times[pivot][0].append(time.perf_counter() - start)
                start = time.perf_counter()
                again = factor(K.data.copy())
                times[pivot][1].append(time.perf_counter() - start)
        for pivot, (t_first, t_again) in times.items():
            row = dict(case=case, n=n, positions=K.shape[0], pivot=pivot,
                       first_s=statistics.median(t_first),
                       reused_s=statistics.median(t_again), load=load0)
            rows.append(row)
        for pivot in times:
            factor = C.PositionsFactor(K.indices, K.indptr, "reuse", pivot=pivot)
            first, again = factor(K.data.copy()), factor(K.data.copy())
            r = [r for r in rows if r["case"] == case and r["pivot"] == pivot][0]
            r.update(fill_first=first.L.nnz + first.U.nnz,
                     fill_reused=again.lu.L.nnz + again.lu.U.nnz,
                     residual=float(np.abs(K @ again.solve(b) - b).max() / b.max()))
            print(f"pivot {case:9s} n {n} threshold {pivot:g}: first {r['first_s']:.3f} s "
                  f"(fill {r['fill_first']}), reused {r['reused_s']:.3f} s (fill "
                  f"{r['fill_reused']}), residual {r['residual']:.1e}", flush=True)
    write(rows, figures / f"scale_pivot{'_quick' if args.quick else ''}.csv")


PROBE_WORKER = r"""
import json, sys, time
sys.path.insert(0, {root!r})
import numpy as np
import daetissue
from daetissue.analysis import linear_probe
from daetissue.dae.condensation import Condensation
n, mode, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
if mode == "colamd":        # the code before: COLAMD, ordered at every probe time
    class Colamd:
        def __init__(self, condensation):
            self.condensation = condensation
        def __call__(self, data):
            return Condensation.factorise(self.condensation.matrix(data), symmetric=False)
    init = linear_probe.LinearProbe.__init__
    def patched(self, system):
        init(self, system)
        self.factor = Colamd(self.condensation)
    linear_probe.LinearProbe.__init__ = patched
made = []                  # the probes of the timed run, for their counts
made_init = linear_probe.LinearProbe.__init__
def counted(self, system):
    made_init(self, system)
    made.append(self)
linear_probe.LinearProbe.__init__ = counted
grid = daetissue.load_scene({root!r} + "/models/fluidisation_grid.toml")
scene = grid.updated({{"geometry.nx": n, "geometry.ny": n, "protocol.probe": "linear",
                      "output.every": 10.0}})
daetissue.simulate(scene.updated({{"protocol.end": 5.0, "protocol.oscillation.end": 5.0}}))
made.clear()
start, cpu = time.perf_counter(), time.process_time()
r = daetissue.simulate(scene)
wall, cpu = time.perf_counter() - start, time.process_time() - cpu
m = r.moduli
np.save(out, np.column_stack([np.asarray(m[k], float) for k in ("G_storage", "G_loss")]))
print(json.dumps({{"n": n, "mode": mode, "wall_s": wall, "cpu_s": cpu, "steps": r.steps,
                  "outputs": len(r.t), "probes": len(m["t"]), "status": r.status,
                  "probe_factorisations": sum(getattr(p, "factorisations", 0) for p in made),
                  "probe_solves": sum(getattr(p, "solves", 0) for p in made)}}))
"""


def part_probe(args, figures, tmp):
    """The whole Fig. 4.7 protocol with ``probe = "linear"`` (moduli every 10 s), the
    complex factorisation by COLAMD at every probe (the code before) against minimum
    degree on A^T + A ordered once, alternately, each in its own process."""
    rows, moduli = [], {}
    n = args.probe_n or args.target_n
    modes = args.probe_modes.split(",")
    for k in range(args.repeats_probe):
        for mode in (modes if k % 2 == 0 else modes[::-1]):
            load0 = load()
            out = str(Path(tmp) / f"moduli_{mode}_{k}.npy")
            code = PROBE_WORKER.format(root=str(ROOT))
            done = subprocess.run([sys.executable, "-c", code, str(n), mode, out],
                                  capture_output=True, text=True, timeout=7200, cwd=ROOT)
            if done.returncode != 0:
                raise RuntimeError(f"probe {n} {mode}: {done.stderr[-800:]}")
            row = json.loads(done.stdout.strip().splitlines()[-1])
            row.update(repeat=k, load=load0)
            rows.append(row)
            moduli.setdefault(mode, np.load(out))
            print(f"probe n {n} {mode:6s} wall {row['wall_s']:7.2f} s cpu {row['cpu_s']:7.2f} s "
                  f"probes {row['probes']} "
                  f"steps {row['steps']} load {load0:.1f}", flush=True)
    if len(moduli) == 2:
        a, b = moduli["colamd"], moduli["reuse"]
        print(f"probe: moduli differ by {relative(b, a):.1e} (relative to the largest)",
              flush=True)
    write(rows, figures / f"scale_probe_{n}{'_quick' if args.quick else ''}.csv")


def part_target(args, figures, tmp):
    """The 10,000-cell target, each factorisation alternately in its own process."""
    n = args.target_n
    names = (["superlu", "reuse"] + (["cholmod"] if args.cholmod else [])
             + (["pardiso"] if args.pardiso else []))
    rows, forces, load0 = [], {}, load()
    for k in range(args.repeats):
        for name in (names if k % 2 == 0 else names[::-1]):
            out = str(Path(tmp) / f"force_{name}_{k}.npy")
            row = run(n, "condensed", name, out)
            forces.setdefault(name, np.load(out))
            F = np.load(out)
            ref = forces["superlu"] if "superlu" in forces else F
            row.update(repeat=k, force_diff=float(np.abs(F - ref).max() / np.abs(ref).max())
                       if "superlu" in forces else float("nan"), load=load0)
            rows.append(row)
            print(f"target n {n} {name:8s} wall {row['wall_s']:6.2f} s steps {row['steps']} "
                  f"setups {row['setups']} setup {row['setup_s']:.2f} s residual "
                  f"{row['residual_s']:.2f} s peak {row['peak_mb']:.0f} MB", flush=True)
    for r in rows:                  # runs before the first old one: compare afterwards
        if r["force_diff"] != r["force_diff"]:
            F = np.load(Path(tmp) / f"force_{r['factorisation']}_{r['repeat']}.npy")
            ref = forces["superlu"]
            r["force_diff"] = float(np.abs(F - ref).max() / np.abs(ref).max())
    walls = {m: statistics.median(r["wall_s"] for r in rows if r["factorisation"] == m)
             for m in names}
    for m in names:
        diff = max(r["force_diff"] for r in rows if r["factorisation"] == m)
        print(f"target {m:8s} median wall {walls[m]:.2f} s ({walls[m] / walls['superlu']:.2f} "
              f"of the old path), force differs from the old path by at most {diff:.1e}",
              flush=True)
    write(rows, figures / f"scale_target{'_quick' if args.quick else ''}.csv")
    return rows


def part_big(args, figures, tmp, target_rows):
    """The 100,000-cell run and the exponent of wall time in bars on the default path."""
    from daetissue.solvers.ida import SPARSE_LIMIT
    rows = []
    for n in args.exponent_sizes:
        # a target run is on the default path if "auto" would take the condensed one
        reuse = [r for r in target_rows if r["n"] == n and r["factorisation"] == "reuse"
                 and r["unknowns"] > SPARSE_LIMIT]
        if reuse:                                           # measured in "target" already
            row = dict(reuse[0], wall_s=statistics.median(r["wall_s"] for r in reuse))
        else:
            load0 = load()
            row = run(n, "auto", "reuse", str(Path(tmp) / f"force_big_{n}.npy"))
            row.update(load=load0)
        rows.append(row)
        print(f"big n {n} cells {row['cells']} bars {row['bars']} {row['linear_solver']} "
              f"wall {row['wall_s']:.2f} s steps {row['steps']} setups {row['setups']} "
              f"peak {row['peak_mb']:.0f} MB load {row['load']:.1f}", flush=True)
    bars = np.log([r["bars"] for r in rows])
    walls = np.log([r["wall_s"] for r in rows])
    if len(rows) >= 2:
        slope = np.polyfit(bars, walls, 1)[0]
        print(f"big: wall time ~ bars^{slope:.2f} over {rows[0]['cells']} to "
              f"{rows[-1]['cells']} cells", flush=True)
        for a, b in zip(rows, rows[1:]):
            local = np.log(b["wall_s"] / a["wall_s"]) / np.log(b["bars"] / a["bars"])
            print(f"big: bars^{local:.2f} from {a['cells']} to {b['cells']} cells")
    write([{k: v for k, v in r.items() if k != "repeat"} for r in rows],
          figures / f"scale_big{'_quick' if args.quick else ''}.csv")


def part_versus(args, figures, tmp):
    """This tree against ``--old`` (default /work/main), each run in its own process,
    alternately, ``--repeats`` each: the 10,000-cell target (stretch + 150 s of
    recovery, rtol 1e-6, each tree's default factorisation) and, ``--repeats-probe``
    each, the whole Fig. 4.7 protocol with ``probe = "linear"`` at ``--probe-n``;
    CPU and wall time, counts, and the force (moduli) against the old tree's."""
    n, rows = args.target_n, []
    trees = {"old": args.old, "new": ROOT}
    forces, moduli = {}, {}
    for k in range(args.repeats):
        for tree in (("old", "new") if k % 2 == 0 else ("new", "old")):
            load0 = load()
            out = str(Path(tmp) / f"force_versus_{tree}_{k}.npy")
            row = run(n, "condensed", "auto", out, root=trees[tree])
            forces.setdefault(tree, np.load(out))
            row.update(run="target", tree=tree, repeat=k, load=load0)
            rows.append(row)
            print(f"versus target {tree} wall {row['wall_s']:6.2f} s cpu {row['cpu_s']:6.2f} s "
                  f"steps {row['steps']} setups {row['setups']} factorisations "
                  f"{row['factorisations']} solves {row['preconditioner_solves']} "
                  f"load {load0:.1f}", flush=True)
    n_probe = args.probe_n or args.target_n
    for k in range(args.repeats_probe):
        for tree in (("old", "new") if k % 2 == 0 else ("new", "old")):
            load0 = load()
            out = str(Path(tmp) / f"moduli_versus_{tree}_{k}.npy")
            row = run_probe(n_probe, "default", out, root=trees[tree])
            moduli.setdefault(tree, np.load(out))
            row.update(run="probe", tree=tree, repeat=k, load=load0)
            rows.append(row)
            print(f"versus probe {tree} n {n_probe} wall {row['wall_s']:7.2f} s cpu "
                  f"{row['cpu_s']:7.2f} s probes {row['probes']} factorisations "
                  f"{row['probe_factorisations']} solves {row['probe_solves']} "
                  f"load {load0:.1f}", flush=True)
    for what, values in (("target", forces), ("probe", moduli)):
        if len(values) == 2:
            diff, change = compared(rows, lambda r: r["run"] == what, "tree", ("old", "new"),
                                    values, "diff_vs_old")
            print(f"versus {what}: {change}; "
                  f"{'force' if what == 'target' else 'moduli'} differ by {diff:.1e}",
                  flush=True)
    write(rows, figures / f"scale_versus{'_quick' if args.quick else ''}.csv")


# the levers of 23 Dec that a module constant turns off: name -> the constants of the
# code before (part "levers")
LEVERS = {
    "consistent": {"daetissue.dae.consistent.LARGE_POSITIONS": 10 ** 9},
    "pardiso": {"daetissue.dae.condensation.PARDISO_FROM": 10 ** 9},      # CHOLMOD
    # 24 Dec: PARDISO's factor in single precision; off: in double ("pardiso")
    "single": {"daetissue.dae.condensation.PARDISO_SINGLE": False},
    # 24 Dec: the assembled System from ASSEMBLED_FROM bars on; off: the graph's
    "assembled": {"daetissue.dae.system.ASSEMBLED_FROM": 10 ** 9},
    # 24 Dec, later: the consistent start's factors by PARDISO (double); off: SuperLU
    "exact": {"daetissue.dae.consistent.EXACT_PARDISO": False},
    # the compiled kernels over all slots in one C call; off: CasADi's map of the chunk
    "loop": {"daetissue.model.codegen.SLOT_LOOP": False},
}


# alternatives measured against today's code and not taken (part "candidates"):
# name -> the constants that make them
CANDIDATES = {
    "order4": {"daetissue.solvers._sundials.MAX_ORDER": 4},
    "order3": {"daetissue.solvers._sundials.MAX_ORDER": 3},
    # 24 Dec, later: the compiled kernels' C loop on two threads (one is kept)
    "threads2": {"daetissue.model.codegen.THREADS": 2},
    # the assembled System (and so the C loop) from 5,000 bars: the 50 x 50 grid's 7,301
    "assembled5k": {"daetissue.dae.system.ASSEMBLED_FROM": 5000},
    "assembled1k": {"daetissue.dae.system.ASSEMBLED_FROM": 1000},
}


def part_candidates(args, figures, tmp):
    """Today's code against each of ``--candidates`` (CANDIDATES), alternately, each
    run in its own process, ``--repeats`` each: the target at ``--target-n``, CPU and
    wall, counts, and the force against today's."""
    n, rows, forces = args.target_n, [], {}
    names = ["today"] + args.candidates.split(",")
    for k in range(args.repeats):
        for name in (names if k % 2 == 0 else names[::-1]):
            load0 = load()
            out = str(Path(tmp) / f"force_candidate_{name}_{k}.npy")
            row = run(n, "condensed", "auto", out, patches=CANDIDATES.get(name))
            forces.setdefault(name, np.load(out))
            row.update(candidate=name, repeat=k, load=load0)
            rows.append(row)
            print(f"candidate {name:8s} n {n} cpu {row['cpu_s']:6.2f} s wall "
                  f"{row['wall_s']:6.2f} s steps {row['steps']} Newton iterations "
                  f"{row['residual_evals']} factorisations {row['factorisations']} solves "
                  f"{row['preconditioner_solves']} load {load0:.1f}", flush=True)
    for name in names[1:]:
        diff, change = compared(rows, lambda r: r["candidate"] in ("today", name),
                                "candidate", ("today", name), forces, f"diff_{name}")
        print(f"candidate {name} n {n}: {change}; force differs by {diff:.1e}", flush=True)
    write(rows, figures / f"scale_candidates{'_quick' if args.quick else ''}.csv")


def part_levers(args, figures, tmp):
    """Each lever of ``--levers`` (LEVERS) off (the code before) and on, alternately,
    each run in its own process, ``--repeats`` each: the 10,000-cell target on the
    condensed path, CPU and wall time, counts, and the force against the lever off."""
    n, rows = args.target_n, []
    for lever in args.levers.split(","):
        forces = {}
        for k in range(args.repeats):
            for side in (("off", "on") if k % 2 == 0 else ("on", "off")):
                load0 = load()
                out = str(Path(tmp) / f"force_lever_{lever}_{side}_{k}.npy")
                row = run(n, "condensed", "auto", out,
                          patches=LEVERS[lever] if side == "off" else None)
                forces.setdefault(side, np.load(out))
                row.update(lever=lever, side=side, repeat=k, load=load0)
                rows.append(row)
                print(f"lever {lever} n {n} {side:3s} cpu {row['cpu_s']:6.2f} s wall "
                      f"{row['wall_s']:6.2f} s steps {row['steps']} factorisations "
                      f"{row['factorisations']} solves {row['preconditioner_solves']} "
                      f"load {load0:.1f}", flush=True)
        diff, change = compared(rows, lambda r: r["lever"] == lever, "side", ("off", "on"),
                                forces, "diff_vs_off")
        print(f"lever {lever} n {n}: {change}; force differs by {diff:.1e}", flush=True)
    write(rows, figures / f"scale_levers{'_quick' if args.quick else ''}.csv")


def part_maps(args, figures):
    """The compiled per-bar maps (model/codegen.py ``mapped``) of ``--old``'s tree
    against this tree's, in one process at n x n = ``--target-n``: the residual and
    the condensed kernel of each tree's graph, CPU medians of 15 x 100 calls,
    alternately, and whether they give the same numbers."""
    import importlib.util
    import daetissue
    from daetissue.dae import condensation, system
    from daetissue.model import codegen
    spec = importlib.util.spec_from_file_location(
        "old_codegen", args.old / "daetissue" / "model" / "codegen.py")
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    n = args.target_n
    grid = daetissue.load_scene(str(ROOT / "models" / "fluidisation_grid.toml"))
    scene = grid.updated({"protocol.oscillation": None, "geometry.nx": n, "geometry.ny": n})
    made = {}
    for name, mapped in (("old", old.mapped), ("new", codegen.mapped)):
        system.mapped = condensation.mapped = mapped        # the graph's maps only
        s = system.System(scene)
        made[name] = (s, condensation.CondensedSolver(s))
    system.mapped = condensation.mapped = codegen.mapped
    rng = np.random.default_rng(1)
    s0 = made["old"][0]
    y = s0.layout.initial_y() + 1e-3 * rng.standard_normal(s0.n)
    yd = 1e-3 * rng.standard_normal(s0.n)
    drive = np.array([0.05, 0.0, 0.0])
    values = {name: (s.residual(y, yd, drive), solver.condensed(y, yd, drive, 30.0)[0].copy())
              for name, (s, solver) in made.items()}
    same = all(np.array_equal(a, b) for a, b in zip(values["old"], values["new"]))
    calls = {}
    for name, (s, solver) in made.items():
        s.residual_eval.set(y=y, yd=yd, drive=drive)
        solver.bound.set(y=y, yd=yd, drive=drive, mode=s.modes, cj=30.0)
        calls[name, "residual"] = s.residual_eval.trigger
        calls[name, "condensed kernel"] = solver.bound.trigger
    times = {key: [] for key in calls}
    for k in range(15):
        for name in (("old", "new") if k % 2 == 0 else ("new", "old")):
            for what in ("residual", "condensed kernel"):
                start = time.process_time()
                for _ in range(100):
                    calls[name, what]()
                times[name, what].append((time.process_time() - start) / 100)
    rows = [dict(n=n, bars=s0.nb, code=name, call=what,
                 cpu_ms=statistics.median(times[name, what]) * 1e3, identical=same,
                 load=load()) for name, what in times]
    for what in ("residual", "condensed kernel"):
        a, b = (statistics.median(times[name, what]) * 1e3 for name in ("old", "new"))
        print(f"maps n {n} {what}: {a:.3f} -> {b:.3f} ms CPU per call ({b / a:.2f}); "
              f"the same numbers: {same}", flush=True)
    write(rows, figures / f"scale_maps{'_quick' if args.quick else ''}.csv")


def part_solve(args, figures):
    """The condensed solve's per-bar products (CondensedSolver.solve without its
    triangular solve), the code before (products through (rows, columns, bars)
    temporaries, strided copies) against today's, at n x n = ``--target-n``; medians
    of 5 x 50 calls, CPU time."""
    from daetissue.dae.condensation import CondensedSolver, per_bar
    from daetissue.dae.system import System
    import daetissue
    n = args.target_n
    grid = daetissue.load_scene(str(ROOT / "models" / "fluidisation_grid.toml"))
    s = System(grid.updated({"protocol.oscillation": None, "geometry.nx": n,
                             "geometry.ny": n}))
    solver = CondensedSolver(s)
    y = s.layout.initial_y()
    solver.setup(y, np.zeros_like(y), np.array([0.1 * (n - 1), 0.0, 0.0]), 50.0)

    class Identity:                 # the triangular solve left out of both
        @staticmethod
        def solve(b):
            return b.copy()

    def before(r):
        nx = s.n_x
        r_x, r_z = r[:nx], r[nx:].reshape(s.nb, s.nz).T
        v = per_bar(solver.Wz, r_z)
        coupled = per_bar(solver.Gz, v).T.ravel()
        rhs = solver.condensation.reduce(r_x, coupled, solver.u_scale)
        dx = solver.lu.solve(rhs)
        dz = solver.condensation.states(dx, v, solver.Wx)
        return np.concatenate([dx, dz.T.ravel()])

    r = np.random.default_rng(0).standard_normal(s.n)
    exact = before(r)
    diff = float(np.abs(solver.solve(r) - exact).max() / np.abs(exact).max())
    solver.lu = Identity()
    out = np.empty(s.n)
    calls = {"before": lambda: before(r), "today": lambda: solver.solve(r, out)}
    times = {name: [] for name in calls}
    for k in range(5):
        for name in (list(calls) if k % 2 == 0 else list(calls)[::-1]):
            start = time.process_time()
            for _ in range(50):
                calls[name]()
            times[name].append((time.process_time() - start) / 50)
    rows = [dict(n=n, bars=s.nb, unknowns=s.n, code=name, cpu_ms=statistics.median(ts) * 1e3,
                 difference=diff, load=load()) for name, ts in times.items()]
    for row in rows:
        print(f"solve n {n} {row['code']:6s} {row['cpu_ms']:.3f} ms per solve (without the "
              f"triangular solve); results differ by {diff:.1e}", flush=True)
    write(rows, figures / f"scale_solve{'_quick' if args.quick else ''}.csv")


def part_jv(args, figures, tmp):
    """IDA's Jacobian-vector product on the condensed path: the difference quotient
    of the residual (today) against the preconditioner's own matrix (JV_PRODUCT =
    "preconditioner": one solve per Newton iteration, the Jacobian of the last setup),
    at ``--jv-n``, each in its own process, with REFACTOR_TOL and with 0."""
    from daetissue.dae.condensation import REFACTOR_TOL
    n, rows, forces = args.jv_n, [], {}
    for tol in (REFACTOR_TOL, 0.0):
        for jv in ("difference", "preconditioner"):
            load0 = load()
            out = str(Path(tmp) / f"force_jv_{jv}_{tol}.npy")
            row = run(n, "condensed", "auto", out, tol, 1e-6, jv)
            forces[jv, tol] = np.load(out)
            row.update(jv=jv, load=load0,
                       force_diff=relative(forces[jv, tol], forces["difference", REFACTOR_TOL]))
            rows.append(row)
            print(f"jv n {n} {jv:14s} refactor_tol {tol:g} cpu {row['cpu_s']:.2f} s steps "
                  f"{row['steps']} Newton iterations {row['residual_evals']} solves "
                  f"{row['preconditioner_solves']} force vs today {row['force_diff']:.1e}",
                  flush=True)
    write(rows, figures / f"scale_jv{'_quick' if args.quick else ''}.csv")


def part_threads(args, figures, tmp):
    """Both cores (24 Dec): CasADi's "thread" map of the compiled residual chunk
    against its serial map, in one process (CPU and wall per call, medians of 7 x 50,
    alternately, the same numbers?); then the target with PARDISO on 1 and on 2
    threads (PARDISO_THREADS), alternately, each run in its own process, ``--repeats``
    each: CPU and wall, counts, the force against one thread's and between the
    2-thread runs (whether they reproduce)."""
    import daetissue
    from daetissue.dae import system
    from daetissue.model import codegen
    n, rows = args.target_n, []
    grid = daetissue.load_scene(str(ROOT / "models" / "fluidisation_grid.toml"))
    s = system.System(grid.updated({"protocol.oscillation": None, "geometry.nx": n,
                                    "geometry.ny": n}))
    chunk = codegen.compiled_chunk(s.bar.residual, s.broadcast)
    full = s.nb // codegen.CHUNK
    if chunk is not None and full >= 2:
        made = {}
        for name, fn in (("serial", chunk.map(full)), ("thread", chunk.map(full, "thread", 2))):
            bound = made[name] = codegen.BufferedFunction(fn)
            rng = np.random.default_rng(0)              # the same inputs for both
            for key in bound.names:
                bound.inputs[key][:] = rng.random(bound.inputs[key].size) + 1.0
        times = {name: ([], []) for name in made}
        for k in range(7):
            for name in (list(made) if k % 2 == 0 else list(made)[::-1]):
                start, c0 = time.perf_counter(), time.process_time()
                for _ in range(50):
                    made[name].trigger()
                times[name][0].append((time.perf_counter() - start) / 50)
                times[name][1].append((time.process_time() - c0) / 50)
        same = all(np.array_equal(a, b) for a, b in zip(made["serial"].outputs,
                                                         made["thread"].outputs))
        for name, (wall, cpu) in times.items():
            rows.append(dict(what="casadi_map", n=n, bars=full * codegen.CHUNK, side=name,
                             wall_ms=statistics.median(wall) * 1e3,
                             cpu_ms=statistics.median(cpu) * 1e3, identical=same, load=load()))
            print(f"threads map {name:6s} {full} chunks: wall {rows[-1]['wall_ms']:.3f} ms "
                  f"cpu {rows[-1]['cpu_ms']:.3f} ms per call; the same numbers: {same}",
                  flush=True)
    forces = {}
    for k in range(args.repeats):
        for threads in ((1, 2) if k % 2 == 0 else (2, 1)):
            load0 = load()
            out = str(Path(tmp) / f"force_threads_{threads}_{k}.npy")
            row = run(n, "condensed", "auto", out,
                      patches={"daetissue.dae.condensation.PARDISO_THREADS": threads})
            forces.setdefault(threads, []).append(np.load(out))
            row.update(what="pardiso_threads", side=threads, repeat=k, load=load0,
                       force_vs_1=relative(forces[threads][-1], forces.get(1, [None])[0])
                       if 1 in forces else float("nan"))
            rows.append(row)
            print(f"threads pardiso {threads} cpu {row['cpu_s']:6.2f} s wall "
                  f"{row['wall_s']:6.2f} s steps {row['steps']} factorisations "
                  f"{row['factorisations']} solves {row['preconditioner_solves']} "
                  f"load {load0:.1f}", flush=True)
    if 2 in forces and 1 in forces:
        runs = [r for r in rows if r["what"] == "pardiso_threads"]
        print(f"threads pardiso 1 -> 2: {median_change(runs, lambda r: r['side'], 1, 2)}; "
              f"force vs 1 thread {relative(forces[2][0], forces[1][0]):.1e}, between the "
              f"2-thread runs {max(relative(F, forces[2][0]) for F in forces[2]):.1e}, "
              f"between the 1-thread runs "
              f"{max(relative(F, forces[1][0]) for F in forces[1]):.1e}", flush=True)
    write(rows, figures / f"scale_threads{'_quick' if args.quick else ''}.csv")


def part_huge(args, figures, tmp):
    """The 100,000-cell run (316 x 316, stretch + 150 s of recovery, rtol 1e-6, the
    default path) once per factorisation in ``--huge-factorisations`` (default
    "auto,cholmod"), each in its own process: CPU and wall time, counts, peak memory,
    and the force against the first run's."""
    n, rows, first = args.huge_n, [], None
    for name in args.huge_factorisations.split(","):
        load0 = load()
        out = str(Path(tmp) / f"force_huge_{name}.npy")
        row = run(n, "auto", name, out)
        F = np.load(out)
        first = F if first is None else first
        row.update(load=load0, force_diff=relative(F, first))
        rows.append(row)
        print(f"huge n {n} {name:8s} wall {row['wall_s']:7.1f} s cpu {row['cpu_s']:7.1f} s "
              f"steps {row['steps']} factorisations {row['factorisations']} solves "
              f"{row['preconditioner_solves']} peak {row['peak_mb']:.0f} MB force vs first "
              f"{row['force_diff']:.1e} load {load0:.1f}", flush=True)
    write(rows, figures / f"scale_huge{'_quick' if args.quick else ''}.csv")


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="tables' directory (docs/figures)")
    parser.add_argument("--quick", action="store_true", help="small sizes, one repeat")
    parser.add_argument("--parts", default="help,factor,target,big")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--repeats-help", type=int, default=5)
    parser.add_argument("--old", type=Path, default=OLD)
    parser.add_argument("--trees", nargs="*", help="more trees for the start-up: NAME=PATH")
    parser.add_argument("--hooked", action="store_true",
                        help="also this tree with the start-up hooks applied (a copy)")
    parser.add_argument("--cholmod", action="store_true", help="also a cholmod target run")
    parser.add_argument("--pardiso", action="store_true", help="also a pardiso target run")
    parser.add_argument("--factor-sizes", default=None,
                        help="grid sizes n of the part 'factor' (default 100,316)")
    parser.add_argument("--reuse-sizes", default=None,
                        help="grid sizes n of the part 'reuse' (default 100; 316 too: slow)")
    parser.add_argument("--repeats-probe", type=int, default=1)
    parser.add_argument("--probe-n", type=int, default=None, help="grid size of 'probe'")
    parser.add_argument("--jv-n", type=int, default=None, help="grid size of 'jv' (30)")
    parser.add_argument("--huge-factorisations", default="auto,cholmod",
                        help="'huge': the factorisations of the 316 x 316 runs")
    parser.add_argument("--levers", default=",".join(LEVERS),
                        help="'levers': which (off against on)")
    parser.add_argument("--candidates", default=",".join(CANDIDATES),
                        help="'candidates': which (against today's code)")
    parser.add_argument("--target-n", type=int, default=None,
                        help="the target's grid size n (default 100; 12 with --quick)")
    parser.add_argument("--probe-modes", default="colamd,reuse",
                        help="'probe': colamd (the code before) and/or reuse")
    args = parser.parse_args(argv)
    args.repeats = args.repeats or (1 if args.quick else 3)
    args.factor_sizes = ([int(v) for v in args.factor_sizes.split(",")] if args.factor_sizes
                         else [10, 20] if args.quick else [100, 316])
    args.target_n = args.target_n or (12 if args.quick else 100)
    args.exponent_sizes = [8, 12] if args.quick else [10, 32, 100, 316]
    args.pivot_n = 12 if args.quick else 50
    args.jv_n = args.jv_n or (8 if args.quick else 30)
    args.huge_n = 10 if args.quick else 316
    args.reuse_sizes = ([int(v) for v in args.reuse_sizes.split(",")] if args.reuse_sizes
                        else [args.target_n])
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    parts = args.parts.split(",")
    print(f"load at start {load():.1f}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        if "help" in parts:
            part_help(args, figures, tmp)
        if "factor" in parts:
            part_factor(args, figures)
        target_rows = part_target(args, figures, tmp) if "target" in parts else []
        if "big" in parts:
            part_big(args, figures, tmp, target_rows)
        if "reuse" in parts:
            part_reuse(args, figures, tmp)
        if "probe" in parts:
            part_probe(args, figures, tmp)
        if "pivot" in parts:
            part_pivot(args, figures)
        if "versus" in parts:
            part_versus(args, figures, tmp)
        if "solve" in parts:
            part_solve(args, figures)
        if "levers" in parts:
            part_levers(args, figures, tmp)
        if "maps" in parts:
            part_maps(args, figures)
        if "jv" in parts:
            part_jv(args, figures, tmp)
        if "candidates" in parts:
            part_candidates(args, figures, tmp)
        if "threads" in parts:
            part_threads(args, figures, tmp)
        if "huge" in parts:
            part_huge(args, figures, tmp)
    print(f"load at end {load():.1f}", flush=True)


if __name__ == "__main__":
    main()
