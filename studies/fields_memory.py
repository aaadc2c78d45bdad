"""Peak memory of a run that writes its fields, kept in memory against streamed (issue 17).

The 2000-cell synthetic monolayer of studies/checkpoint_cost.py through the Fig. 4.7
stretch and 100 s of the oscillation, outputs every 0.1 s, each setting in a fresh
process (peak resident memory, VmHWM, of that process), written to disk: once as
``simulate(scene, out=...)`` does by default (fields kept in memory, then written), once
as ``daetissue run`` does (``keep_fields=False``: streamed to disk as the run goes).

    python studies/fields_memory.py [--quick] [--out DIR]   -> DIR/fields_memory.csv
"""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile

from _figures import write_rows  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys, time
sys.path.insert(0, {root!r})
sys.path.insert(0, {studies!r})
import daetissue
from checkpoint_cost import scene_of
from pathlib import Path
folder = Path({folder!r})
scene = scene_of({cells}, {end}, folder).updated({{"output.every": 0.1}})
start = time.perf_counter()
result = daetissue.simulate(scene, out=folder / "run", keep_fields={keep})
wall = time.perf_counter() - start
peak = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
size = (folder / "run" / "fields.npz").stat().st_size
print(json.dumps({{"wall_s": wall, "peak_MB": int(peak) / 1024, "outputs": len(result.t),
                  "fields_npz_MB": size / 2**20, "status": result.status}}))
"""


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="300 cells, 20 s")
    parser.add_argument("--out", default=None, help="directory for the table "
                                                    "(default: docs/figures)")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    cells, end = (300, 20.0) if args.quick else (2000, 104.0)
    rows = []
    for keep in (True, False):
        with tempfile.TemporaryDirectory() as tmp:
            code = CHILD.format(root=str(ROOT), studies=str(ROOT / "studies"), folder=tmp,
                                cells=cells, end=end, keep=keep)
            done = subprocess.run([sys.executable, "-c", code], capture_output=True,
                                  text=True, check=True)
            row = {"cells": cells, "protocol_s": end,
                   "fields": "kept in memory" if keep else "streamed",
                   **json.loads(done.stdout.strip().splitlines()[-1])}
            rows.append(row)
            print(row, flush=True)
    name = "fields_memory_quick.csv" if args.quick else "fields_memory.csv"
    write_rows(figures / name, rows)
    return rows


if __name__ == "__main__":
    main()
