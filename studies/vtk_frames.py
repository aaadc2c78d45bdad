"""Time and size of one VTK frame at 10,000 cells: plain-text arrays against
zlib-compressed binary ones (issue 17), with the zlib level.

A relaxed random monolayer of ``--cells`` centres (filtered Delaunay bars) is either
simulated (``--simulate``: the porous tissue of ``models/fluidisation_grid.toml`` on
those centres, a 5% stretch over 1 s, ``--frames`` outputs) or written as a hand-made
run directory (positions, tension, length and the porous law's states L, P with random
perturbations: a worst case for compression); ``export_vtk`` then writes it in each
format.  Reported: the median wall
time per frame over three passes after a warm-up, the formats interleaved (the nodal
stress of each frame included, as ``daetissue export-vtk`` does, and without it: the
writer alone), the bytes per frame, and both as ratios to the plain text.

    python studies/vtk_frames.py [--cells 10000] [--frames 5] [--simulate] [--out DIR]
                                 [--quick]
"""

import argparse
import csv
from pathlib import Path
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from daetissue.apps import vtk  # noqa: E402
from daetissue.scene.points import points_geometry  # noqa: E402
from daetissue.scene.synthetic import make_tissue  # noqa: E402


def fake_run(path, cells, frames, seed=0):
    """A run directory with the arrays of a porous monolayer's fields.npz."""
    rng = np.random.default_rng(seed)
    g = points_geometry(make_tissue(cells, "rect", "random", seed=seed))
    X, bars = g.X, g.bars
    t = np.linspace(0.0, 1.0, frames)
    x = (X[None] * (1 + 0.01 * t[:, None, None])
         + 1e-3 * rng.standard_normal((frames, *X.shape)))
    length = np.linalg.norm(x[:, bars[:, 1]] - x[:, bars[:, 0]], axis=2)
    L0 = np.linalg.norm(X[bars[:, 1]] - X[bars[:, 0]], axis=1)
    L = L0 * (1 + 0.01 * rng.random((frames, len(bars))))
    P = 1 + 0.1 * rng.random((frames, len(bars)))
    tension = (length - L) / L
    path.mkdir(parents=True, exist_ok=True)
    np.savez(path / "fields.npz", t=t, x=x, X=X, bars=bars, L=L, P=P, length=length,
             tension=tension)
    return len(X), len(bars)


def simulated_run(path, cells, frames, seed=1):
    """A simulated run directory of the porous monolayer (see the module's text)."""
    import daetissue
    from daetissue.scene.points import write_points

    write_points(path.parent / "cells.csv", make_tissue(cells, "rect", "random", seed))
    raw = dict(daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml").raw)
    raw.update(geometry={"type": "points", "file": "cells.csv"},
               protocol={"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 1.0},
               output={"every": 1.0 / (frames - 1)})
    scene = daetissue.scene_from_dict(raw, "tissue.toml", path.parent)
    result = daetissue.simulate(scene, out=path)
    assert result.success, result.message
    return scene.geometry.n_nodes, scene.geometry.n_bars


def measure(run, tmp, configs, frames, passes=4):
    """Median seconds per frame of export_vtk for each (format, zlib level, stress)
    configuration over ``passes - 1`` passes after a warm-up, the configurations
    interleaved within each pass (so that a change of the machine's load hits all of
    them alike), and the mean bytes per .vtu."""
    walls = {c: [] for c in configs}
    default = vtk.LEVEL
    try:
        for _ in range(passes):
            for fmt, level, stress in configs:
                vtk.LEVEL = default if level is None else level
                out = tmp / f"{fmt}{level}{stress}"
                start = time.perf_counter()
                vtk.export_vtk(run, out, stress=stress, fmt=fmt)
                walls[(fmt, level, stress)].append((time.perf_counter() - start) / frames)
    finally:
        vtk.LEVEL = default
    sizes = {c: float(np.mean([p.stat().st_size for p in (tmp / f"{c[0]}{c[1]}{c[2]}")
                               .glob("*.vtu")])) for c in configs}
    return {c: float(np.median(w[1:])) for c, w in walls.items()}, sizes


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", type=int, default=10000)
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--out", default=None, help="directory of vtk_frames.csv "
                                                    "(default: docs/figures)")
    parser.add_argument("--simulate", action="store_true",
                        help="a simulated run instead of hand-made fields")
    parser.add_argument("--quick", action="store_true", help="300 cells, 2 frames")
    args = parser.parse_args(argv)
    cells, frames = (300, 2) if args.quick else (args.cells, args.frames)
    out = Path(args.out) if args.out else ROOT / "docs" / "figures"
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        n_nodes, n_bars = (simulated_run if args.simulate else fake_run)(run, cells,
                                                                          frames)
        configs = [(fmt, level, stress) for fmt, level in
                   (("ascii", None), ("binary", 1), ("binary", 6))
                   for stress in (True, False)]
        walls, sizes = measure(run, Path(tmp), configs, frames)
        for fmt, level, stress in configs:
            base = walls[("ascii", None, stress)]
            wall, size = walls[(fmt, level, stress)], sizes[(fmt, level, stress)]
            rows.append({"cells": n_nodes, "bars": n_bars,
                         "fields": "simulated" if args.simulate else "random",
                         "format": fmt, "zlib_level": "" if level is None else level,
                         "stress": stress, "s_per_frame": f"{wall:.4g}",
                         "MB_per_frame": f"{size / 1e6:.4g}",
                         "time_vs_ascii": f"{wall / base:.3g}",
                         "size_vs_ascii": f"{size / sizes[('ascii', None, stress)]:.3g}"})
            print(", ".join(f"{k} {v}" for k, v in rows[-1].items()), flush=True)
    name = "vtk_frames" + ("_simulated" if args.simulate else "") + (
        "_quick" if args.quick else "") + ".csv"
    with open(out / name, "w", newline="") as fh:
        writer = csv.DictWriter(fh, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return rows


if __name__ == "__main__":
    main()
