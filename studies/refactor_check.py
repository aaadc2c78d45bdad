"""Before and after the re-layering (issue 12): the same series, at the same speed.

Equivalence: every scene of ``models/`` (the two 1004 s fluidisation scenes cut to the
stretch and 20 s of oscillation, ``protocol.end`` and ``protocol.oscillation.end`` at
24 s; the others are short already) is run by the old tree and by the new one, each in
its own subprocess with ``PYTHONPATH=<tree>``, from the same scene dictionary: IDA at the
scene's own tolerances, and the theta-scheme too on the single-bar scenes.  Each run
writes ``series.csv``; the two are compared column by column, the difference of a column
scaled by its largest magnitude,

    rel = max_i |new_i - old_i| / max_i max(|new_i|, |old_i|)      (0 for a zero column),

since a pointwise ratio is meaningless where a signal crosses zero.  A run passes when
both trees finish with the same columns and rows and every ``rel`` <= 1e-12.

Timing: the bar and the 10 x 10 grid of ``studies/core_timing.py`` (the same whole
1004 s scenes, cut as above with ``--quick``; rtol 1e-6, atol 1e-9 and its warm-up run), old and new alternately in fresh
subprocesses (old first on even repeats, new first on odd ones, so a drift of the
machine does not favour either), ``simulate``'s in-process wall time only; medians and
the new/old ratio.

    python studies/refactor_check.py [--quick] [--old /work/baseline] [--new .] [--out DIR]
        -> docs/figures/refactor_check.csv, docs/figures/refactor_timing.csv
"""

import argparse
import csv
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import tomllib

ROOT = Path(__file__).resolve().parents[1]
BASELINE = Path("/work/baseline")
TOLERANCE = 1e-12
SHORT_END = 24.0                   # the stretch (0-4 s) and 20 s of the oscillation
TIMED = ("fluidisation_single_bar", "fluidisation_grid")       # core_timing.py's scenes
QUICK = ("maxwell_exponential_fig3_5", "elastic_grid")

# Run in the tree under test: a list of jobs on stdin, one JSON line of outcomes out.
# The tree's own daetissue must be the one imported (not the editable install).
WORKER = r"""
import json, sys, time
from pathlib import Path
tree = Path(sys.argv[1]).resolve()
import daetissue
if tree not in Path(daetissue.__file__).resolve().parents:
    sys.exit(f"imported {daetissue.__file__}, not the tree {tree}")
outcomes = []
for job in json.load(sys.stdin):
    scene = daetissue.scene_from_dict(job["data"], job["source"], Path(job["base"]))
    try:
        if job.get("warmup"):
            daetissue.simulate(scene.updated(job["warmup"]), rtol=job["rtol"])
        start = time.perf_counter()
        r = daetissue.simulate(scene, method=job["method"], rtol=job.get("rtol"),
                               atol=job.get("atol"), out=job.get("out"))
        wall = time.perf_counter() - start
        outcomes.append({"status": r.status, "steps": r.steps, "wall_s": wall,
                         "message": r.message})
    except Exception as exc:        # reported, not raised: the other jobs still run
        outcomes.append({"status": "error", "steps": 0, "wall_s": float("nan"),
                         "message": f"{type(exc).__name__}: {exc}"})
print(json.dumps(outcomes))
"""


def scene_data(name, models, short=True):
    """The scene dictionary of ``models/<name>.toml``; with ``short``, a protocol longer
    than 240 s is cut to ``SHORT_END`` (see above)."""
    with open(models / f"{name}.toml", "rb") as fh:
        data = tomllib.load(fh)
    data.setdefault("name", name)
    protocol = data["protocol"]
    if short and protocol.get("end", 0.0) > 10 * SHORT_END:
        protocol["end"] = SHORT_END
        if "oscillation" in protocol:
            protocol["oscillation"]["end"] = SHORT_END
    return data


def launch(tree, jobs):
    """Start the worker in ``tree`` on ``jobs``; returns the running process."""
    # "python -c" puts the working directory first on sys.path, ahead of PYTHONPATH:
    # run in the tree itself, or the caller's checkout would be imported
    env = dict(os.environ, PYTHONPATH=str(tree))
    proc = subprocess.Popen([sys.executable, "-c", WORKER, str(tree)], env=env, cwd=tree,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdin.write(json.dumps(jobs))
    proc.stdin.close()
    return proc


def collect(proc, tree):
    """The worker's outcomes; a worker that dies is one clear error."""
    out, err = proc.stdout.read(), proc.stderr.read()
    if proc.wait() != 0 or not out.strip():
        raise SystemExit(f"refactor_check: the worker in {tree} failed: "
                         f"{(err.strip().splitlines() or ['no output'])[-1]}")
    return json.loads(out.strip().splitlines()[-1])


def read_series(path):
    """(header, columns as float lists) of a series.csv."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(v) if v else math.nan for v in row] for row in reader]
    return header, [list(col) for col in zip(*rows)] if rows else [[] for _ in header]


def compare_series(old_path, new_path):
    """{column: (max |new - old|, scale, relative difference)} of two series.csv files,
    or a string saying why they cannot be compared (columns or row counts differ).

    NaN against NaN is equal; NaN against a number is an infinite difference."""
    old_header, old = read_series(old_path)
    new_header, new = read_series(new_path)
    if old_header != new_header:
        return f"columns differ: old {old_header}, new {new_header}"
    if len(old[0]) != len(new[0]):
        return f"rows differ: old {len(old[0])}, new {len(new[0])}"
    out = {}
    for name, a, b in zip(old_header, old, new):
        diff = max((0.0 if (math.isnan(x) and math.isnan(y)) else
                    math.inf if (math.isnan(x) or math.isnan(y)) else abs(x - y)
                    for x, y in zip(a, b)), default=0.0)
        scale = max((abs(v) for v in a + b if not math.isnan(v)), default=0.0)
        rel = diff / scale if scale else (0.0 if diff == 0 else math.inf)
        out[name] = (diff, scale, rel)
    return out


def equivalence(old, new, models, quick, work):
    """One row per (scene, method, column), and one summary line per (scene, method)."""
    names = QUICK if quick else sorted(p.stem for p in models.glob("*.toml"))
    cases = []
    for name in names:
        data = scene_data(name, models)
        methods = ["ida"] + (["theta"] if data["geometry"]["type"] == "bar" else [])
        cases += [(name, data, m) for m in methods]

    def jobs(label):
        return [{"data": data, "source": str(models / f"{name}.toml"), "base": str(models),
                 "method": method, "out": str(work / label / f"{name}_{method}")}
                for name, data, method in cases]

    # old and new side by side: one process each, both at once
    procs = {label: launch(tree, jobs(label)) for label, tree in (("old", old), ("new", new))}
    outcomes = {label: collect(proc, tree)
                for (label, proc), tree in zip(procs.items(), (old, new))}
    rows, lines = [], []
    for k, (name, _, method) in enumerate(cases):
        o, n = outcomes["old"][k], outcomes["new"][k]
        base = {"scene": name, "method": method, "old_status": o["status"],
                "new_status": n["status"], "old_steps": o["steps"], "new_steps": n["steps"]}
        if o["status"] == "error" or n["status"] == "error":
            cmp = f"old: {o['message']}; new: {n['message']}"
        else:
            cmp = compare_series(work / "old" / f"{name}_{method}" / "series.csv",
                                 work / "new" / f"{name}_{method}" / "series.csv")
        if isinstance(cmp, str):
            rows.append(dict(base, column="", rows=0, max_abs_diff=math.inf, scale=math.nan,
                             max_rel_diff=math.inf, passed=False, note=cmp))
            lines.append((name, method, 0, 0, "-", math.inf, o["steps"], n["steps"], False,
                          cmp))
            continue
        n_rows = len(read_series(work / "new" / f"{name}_{method}" / "series.csv")[1][0])
        same = o["status"] == n["status"]
        for column, (diff, scale, rel) in cmp.items():
            rows.append(dict(base, column=column, rows=n_rows, max_abs_diff=diff, scale=scale,
                             max_rel_diff=rel, passed=same and rel <= TOLERANCE, note=""))
        worst = max(cmp, key=lambda c: cmp[c][2])
        ok = same and cmp[worst][2] <= TOLERANCE
        lines.append((name, method, n_rows, len(cmp), worst, cmp[worst][2], o["steps"],
                      n["steps"], ok, "" if same else f"status {o['status']} -> {n['status']}"))
    print(f"{'scene':36s} {'method':6s} {'rows':>5s} {'cols':>4s} {'worst column':14s} "
          f"{'max rel diff':>12s} {'steps old/new':>15s}  ok")
    for name, method, n_rows, n_cols, worst, rel, so, sn, ok, note in lines:
        print(f"{name:36s} {method:6s} {n_rows:5d} {n_cols:4d} {worst:14s} {rel:12.3g} "
              f"{f'{so}/{sn}':>15s}  {'yes' if ok else 'NO'} {note}", flush=True)
    return rows, all(line[8] for line in lines)


def timing(old, new, models, quick, repeats):
    """Medians of simulate's wall time, old and new alternately in fresh processes."""
    walls = {(name, label): [] for name in TIMED for label in ("old", "new")}
    steps = {}
    for rep in range(repeats):
        order = (("old", old), ("new", new)) if rep % 2 == 0 else (("new", new), ("old", old))
        for name in TIMED:
            data = scene_data(name, models, short=quick)    # whole, as core_timing
            job = {"data": data, "source": str(models / f"{name}.toml"), "base": str(models),
                   "method": "ida", "rtol": 1e-6, "atol": 1e-9,
                   "warmup": {"protocol.end": 5.0, "protocol.oscillation.end": 5.0}}
            for label, tree in order:
                (outcome,) = collect(launch(tree, [job]), tree)
                if outcome["status"] != "ok":
                    raise SystemExit(f"refactor_check: timing {name} in {tree}: "
                                     f"{outcome['message']}")
                walls[name, label].append(outcome["wall_s"])
                steps[name, label] = outcome["steps"]
    rows = []
    for name in TIMED:
        o, n = walls[name, "old"], walls[name, "new"]
        row = {"scene": name, "repeats": repeats, "old_median_s": statistics.median(o),
               "new_median_s": statistics.median(n),
               "ratio_new_old": statistics.median(n) / statistics.median(o),
               "old_steps": steps[name, "old"], "new_steps": steps[name, "new"],
               "old_walls_s": " ".join(f"{w:.4f}" for w in o),
               "new_walls_s": " ".join(f"{w:.4f}" for w in n)}
        rows.append(row)
        print(f"timing {name:26s} old {row['old_median_s']:.4f} s  new "
              f"{row['new_median_s']:.4f} s  new/old {row['ratio_new_old']:.3f}  "
              f"(medians of {repeats}; steps {row['old_steps']}/{row['new_steps']})",
              flush=True)
    return rows


def write(path, rows):
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", default=str(BASELINE), help="the tree before (default: "
                                                             "/work/baseline)")
    parser.add_argument("--new", default=str(ROOT), help="the tree after (default: the "
                                                         "tree of this script)")
    parser.add_argument("--out", default=None, help="directory for the tables "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true", help="2 scenes, 1 repeat")
    parser.add_argument("--repeats", type=int, default=None, help="timing repeats "
                                                                  "(default 5, quick 1)")
    args = parser.parse_args(argv)
    old, new = Path(args.old).resolve(), Path(args.new).resolve()
    for tree in (old, new):
        if not (tree / "daetissue" / "__init__.py").is_file():
            parser.error(f"--old/--new {tree}: not a tree with a daetissue package")
    models = new / "models"
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    print(f"old {old}\nnew {new}")
    with tempfile.TemporaryDirectory() as work:
        rows, ok = equivalence(old, new, models, args.quick, Path(work))
    write(figures / f"refactor_check{suffix}.csv", rows)
    repeats = args.repeats or (1 if args.quick else 5)
    write(figures / f"refactor_timing{suffix}.csv", timing(old, new, models, args.quick,
                                                            repeats))
    print("equivalent to 1e-12" if ok else "NOT equivalent: see the table")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
