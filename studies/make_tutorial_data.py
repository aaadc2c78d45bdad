"""The data of docs/tutorial.md: a segmented monolayer and a measured-looking stretch.

    python studies/make_tutorial_data.py [--out docs/tutorial] [--cells 48] [--seed 3]

writes, in ``--out``:

* ``monolayer_labels.tif``: an integer label image (uint16, 0 = background) of a
  monolayer of ``--cells`` cells, as a segmentation would give it: every pixel within
  0.6 spacings of a cell centre (a hexagonal packing with jitter, spacing 10 um) gets the
  label of its nearest centre (a Voronoi tessellation cut round the tissue), labels in
  random order, plus three specks of debris of 3 pixels each; pixel size 0.65 um.
* ``stretch_trace.csv``: ``time_s,stretch_pct`` sampled at 5 Hz for 10 s: a 10%
  transient stretch (up over 2 s, down over 2 s, as the thesis's Fig. 4.7), with the
  noise of an extensometer (standard deviation 0.02%, none on the first sample).
* ``force_measured.csv``: ``time_s,force_nN,sd_nN``: the "measured" reaction force
  during the stretch, 40 samples, made by running the tutorial's scene
  (``monolayer_stretch.toml``, quick form) with its own parameters and adding Gaussian
  noise of 2% of the peak force; the standard deviation column says so.

Everything is drawn from ``numpy.random.default_rng(seed)``: the same arguments give the
same files.  The images and traces need only NumPy and tifffile.
"""

import argparse
from pathlib import Path
import sys

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from daetissue.scene.synthetic import make_tissue  # noqa: E402

PIXEL = 0.65            # um per pixel
SPACING = 10.0          # um between neighbouring cell centres


def label_image(cells=48, seed=3, spacing=SPACING, pixel=PIXEL):
    """The synthetic segmentation (module doc) and the rng that made it."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    P = make_tissue(cells, "rect", "hex", seed=seed, jitter=0.15, spacing=spacing,
                    aspect=1.0) / pixel
    P -= P.min(axis=0) - 1.0 * spacing / pixel            # a margin of background
    shape = np.ceil(P.max(axis=0)[::-1] + spacing / pixel).astype(int)   # rows, cols
    rows, cols = np.indices(shape)
    pix = np.column_stack([cols.ravel(), rows.ravel()]).astype(float)
    dist, nearest = cKDTree(P).query(pix)
    order = rng.permutation(cells) + 1                    # segmentations number freely
    image = np.where(dist <= 0.6 * spacing / pixel, order[nearest], 0)
    image = image.reshape(shape).astype(np.uint16)
    empty = np.argwhere(image == 0)
    for k in range(3):                                    # debris: 3-pixel specks
        r, c = empty[rng.integers(len(empty))]
        image[r, max(c - 1, 0):c + 2] = cells + 1 + k
    return image, rng


def stretch_trace(rng, rate_hz=5.0, duration=10.0, noise_pct=0.02):
    """Times (s) and the stretch (%) of the transient stretch with noise."""
    t = np.round(np.arange(0.0, duration + 1e-9, 1.0 / rate_hz), 10)
    pct = np.interp(t, [0.0, 2.0, 4.0, duration], [0.0, 10.0, 0.0, 0.0])
    noise = noise_pct * rng.standard_normal(t.size)
    noise[0] = 0.0
    return t, pct + noise


def measured_force(scene_path, rng, samples=40, relative_sd=0.02):
    """The "measured" force of the tutorial scene (quick form): times (s), force (nN),
    standard deviation (nN)."""
    import daetissue

    scene = daetissue.load_scene(scene_path)
    t = np.linspace(0.25, 10.0, samples)
    run = daetissue.simulate(scene.updated({"protocol.end": 10.0,
                                            "protocol.oscillation": None,
                                            "output.every": None,
                                            "output.times": [float(v) for v in t]}))
    if not run.success:
        raise SystemExit(f"the tutorial scene failed: {run.message}")
    force = np.interp(t, run.t, run.force)
    sd = np.full(t.size, relative_sd * np.abs(force).max())
    return t, force + sd * rng.standard_normal(t.size), sd


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent.parent
                                             / "docs" / "tutorial"))
    parser.add_argument("--cells", type=int, default=48)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args(argv)
    import tifffile

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    image, rng = label_image(args.cells, args.seed)
    tifffile.imwrite(out / "monolayer_labels.tif", image, compression="zlib")
    t, pct = stretch_trace(rng)
    np.savetxt(out / "stretch_trace.csv", np.column_stack([t, pct]), delimiter=",",
               header="time_s,stretch_pct", comments="", fmt=["%.2f", "%.4f"])
    scene = out / "monolayer_stretch.toml"
    if scene.exists():
        tf, force, sd = measured_force(scene, rng)
        np.savetxt(out / "force_measured.csv", np.column_stack([tf, force, sd]),
                   delimiter=",", header="time_s,force_nN,sd_nN", comments="",
                   fmt="%.6g")
    print(f"{out}: monolayer_labels.tif ({image.shape[1]} x {image.shape[0]} pixels, "
          f"{args.cells} cells + 3 specks), stretch_trace.csv ({t.size} samples)"
          + (", force_measured.csv" if scene.exists() else
             f" (no {scene.name}: no force_measured.csv)"))


if __name__ == "__main__":
    main()
