"""Sensitivity runs through both engines (issue 14): scikit-sundae's IDA on our augmented
DAE against CasADi's IDAS on the same DAE in semi-explicit form
(daetissue/solvers/casadi_sensitivity.py), by size -- the evidence for what "auto"
takes (``choose_engine``, daetissue/solvers/casadi_ida.py).

Scenes: the Fig. 4.7 porous bar shortened to 104 s; the three-branch Maxwell relaxation
(models/relaxation_three_branch_maxwell.toml); porous grids of 2 x 2 to 7 x 7 cells
(models/fluidisation_grid.toml, 104 s: the stretch, then the 0.1% oscillation).  For
each, p = 1, 2 and 6 sensitivities (the law's first p parameters that sensitivities
accept), in and out of the error test, by each engine: the CPU time (median of
``--repeats`` after an untimed pass, the runs of a repeat alternated) over the plain
run's ("auto": CasADi's
IDAS up to 16 unknowns, scikit-sundae's IDA above), and the largest relative error of
the force's sensitivities against a reference (CasADi's engine in the error test at
rtol / 1000).

    python studies/sensitivity_engines.py [--quick] [--repeats 3] [--out DIR]
                                          -> sensitivity_engines.csv
"""

import argparse
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
import daetissue  # noqa: E402
from daetissue.dae.sensitivity import allowed_names, rest_state_depends_on  # noqa: E402
from daetissue.dae.system import System  # noqa: E402
from sensitivity_cost import show, write  # noqa: E402  (studies/sensitivity_cost.py)

ENGINES = ("scikit-sundae", "casadi")
FIELDS = ["scene", "unknowns", "p", "augmented", "error_test", "engine", "status",
          "cpu_s", "ratio", "steps", "error"]


def scenes(quick):
    bar = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    end = 24.0 if quick else 104.0
    out = {"Fig. 4.7 bar": bar.updated({"protocol.end": end,
                                         "protocol.oscillation.end": end}),
           "three-branch Maxwell bar": daetissue.load_scene(
               ROOT / "models" / "relaxation_three_branch_maxwell.toml")}
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    for n in ((2, 3) if quick else (2, 3, 5, 7)):
        out[f"{n}x{n} grid"] = grid.updated({"geometry.nx": n, "geometry.ny": n,
                                             "protocol.end": end,
                                             "protocol.oscillation.end": end})
    return out


def names_of(scene, p):
    """The first p parameters of the scene's law that sensitivities accept."""
    usable = [n for n in allowed_names(scene) if n == "protocol.amplitude"
              or not rest_state_depends_on(scene, n)]
    return usable[:p]


def cpu_of(run):
    start = time.process_time()
    result = run()
    return time.process_time() - start, result


def measure(name, scene, repeats, sizes=(1, 2, 6)):
    rtol, atol = scene.solver["rtol"], scene.solver["atol"]
    n = System(scene).n
    cases = [(None, False, "auto")] + [(p, et, e) for p in sizes for et in (False, True)
                                       for e in ENGINES]
    times = {c: [] for c in cases}
    results = {}
    for warm in [True] + [False] * repeats:     # a first pass untimed: the warm-up
        for case in cases:
            p, error_test, engine = case
            extra = ({} if p is None else dict(sensitivities=names_of(scene, p),
                                              sensitivity_error_test=error_test))
            t, r = cpu_of(lambda: daetissue.simulate(scene, engine=engine,
                                                     keep_fields=False, **extra))
            if not warm:
                times[case].append(t)
            results[case] = r
    base = float(np.median(times[cases[0]]))
    rows = []
    for p in sizes:
        names = names_of(scene, p)
        ref = daetissue.simulate(scene, rtol=rtol / 1000, atol=atol / 1000,
                                 sensitivities=names, sensitivity_error_test=True,
                                 engine="casadi", keep_fields=False).sensitivities
        for case in cases[1:]:
            if case[0] != p:
                continue
            r = results[case]
            error = np.nan
            if r.success:
                error = max(float(np.abs(r.sensitivities[k]["force"] - ref[k]["force"]).max()
                                  / np.abs(ref[k]["force"]).max()) for k in names)
            cpu = float(np.median(times[case]))
            rows.append({"scene": name, "unknowns": n, "p": len(names),
                         "augmented": n * (len(names) + 1), "error_test": case[1],
                         "engine": case[2], "status": r.status, "cpu_s": cpu,
                         "ratio": cpu / base, "steps": r.steps, "error": error})
            show(rows[-1])
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="short runs, small grids")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else ROOT / "docs" / "figures"
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, scene in scenes(args.quick).items():
        rows += measure(name, scene, 1 if args.quick else args.repeats)
    write(out / "sensitivity_engines.csv", rows, FIELDS)


if __name__ == "__main__":
    main()
