"""Remodelling runs measured (issue 13): cost, number of changes, memory, and the
residual stress a stretch-and-release leaves.

Cases, each in its own process (peak memory is the process's):

* ``hold``    a monolayer of CELLS cells (default 2000, Maxwell bars k = 1, eta = 10)
              stretched 50% in 5 s and held to t = 105 s, with and without
              remodelling, REPEATS times alternately (with first, then without first):
              the medians of the wall and CPU time ratios, changes, cost per change
              split into triangulate / rebuild System / new IDA / re-equilibrate (wall
              and CPU), peak memory and the memory growth from the first change to the
              last;
* ``shear``   500 cells, 100% simple shear in 10 s (driven top moved along x), Maxwell
              bars with eta = 1 (with eta = 10 the network buckles near 30% shear,
              with or without remodelling: IDA stops on a singular equilibrium
              Jacobian); the alive bars are compared at every output with the filtered
              Delaunay triangulation of the positions computed independently (SciPy,
              tests/test_remodelling.py::rule_bars);
* ``release`` 300 cells stretched 50% in 5 s, held 20 s, released to 25% in 5 s and
              held 20 s, with and without remodelling: the force left at the end,
              drawn with the tissue before and after, changed bars coloured.

    python studies/remodelling.py [--cells 2000] [--repeats 3] [--quick]
        [--cases hold shear release]

writes docs/figures/remodelling.json (the rows of the cases not run are kept from its
last version), remodelling_release.png and remodelling_tissue.png.

    python studies/remodelling.py --old OTHER_CHECKOUT [--cells 2000] [--repeats 2]

runs only the hold with remodelling, by the other checkout's code and by this tree's,
alternately (docs/figures/remodelling_old.json).

    python studies/remodelling.py --counts END [--cells 2000] [--old OTHER_CHECKOUT]
        [--restart-step X]

runs only the stretch to END s (<= 5) and counts factorisations, triangulations and
how often a rebuilt topology stood, by this tree (and the other one's code).

    python studies/remodelling.py --levers --counts END [--cells 2000] [--repeats 2]

runs that stretch with the LEVERS flags all off, one at a time on and all on, each
in its own process, rotated per round (docs/figures/remodelling_levers.json).

    python studies/remodelling.py --counts END --cells 2000 --profile FILE

runs that stretch by this tree in this process under cProfile (stats in FILE).  ``--quick`` runs 300 / 150 / 120 cells (a smoke test).
"""

import argparse
import json
import os
from pathlib import Path
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"
# Maxwell bars (3.1-3.23): the porous tissue law of 4.5.3 leaves its admissible domain
# (P > P0 (1 + c1)/c1) at about t = 44 s of a 50% hold, with or without remodelling
LAW = {"type": "maxwell", "k": 1.0, "eta": 10.0}
# the shear: relaxed quickly enough that the bars of the compressed diagonal do not
# buckle the network (at eta = 10 it buckles near t = 3.2 s without remodelling)
SHEAR_LAW = {"type": "maxwell", "k": 1.0, "eta": 1.0}
FILTER = 0.2
# the flags of the levers of 24 Dec that change numbers (--levers): the equilibrium's
# factor by CHOLMOD, and that factor offered to IDA's first preconditioner setup
LEVERS = {"cholmod": ("consistent", "CHOLMOD_POSITIONS"),
          "offer": ("ida", "RESTART_FACTOR")}


def scene_of(cells, protocol, direction="y", remodel=True, seed=7, every=1.0, law=None):
    import daetissue
    from daetissue.scene.synthetic import make_tissue

    P = make_tissue(cells, "rect", "random", seed=seed, jitter=0.1)
    folder = Path(tempfile.mkdtemp(prefix="remodelling-"))
    np.savetxt(folder / "cells.csv", P, delimiter=",", header="x,y", comments="",
               fmt="%.17g")
    data = {"geometry": {"type": "points", "file": str(folder / "cells.csv"),
                         "filter": FILTER},
            "law": law or LAW, "boundary": {"fixed": "bottom", "driven": "top",
                                        "direction": direction},
            "protocol": protocol, "output": {"every": every}}
    if remodel:
        data["remodelling"] = {}
    return daetissue.scene_from_dict(data)


def rss_mb():
    """The resident memory of this process now (MB)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def one(case, cells, remodel, out, linear_solver=None):
    """Run one case in this process; returns its numbers."""
    import daetissue
    from daetissue.results import recorder as recorder_module
    from daetissue.solvers import driver

    protocols = {
        "hold": {"strain": [[0.0, 0.0], [5.0, 0.5]], "end": 105.0},
        "shear": {"strain": [[0.0, 0.0], [10.0, 1.0]], "end": 10.0},
        # released to half the stretch: a full release puts the relaxed Maxwell bars
        # in compression and the network buckles (singular equilibrium near t = 28 s,
        # with or without remodelling)
        "release": {"strain": [[0.0, 0.0], [5.0, 0.5], [25.0, 0.5], [30.0, 0.25]],
                    "end": 50.0}}
    law = SHEAR_LAW if case == "shear" else LAW
    scene = scene_of(cells, protocols[case], "x" if case == "shear" else "y", remodel,
                     every=0.5 if case == "release" else 1.0, law=law)
    if case == "shear":
        # the scene's strain is the displacement over H, the distance of the two sets'
        # means along x (small): the strain that moves the top by 100% of the height
        b, X = scene.boundary, scene.geometry.X
        height = X[b.driven, 1].mean() - X[b.fixed, 1].mean()
        protocols[case]["strain"][1][1] = height / abs(b.H)
        scene = scene_of(cells, protocols[case], "x", remodel, every=0.5, law=law)
    memory = []
    remodellers = []
    original_change = recorder_module.Recorder.topology_change
    original_init = driver.Remodeller.__init__

    def change(self, *args):
        memory.append(rss_mb())
        return original_change(self, *args)

    def init(self, *args):
        original_init(self, *args)
        remodellers.append(self)

    recorder_module.Recorder.topology_change = change
    driver.Remodeller.__init__ = init
    start, cpu = time.perf_counter(), time.process_time()
    result = daetissue.simulate(scene, "ida", out=out, linear_solver=linear_solver)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    row = {"case": case, "cells": cells, "remodel": remodel, "status": result.status,
           "message": result.message, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
           "steps": result.steps,
           "n_bars_start": int(len(scene.geometry.bars)),
           "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
           "force_end": float(result.force[-1]), **{k: result.stats.get(k) for k in (
               "topology_changes", "bars_removed", "bars_added", "topology_stops",
               "topology_unsettled", "topology_holding", "topology_withdrawn",
               "linear_solver")}}
    if remodellers:
        cost = remodellers[0].cost
        changes = max(result.stats.get("topology_changes") or 0, 1)
        cpu_cost = remodellers[0].cost_cpu
        row["cost_s"] = {k: round(v, 4) for k, v in cost.items()}
        row["cost_cpu_s"] = {k: round(v, 4) for k, v in cpu_cost.items()}
        row["cost_per_change_s"] = round(sum(cost.values()) / changes, 4)
        row["cost_cpu_per_change_s"] = round(sum(cpu_cost.values()) / changes, 4)
    if memory:
        row["rss_first_change_mb"] = round(memory[0], 1)
        row["rss_last_change_mb"] = round(memory[-1], 1)
    if case == "shear" and result.alive is not None:
        row.update(rule_check(result))
    return row


def rule_check(result):
    """At how many outputs the alive bars are the rule's, computed independently of
    the package (SciPy and the r/R filter of tests/test_remodelling.py): exactly the
    filtered Delaunay triangulation (``rule_bars``), and the rule as stated where it
    cycles, up to held near-ties (``rule_bars_within``), with the largest in-circle
    value of a held edge and the number of held flips and filter decisions."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_remodelling import rule_bars, rule_bars_within

    exact, stated, worst, held = [], [], 0.0, []
    for k in range(len(result.fields_t)):
        alive = {tuple(b) for b in result.bars[result.alive[k]].tolist()}
        bars, value, flips, decisions = rule_bars_within(result.x[k], FILTER, alive)
        exact.append(alive == rule_bars(result.x[k], FILTER))
        stated.append(alive == bars)
        worst = max(worst, value)
        held.append([flips, decisions])
    return {"outputs": len(exact), "outputs_with_the_rule_bars": int(sum(exact)),
            "outputs_with_the_stated_rule_bars": int(sum(stated)),
            "outputs_differing_at_t": [float(t) for t, ok in
                                       zip(result.fields_t, stated) if not ok],
            "held_flips_and_filter_decisions": held,
            "largest_held_incircle_value": round(float(worst), 4)}


def run_case(case, cells, remodel, out, root=ROOT):
    """``one`` in a fresh process (its own peak memory), with the package and this
    study of the tree ``root`` (another checkout: its code, side by side)."""
    code = (f"import sys, json; sys.path.insert(0, {str(Path(root) / 'studies')!r}); "
            f"import remodelling as r; "
            f"print(json.dumps(r.one({case!r}, {cells}, {remodel}, {str(out)!r})))")
    env = {**os.environ, "PYTHONPATH": str(root)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=root)
    if done.returncode:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def pictures(release_dirs, path_curve, path_tissue):
    """The force of the stretch-and-release with and without remodelling, and the
    tissue before the stretch and at the end with the bars that changed coloured."""
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from daetissue.results.rundir import load_series

    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for label, folder in release_dirs.items():
        s = load_series(folder)
        ax.plot(s["t"], s["force"], label=label)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("force on the driven side")
    ax.legend()
    ax.set_title("50% stretch, hold, release, hold: the remodelled tissue keeps a stress")
    fig.savefig(path_curve, dpi=120)

    with np.load(Path(release_dirs["with remodelling"]) / "fields.npz") as f:
        x, bars, alive = f["x"], f["bars"], f["alive"]
    fig = Figure(figsize=(10, 5), layout="constrained")
    axes = fig.subplots(1, 2)
    n0 = int(alive[0].sum())
    for ax, k, title in ((axes[0], 0, "t = 0"), (axes[1], -1, "end (after release)")):
        kept = alive[k]
        segments = x[k][bars[kept]]
        new = np.flatnonzero(kept) >= n0
        colours = np.where(new, "tab:red", "0.55")
        ax.add_collection(LineCollection(segments, colors=colours,
                                         linewidths=np.where(new, 1.6, 0.6)))
        if k == -1:
            gone = ~alive[-1][:n0]
            ax.add_collection(LineCollection(x[k][bars[:n0][gone]], colors="tab:blue",
                                             linewidths=1.0, linestyles=":"))
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(title + ("" if k == 0 else ": new bars red, removed dotted blue"))
        ax.set_axis_off()
    fig.savefig(path_tissue, dpi=120)


def counts(cells, end, restart_step=None, levers=None):
    """The stretch of the hold up to ``end`` (<= 5 s: the strain ramp to 0.1 end) with
    remodelling, in this process, counting what a change costs in calls: sparse
    factorisations in dae/consistent.py, rule triangulations, and where the tree has
    it, how often the rebuilt topology stood (topology.stands), the preconditioners'
    factorisations and the first setups that took the change's equilibrium factor
    (CondensedSolver.adopted); ``restart_step`` overrides solvers/ida.py
    RESTART_STEP; ``levers`` (a dict of LEVERS' names to booleans) sets those flags,
    and the CPU time of each part of the changes (Remodeller.cost_cpu) is reported."""
    import daetissue
    from daetissue.dae import condensation, consistent, topology
    from daetissue.solvers import driver, ida

    if restart_step is not None:
        ida.RESTART_STEP = restart_step
    modules = {"consistent": consistent, "ida": ida}
    for name, on in (levers or {}).items():
        module, flag = LEVERS[name]
        setattr(modules[module], flag, bool(on))
    calls = {"factorisations": 0, "triangulations": 0, "stands": 0, "stood": 0}

    def counted(module, name, key, true_key=None):
        fn = getattr(module, name, None)
        if fn is None:
            return

        def wrapper(*args, **kwargs):
            out = fn(*args, **kwargs)
            calls[key] += 1
            if true_key is not None:
                calls[true_key] += bool(out)
            return out
        setattr(module, name, wrapper)

    counted(consistent, "_factorise", "factorisations")
    counted(topology, "triangulate", "triangulations")
    counted(topology, "stands", "stands", "stood")
    made, remodellers = [], []
    original_prepare = condensation.CondensedSolver._prepare
    original_init = driver.Remodeller.__init__

    def prepare(self):
        original_prepare(self)
        made.append(self)

    # the CPU time of IDA's preconditioner setups and solves (the factor offered to
    # the first setup trades a factorisation for solves with a factor 1% off)
    spent = {"setup": 0.0, "solve": 0.0}

    def timed(name):
        fn = getattr(condensation.CondensedSolver, name)

        def wrapper(*args, **kwargs):
            start = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.process_time() - start
        setattr(condensation.CondensedSolver, name, wrapper)

    timed("setup")
    timed("solve")

    def init(self, *args):
        original_init(self, *args)
        remodellers.append(self)

    condensation.CondensedSolver._prepare = prepare
    driver.Remodeller.__init__ = init
    ramp = min(end, 5.0)
    scene = scene_of(cells, {"strain": [[0.0, 0.0], [ramp, 0.1 * ramp]], "end": end})
    cpu = time.process_time()
    result = daetissue.simulate(scene, "ida")
    row = {"cells": cells, "end": end, "restart_step": ida.RESTART_STEP,
           "levers": levers, "cpu_s": round(time.process_time() - cpu, 2),
           "steps": result.steps, "changes": result.stats.get("topology_changes"),
           "stops": result.stats.get("topology_stops"),
           "force_end": float(result.force[-1]), **calls,
           "preconditioners": len(made),
           "preconditioner_factorisations": sum(m.factorisations for m in made),
           "adopted": sum(getattr(m, "adopted", 0) for m in made),
           "preconditioner_solves": sum(m.solves for m in made),
           "preconditioner_cpu_s": {k: round(v, 3) for k, v in spent.items()},
           "load": os.getloadavg()[0]}
    if remodellers:
        row["cost_cpu_s"] = {k: round(v, 3) for k, v in remodellers[0].cost_cpu.items()}
    return row


def counts_in(tree, cells, end, restart_step=None, levers=None):
    """:func:`counts` by the package of ``tree`` (this study's code), in its own
    process."""
    code = (f"import sys, json; sys.path.insert(0, {str(ROOT / 'studies')!r}); "
            f"import remodelling as r; print(json.dumps(r.counts({cells}, {end}, "
            f"{restart_step}, {levers!r})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(tree)}, cwd=tree)
    if done.returncode:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def compare_levers(cells, end, repeats):
    """The stretch of :func:`counts` with each setting of LEVERS' flags (all off, one
    at a time on, all on), each run in its own process, the settings in a rotated
    order per round; writes docs/figures/remodelling_levers.json with the CPU medians
    and every run's counts and end force."""
    names = list(LEVERS)
    settings = ([dict.fromkeys(names, False)]
                + [{n: n == m for n in names} for m in names[:-1]]
                + [dict.fromkeys(names, True)])
    rows = []
    for k in range(repeats):
        for levers in settings[k % len(settings):] + settings[:k % len(settings)]:
            rows.append(counts_in(ROOT, cells, end, None, levers))
            print(json.dumps(rows[-1]), flush=True)
    label = lambda levers: "+".join(n for n, on in levers.items() if on) or "none"
    medians = {label(s): float(np.median([r["cpu_s"] for r in rows
                                          if r["levers"] == s])) for s in settings}
    summary = {"command": f"python studies/remodelling.py --levers --counts {end} "
                          f"--cells {cells} --repeats {repeats}",
               "cpu_s_median": medians, "rows": rows}
    FIGURES.mkdir(parents=True, exist_ok=True)
    (FIGURES / "remodelling_levers.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}))


def old_against_new(old, cells, repeats):
    """The hold with remodelling by the code of checkout ``old`` and of this tree,
    alternately (old first, then new first), each run in its own process; writes
    docs/figures/remodelling_old.json with the medians of the CPU times, and the end
    force differences of each pair."""
    work = Path(tempfile.mkdtemp(prefix="remodelling-old-"))
    rows = []
    for k in range(repeats):
        for tree in ((old, ROOT) if k % 2 == 0 else (ROOT, old)):
            row = run_case("hold", cells, True, work / f"{k}-{Path(tree).name}", tree)
            row["tree"] = "new" if tree == ROOT else "old"
            row["load"] = os.getloadavg()[0]
            rows.append(row)
            print(json.dumps(row), flush=True)
    cpu = {t: float(np.median([r["cpu_s"] for r in rows if r["tree"] == t]))
           for t in ("old", "new")}
    force = {t: [r["force_end"] for r in rows if r["tree"] == t] for t in ("old", "new")}
    summary = {"command": f"python studies/remodelling.py --old {old} --cells {cells} "
                          f"--repeats {repeats}",
               "rows": rows, "cpu_s_median": cpu,
               "cpu_ratio_new_over_old": round(cpu["new"] / cpu["old"], 3),
               "force_end_difference": [abs(a - b) for a, b in zip(force["old"],
                                                                   force["new"])]}
    FIGURES.mkdir(parents=True, exist_ok=True)
    (FIGURES / "remodelling_old.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=2000)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--cases", nargs="+", default=["hold", "shear", "release"])
    parser.add_argument("--repeats", type=int, default=3,
                        help="runs of the hold case with and without, alternately")
    parser.add_argument("--old", type=Path, default=None,
                        help="another checkout: the hold with remodelling by its code "
                             "and by this tree's, alternately, REPEATS pairs "
                             "(remodelling_old.json); nothing else is run")
    parser.add_argument("--counts", type=float, default=None, metavar="END",
                        help="only the stretch to END s with call counts (counts()), "
                             "by this tree and, with --old, the other one")
    parser.add_argument("--restart-step", type=float, default=None,
                        help="with --counts: solvers/ida.py RESTART_STEP")
    parser.add_argument("--profile", type=Path, default=None, metavar="FILE",
                        help="with --counts: that stretch by this tree in this "
                             "process under cProfile, its stats written to FILE")
    parser.add_argument("--levers", action="store_true",
                        help="with --counts: the stretch with the LEVERS flags off, "
                             "one at a time and all on, REPEATS rounds "
                             "(remodelling_levers.json)")
    args = parser.parse_args(argv)
    if args.levers:
        return compare_levers(args.cells, args.counts or 1.5, args.repeats)
    if args.profile is not None:
        import cProfile

        profile = cProfile.Profile()
        row = profile.runcall(counts, args.cells, args.counts or 1.5, args.restart_step)
        profile.dump_stats(str(args.profile))
        print(json.dumps(row))
        return
    if args.counts is not None:
        trees = [ROOT] + ([args.old] if args.old is not None else [])
        for tree in trees:
            row = counts_in(tree, args.cells, args.counts, args.restart_step)
            print(str(tree), json.dumps(row), flush=True)
        return
    if args.old is not None:
        return old_against_new(args.old, args.cells, args.repeats)
    sizes = {"hold": 300, "shear": 150, "release": 120} if args.quick else \
        {"hold": args.cells, "shear": 500, "release": 300}
    work = Path(tempfile.mkdtemp(prefix="remodelling-study-"))
    name = "remodelling_quick" if args.quick else "remodelling"
    # the rows of the cases not run now are kept from the last run of each
    previous = FIGURES / f"{name}.json"
    rows = [r for r in (json.loads(previous.read_text())["rows"] if previous.exists()
                        else []) if r["case"] not in args.cases]
    for case in args.cases:
        repeats = args.repeats if case == "hold" else 1
        order = [(True, False) if k % 2 == 0 else (False, True) for k in range(repeats)]
        for remodel in (sum(order, ()) if case != "shear" else (True,)):
            out = work / f"{case}-{'on' if remodel else 'off'}"
            row = run_case(case, sizes[case], remodel, out)
            rows.append(row)
            print(json.dumps(row), flush=True)
            FIGURES.mkdir(parents=True, exist_ok=True)
            (FIGURES / ("remodelling_quick_rows.json" if args.quick else
                        "remodelling_rows.json")).write_text(json.dumps(rows, indent=2))
    hold = {on: [r for r in rows if r["case"] == "hold" and r["remodel"] == on]
            for on in (True, False)}
    median = lambda on, key: float(np.median([r[key] for r in hold[on]]))
    summary = {"rows": rows,
               "command": "python studies/remodelling.py" + (" --quick" if args.quick
                                                             else ""),
               "cases_last_run": args.cases}
    if hold[True] and hold[False]:
        for key in ("wall_s", "cpu_s"):
            summary[f"hold_{key[:-2]}_ratio_median"] = round(
                median(True, key) / median(False, key), 2)
            summary[f"hold_{key}_median"] = {"with": median(True, key),
                                             "without": median(False, key)}
    FIGURES.mkdir(parents=True, exist_ok=True)
    (FIGURES / f"{name}.json").write_text(json.dumps(summary, indent=2) + "\n")
    if "release" not in args.cases:
        return
    pictures({"with remodelling": work / "release-on",
              "without remodelling": work / "release-off"},
             FIGURES / f"{name}_release.png", FIGURES / f"{name}_tissue.png")
    print(f"-> {FIGURES / f'{name}.json'}")


if __name__ == "__main__":
    main()
