"""Shared helpers of the figure-reproduction studies (issue 7, point 4).

Every study is a script ``studies/fig_*.py`` with ``main(quick=False, out=None)``: the
full study writes ``docs/figures/<name>.png``, ``<name>.csv`` (the curves) and
``<name>_summary.csv`` (the numbers quoted in docs/reproduction.md); ``quick=True`` runs
a shortened protocol with coarse outputs and, unless ``out`` is given, writes under
``runs/studies-quick`` (never over the committed figures).
"""

import argparse
import csv
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402


def out_dir(quick, out):
    """Where a study writes: ``out`` if given, else docs/figures (full) or
    runs/studies-quick (quick)."""
    path = Path(out) if out is not None else (
        ROOT / "runs" / "studies-quick" if quick else ROOT / "docs" / "figures")
    path.mkdir(parents=True, exist_ok=True)
    return path


def scene(name, changes=None):
    """A scene of models/, with dotted-key changes (Scene.updated)."""
    s = daetissue.load_scene(ROOT / "models" / f"{name}.toml")
    return s.updated(changes) if changes else s


def run(s, **options):
    """simulate() that refuses to go on with a failed run (a study must not plot one)."""
    r = daetissue.simulate(s, **options)
    if not r.success:
        raise RuntimeError(f"{s.name}: {r.message}")
    return r


def fmt(v):
    return f"{v:.10g}" if isinstance(v, (float, np.floating)) else v


def write_rows(path, rows):
    """A CSV of dict rows (the union of their keys as the header, in first-seen order)."""
    keys = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        for row in rows:
            w.writerow({k: fmt(v) for k, v in row.items()})
    return path


def write_columns(path, columns):
    """A CSV of equal-length columns (name -> array)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    return path


def write_summary(path, summary):
    """``<name>_summary.csv``: one row per quoted number (quantity, value)."""
    return write_rows(path, [{"quantity": k, "value": v} for k, v in summary.items()])


def value_at(t, y, when):
    """y interpolated at time ``when``."""
    return float(np.interp(when, t, y))


def decay_rate(t, y, y_inf):
    """Local relaxation rate -d ln(y - y_inf)/dt (1/s) by central differences: a
    constant for one exponential, two plateaus for two well-separated ones."""
    return -np.gradient(np.log(np.abs(y - y_inf)), t)


def cli(main, doc):
    """The command line of a study: --quick, --out DIR; prints the summary."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="a shortened protocol with coarse outputs (a few seconds)")
    parser.add_argument("--out", default=None, help="output directory")
    args = parser.parse_args()
    start = time.perf_counter()
    summary = main(quick=args.quick, out=args.out)
    for k, v in summary.items():
        print(f"{k} = {fmt(v)}")
    print(f"wall time {time.perf_counter() - start:.1f} s")
