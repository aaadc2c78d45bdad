"""The rule started from the previous triangulation against qhull's, side by side.

Runs the first 3 s of the 2000-cell stretch of studies/remodelling.py (30% in 3 s, where
most changes happen), keeps the first CALLS calls of the rule the driver makes (the
positions and the topology before), then times ``triangulate`` on them in this process,
alternately with the flips started from the previous triangulation where it is still
one (``topology._reusable``, the default) and from qhull's, REPEATS times each, and
checks that both give the same bars.  CPU time (``time.process_time``) per call.

    python studies/remodelling_reuse.py [--cells 2000] [--calls 150] [--repeats 3]
"""

import argparse
import json
from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def captured_calls(cells, calls):
    """(x, previous, hold, hold_filter) of the driver's first ``calls`` calls."""
    import daetissue
    from daetissue.solvers import driver
    import remodelling

    kept = []
    original = driver.Remodeller._triangulate

    def record(self, x, hold=None, hold_filter=None):
        if len(kept) < calls:
            kept.append((x.copy(), self.topology, hold, hold_filter))
        return original(self, x, hold, hold_filter)

    driver.Remodeller._triangulate = record
    try:
        scene = remodelling.scene_of(cells, {"strain": [[0.0, 0.0], [3.0, 0.3]],
                                             "end": 3.0})
        result = daetissue.simulate(scene, "ida")
    finally:
        driver.Remodeller._triangulate = original
    return kept, result


def main(argv=None):
    from daetissue.dae import topology

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=2000)
    parser.add_argument("--calls", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    calls, result = captured_calls(args.cells, args.calls)
    reusable = topology._reusable
    starts = {"previous": reusable, "qhull": lambda x, previous: topology._delaunay(x)}
    times = {name: [] for name in starts}
    bars = {}
    for k in range(args.repeats):
        for name in (("previous", "qhull") if k % 2 == 0 else ("qhull", "previous")):
            topology._reusable = starts[name]
            begin = time.process_time()
            bars[name] = [topology.triangulate(x, 0.2, True, previous=p, hold=h,
                                               hold_filter=f).bars
                          for x, p, h, f in calls]
            times[name].append((time.process_time() - begin) / len(calls) * 1e3)
    topology._reusable = reusable
    row = {"cells": args.cells, "calls": len(calls), "run_status": result.status,
           "reusable": sum(reusable(x, p) is p.mesh for x, p, _, _ in calls),
           "same_bars": all(np.array_equal(a, b) for a, b in
                            zip(bars["previous"], bars["qhull"])),
           "ms_per_call": {k: [round(v, 2) for v in vs] for k, vs in times.items()},
           "median_ms_per_call": {k: round(float(np.median(v)), 2)
                                  for k, v in times.items()}}
    print(json.dumps(row))


if __name__ == "__main__":
    main()
