"""What forward sensitivities cost (issue 14): p sensitivities against one plain run.

Three scenes: the Fig. 4.7 porous bar (models/fluidisation_single_bar.toml, the whole
1004 s), a 20 x 20 porous grid (models/fluidisation_grid.toml, the stretch and 20 s of
the 1% oscillation at 0.75 Hz) and the 300-cell monolayer
(models/fluidisation_monolayer.toml, its stretch and 20 s of its oscillation).  For
each: the plain run with the linear solver "auto" picks (what a user gets) and with
the condensed GMRES path (the linear algebra the tissues' sensitivities use), then the
run with p = 1, 2 and 6 sensitivities (law.k, law.gamma0, then c1, c2_plus, c2_minus,
c3) out of IDA's error test (the default; the method simulate takes -- staggered from
2500 unknowns on, the augmented DAE below -- is in the ``method`` column, and on the
tissues the other method at p = 1 and 2 beside it), and p = 2 in the
error test (IDAS's errconS), with the sensitivities' difference from a reference (p = 2
in the error test at rtol / 100).  Wall times are medians of ``--repeats`` runs after
a warm-up (``cpu_s``: the mean process time of the repeats); ratios are to the plain
"auto" run.

    python studies/sensitivity_cost.py [--quick] [--repeats 3] [--only bar|grid|monolayer]
                                       [--no-reference] [--sizes 1,2,6] [--out DIR]

``--corrector`` measures the augmented DAE's block corrector out of the error test
against the one before 24 Dec (``--before``, a git revision: its
daetissue/solvers/sensitivity.py loaded beside the current one), the staggered method
beside them: the 5 x 5 porous grid (models/fluidisation_grid.toml, nx = ny = 5, its
stretch and 100 s of its 0.1% oscillation) and the 8 x 8 one (20 s of it), p = 1, 2 and
6, and the 300-cell monolayer shortened as studies/fit_sensitivity.py does (24 s), p =
2; CPU medians of ``--repeats`` (a repeat's runs alternated), over the plain run's
("auto"), steps, and the error of d(force)/dp (max over the parameters of max |error| /
max |reference|) against a run with the sensitivities in the error test at rtol 1e-9
(CasADi's IDAS on the 5 x 5 grid, scikit-sundae's IDA with the exact Newton matrix on
the larger ones) -> ``sensitivity_corrector.csv``.

``--methods`` measures instead where the staggered method starts to pay
(solvers/staggered.py, STAGGERED_FROM): porous grids of 5 x 5 to 20 x 20 cells and the
monolayer, p = 1, 2 and 6 by each method, the CPU time over the plain "auto" run's
(medians of ``--repeats``, the runs of a repeat alternated) ->
``sensitivity_methods.csv``; with ``--large`` the 10,000-cell grid (the stretch and 150 s
of recovery, p = 1 and 2) -> ``sensitivity_methods_large.csv``.
"""

import argparse
import csv
from pathlib import Path
import subprocess
import sys
import time
import types

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402
from daetissue.apps import bench  # noqa: E402
from daetissue.dae.system import System  # noqa: E402
from daetissue.solvers.casadi_ida import AUTO_LIMIT  # noqa: E402
from daetissue.solvers import staggered  # noqa: E402
from daetissue.solvers.sensitivity import SegmentSensitivities  # noqa: E402
from daetissue.solvers.staggered import staggered_applies  # noqa: E402

NAMES = ["law.k", "law.gamma0", "law.c1", "law.c2_plus", "law.c2_minus", "law.c3"]
FIELDS = ["scene", "unknowns", "run", "p", "error_test", "method", "status", "wall_s",
          "cpu_s", "ratio", "steps", "residual_evals", "sensitivity_iterations",
          "sensitivity_error"]


def show(row):
    """One row on a line, as it is measured."""
    print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in row.items()), flush=True)


def write(path, rows, fields):
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)
    print(f"-> {path}")


def scenes(quick):
    bar = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    n, end = (8, 8.0) if quick else (20, 24.0)
    grid = grid.updated({"geometry.nx": n, "geometry.ny": n, "protocol.end": end,
                         "protocol.oscillation.end": end,
                         "protocol.oscillation.amplitude": 0.01, "output.every": 0.25})
    monolayer = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml")
    mend = 8.0 if quick else 24.0
    monolayer = monolayer.updated({"protocol.end": mend, "protocol.oscillation.end": mend,
                                   "output.every": 0.25, "output.fields_every": None})
    if quick:
        bar = bar.updated({"protocol.end": 24.0, "protocol.oscillation.end": 24.0})
    return {"Fig. 4.7 bar": bar, f"{n}x{n} grid": grid, "300-cell monolayer": monolayer}


def measure(name, scene, repeats, reference=True, sizes=(1, 2, 6)):
    """Rows for one scene (without ``reference``: no error test run, no errors)."""
    rtol, atol = scene.solver["rtol"], scene.solver["atol"]
    short = scene.updated({"protocol.end": 0.5, "protocol.strain": [[0.0, 0.0]],
                           "protocol.oscillation": None})
    runs = [("plain auto", dict(), 0, False), ("plain condensed",
                                               dict(linear_solver="condensed"), 0, False)]
    if System(scene).n <= AUTO_LIMIT:      # "auto" is CasADi's IDAS there: the plain
        # run through scikit-sundae, the engine the sensitivities go through, beside it
        runs.insert(1, ("plain scikit-sundae", dict(engine="scikit-sundae"), 0, False))
    # the default: out of the error test (IDAS's errconS off); in it measured with p = 2
    runs += [(f"p = {p}", dict(sensitivities=NAMES[:p]), p, False) for p in sizes]
    if scene.geometry.n_bars > 1:
        # on tissues the other method beside the default (staggered from
        # STAGGERED_FROM unknowns on, the augmented DAE below)
        other = ("augmented" if staggered_applies(System(scene), NAMES[:1])
                 else "staggered")
        runs += [(f"p = {p}, {other}", dict(sensitivities=NAMES[:p],
                                          sensitivity_method=other), p, False)
                 for p in (1, 2)]
    ref = None
    if reference:
        runs += [("p = 2, error test on",
                  dict(sensitivities=NAMES[:2], sensitivity_error_test=True), 2, True)]
        reference = daetissue.simulate(scene, rtol=rtol / 100, atol=atol / 100,
                                       sensitivities=NAMES[:2], sensitivity_error_test=True)
        ref = np.array([reference.sensitivities[k]["force"] for k in NAMES[:2]])
    rows, base = [], None
    for label, options, p, error_test in runs:
        warm = {k: v for k, v in options.items()}
        cpu = time.process_time()
        r, wall, _ = bench.timed(
            lambda: daetissue.simulate(scene, rtol=rtol, atol=atol, **options), repeats,
            warmup=lambda: daetissue.simulate(short, rtol=rtol, atol=atol, **warm))
        cpu = (time.process_time() - cpu) / (repeats + 1)   # the warm-up's is short
        base = wall if base is None else base
        error = np.nan
        if ref is not None and p >= 2 and r.success and len(r.t) == ref.shape[1]:
            got = np.array([r.sensitivities[k]["force"] for k in NAMES[:2]])
            error = float((np.abs(got - ref).max(axis=1) / np.abs(ref).max(axis=1)).max())
        row = {"scene": name, "unknowns": r.n_unknowns, "run": label, "p": p,
               "error_test": error_test, "method": r.stats.get("sensitivity_method", ""),
               "status": r.status, "wall_s": wall, "cpu_s": cpu,
               "ratio": wall / base, "steps": r.steps, "residual_evals": r.residual_evals,
               "sensitivity_iterations": r.stats.get("sensitivity_iterations", ""),
               "sensitivity_error": error}
        rows.append(row)
        show(row)
    return rows


def methods_rows(quick, repeats, large=False):
    """CPU ratios to the plain run of p sensitivities by each method, by size (with
    ``large``: the 10,000-cell grid instead, the stretch and 150 s of recovery of
    studies/scale.py's target, p = 1 and 2)."""
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    end = 8.0 if quick else 24.0
    cases = [(f"{n}x{n} grid", grid.updated(
        {"geometry.nx": n, "geometry.ny": n, "protocol.end": end,
         "protocol.oscillation.end": end, "protocol.oscillation.amplitude": 0.01,
         "output.every": 0.25})) for n in ((3, 5, 8) if quick else (5, 8, 12, 20))]
    if not quick:
        cases.append(("300-cell monolayer", scenes(False)["300-cell monolayer"]))
    sizes = (1, 2, 6)
    if large:
        cases = [("100x100 grid, stretch + 150 s", grid.updated(
            {"protocol.oscillation": None, "protocol.end": 154.0, "output.every": 7.7,
             "geometry.nx": 100, "geometry.ny": 100}))]
        sizes = (1, 2)
    runs = [("plain", 0, None)] + [(f"p = {p}, {m}", p, m) for p in sizes
                                   for m in ("staggered", "augmented")]
    rows = []
    for name, scene in cases:
        cpu = {label: [] for label, _, _ in runs}
        for _ in range(repeats):
            for label, p, method in runs:
                options = (dict(sensitivities=NAMES[:p], sensitivity_method=method)
                           if p else {})
                start = time.process_time()
                r = daetissue.simulate(scene, **options)
                cpu[label].append(time.process_time() - start)
        base = float(np.median(cpu["plain"]))
        for label, p, method in runs:
            rows.append({"scene": name, "unknowns": r.n_unknowns, "run": label, "p": p,
                         "method": method or "", "cpu_s": float(np.median(cpu[label])),
                         "ratio": float(np.median(cpu[label])) / base})
            show(rows[-1])
    return rows


def before_integrator(rev):
    """SensitivityIDA as daetissue/solvers/sensitivity.py had it at git revision
    ``rev``, loaded as a module of its own beside the current one."""
    source = subprocess.run(["git", "show", f"{rev}:daetissue/solvers/sensitivity.py"],
                            cwd=ROOT, capture_output=True, text=True, check=True).stdout
    module = types.ModuleType("daetissue.solvers._sensitivity_before")
    module.__package__ = "daetissue.solvers"
    exec(compile(source, f"{rev}:daetissue/solvers/sensitivity.py", "exec"),
         module.__dict__)
    # the current SegmentSensitivities last in its bases (shadowed by its own): what
    # simulate recognises as a sensitivity integrator
    return type("SensitivityIDABefore", (module.SensitivityIDA, SegmentSensitivities), {})


def corrector_rows(repeats, before):
    """The block corrector out of the error test, before and now (module docstring)."""
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    monolayer = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml")
    cases = [(f"{n}x{n} grid, {end:g} s", grid.updated(
        {"geometry.nx": n, "geometry.ny": n, "protocol.end": end,
         "protocol.oscillation.end": end}), sizes) for n, end, sizes in
        ((5, 104.0, (1, 2, 6)), (8, 24.0, (1, 2, 6)))]
    cases.append(("300-cell monolayer, 24 s", monolayer.updated(
        {"protocol.end": 24.0, "protocol.oscillation.end": 24.0, "output.every": 0.25,
         "output.fields_every": None}), (2,)))
    now, old = staggered.SensitivityIDA, before_integrator(before)
    rows = []
    for name, scene, sizes in cases:
        runs = [("plain", 0, None, None)] + [
            (f"p = {p}, {label}", p, method, cls) for p in sizes
            for label, method, cls in (("before", "augmented", old),
                                       ("now", "augmented", now),
                                       ("staggered", "staggered", None))]
        # the engine "auto" picks: CasADi's IDAS below 128 bars, else scikit-sundae's
        # augmented DAE with the exact Newton matrix (the default in the error test)
        refs = {p: daetissue.simulate(scene, sensitivities=NAMES[:p],
                                      sensitivity_error_test=True, rtol=1e-9,
                                      atol=1e-12, keep_fields=False) for p in sizes}
        cpu = {label: [] for label, *_ in runs}
        found = {}
        for _ in range(repeats):
            for label, p, method, cls in runs:
                options = (dict(sensitivities=NAMES[:p], sensitivity_method=method,
                                engine="scikit-sundae") if p else {})
                staggered.SensitivityIDA = cls or now
                try:
                    start = time.process_time()
                    found[label] = daetissue.simulate(scene, keep_fields=False, **options)
                    cpu[label].append(time.process_time() - start)
                finally:
                    staggered.SensitivityIDA = now
        base = float(np.median(cpu["plain"]))
        for label, p, method, cls in runs:
            r, error = found[label], np.nan
            if p and r.success:
                ref = refs[p].sensitivities
                error = max(float(np.abs(r.sensitivities[k]["force"] - ref[k]["force"]).max()
                                  / np.abs(ref[k]["force"]).max()) for k in NAMES[:p])
            rows.append({"scene": name, "unknowns": r.n_unknowns, "run": label, "p": p,
                         "method": r.stats.get("sensitivity_method", ""),
                         "status": r.status, "cpu_s": float(np.median(cpu[label])),
                         "ratio": float(np.median(cpu[label])) / base, "steps": r.steps,
                         "sensitivity_error": error})
            show(rows[-1])
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="shorter runs, an 8x8 grid")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    parser.add_argument("--only", default=None, help="one scene: bar, grid or monolayer")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the error-test run and the reference (the errors)")
    parser.add_argument("--sizes", default="1,2,6", help="numbers of sensitivities")
    parser.add_argument("--methods", action="store_true",
                        help="staggered against augmented by size instead")
    parser.add_argument("--large", action="store_true",
                        help="with --methods: the 10,000-cell grid (stretch + recovery)")
    parser.add_argument("--corrector", action="store_true",
                        help="the block corrector out of the error test, before and now")
    parser.add_argument("--before", default="eec6b8d",
                        help="with --corrector: the git revision of the corrector before")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    if args.corrector:
        rows = corrector_rows(args.repeats, args.before)
        write(figures / "sensitivity_corrector.csv", rows, list(rows[0]))
        return
    if args.methods:
        rows = methods_rows(args.quick, 1 if args.quick else args.repeats, args.large)
        tag = "_quick" if args.quick else "_large" if args.large else ""
        write(figures / f"sensitivity_methods{tag}.csv", rows, list(rows[0]))
        return
    rows = []
    for name, scene in scenes(args.quick).items():
        if args.only and args.only not in name:
            continue
        rows += measure(name, scene, 1 if args.quick else args.repeats,
                        not args.no_reference, [int(v) for v in args.sizes.split(",")])
    tag = ("_quick" if args.quick else "") + (f"_{args.only}" if args.only else "")
    write(figures / f"sensitivity_cost{tag}.csv", rows, FIELDS)


if __name__ == "__main__":
    main()
