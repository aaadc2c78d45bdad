"""``daetissue segment-to-scene``: a label image -> a cell-centre CSV and a scene to edit.

    daetissue segment-to-scene IMAGE --pixel-size S --out SCENE.toml
                               [--min-area A] [--filter F] [--length-unit U] [--band B]

Reads the segmentation as ``type = "labels"`` does (scene/labels.py: nodes at the
labels' centroids, filtered Delaunay bars, stray cells dropped with one warning line),
writes their centres to ``<SCENE stem>_cells.csv`` (columns ``label,x,y[,z]`` in length
units) and a scene that reads it through a column mapping.  The boundary sets are
guessed from the tissue's extent: the stretch runs along its longer side, the cells
within ``band`` (default 10%) of that extent from one end are fixed, those at the other
end driven.  The law and the protocol are placeholders (the thesis's tissue fit values
of 4.5.3 and a 5% ramp-and-hold) for the user to edit; the scene is validated before
anything is written.
"""

from pathlib import Path

import numpy as np

from ..errors import DaetissueError, SceneError

LAW = """[law]                       # placeholder: the thesis's tissue fit values (4.5.3)
type = "porous"
k = 0.97
gamma0 = 1.17
c1 = 2.13
c2_plus = 0.012
c2_minus = 0.0012
c3 = 4.00
P0 = 1.0
"""
PROTOCOL = """[protocol]                  # placeholder: 5% stretch over 2 s, held to 60 s
strain = [[0.0, 0.0], [2.0, 0.05]]
end = 60.0
"""


def guess_boundary(X: np.ndarray, band: float = 0.1) -> tuple[str, dict, dict]:
    """Boundary sets from a tissue's extent (see the module doc).

    Parameters
    ----------
    X : (n, dim) array
        Node positions, in length units.
    band : float
        Depth of the fixed and driven bands, as a fraction of the extent along the
        stretch direction.

    Returns
    -------
    direction : str
        ``"x"``, ``"y"`` (or ``"z"``): the axis of the largest extent.
    fixed, driven : dict
        Predicate tables, e.g. ``{"x_below": 12.5}`` and ``{"x_above": 80.1}``.
    """
    extent = np.ptp(X, axis=0)
    axis = int(np.argmax(extent))
    name = "xyz"[axis]
    low = X[:, axis].min() + band * extent[axis]
    high = X[:, axis].max() - band * extent[axis]
    return name, {f"{name}_below": float(low)}, {f"{name}_above": float(high)}


def segment_to_scene(image_path: str | Path, pixel_size: float, out: str | Path,
                     min_area: float = 0.0, filter: float | None = None,
                     length_unit: str = "um", band: float = 0.1) -> tuple:
    """Write the cell-centre CSV and the scene of a segmentation (module doc).

    Parameters
    ----------
    image_path : path
        The label image.
    pixel_size : float
        Length units per pixel.
    out : path
        The scene file to write (``.toml``); the centres go beside it.
    min_area, filter : float
        As the ``labels`` geometry's keys.
    length_unit : str
        ``[units] length`` of the scene.
    band : float
        Depth of the boundary bands, fraction of the extent (:func:`guess_boundary`).

    Returns
    -------
    (Path, Path, Scene)
        The scene file, the CSV, and the scene loaded from the file (so it is valid;
        if it is not, both files are removed and the SceneError raised).
    """
    from ..scene import load_scene

    image_path, out = Path(image_path), Path(out)
    if out.suffix != ".toml":
        raise DaetissueError(f"segment-to-scene: --out {out}: must name a .toml file")
    if out.is_dir():
        raise DaetissueError(f"segment-to-scene: --out {out}: is a directory")
    if not 0 < band < 0.5:
        raise DaetissueError(f"segment-to-scene: --band {band:g}: must lie in (0, 0.5)")
    from ..scene.labels import labels_geometry, read_label_image
    image = read_label_image(image_path, str(image_path), "image")
    g = labels_geometry(image, pixel_size, "delaunay", filter, min_area, "drop",
                        str(image_path), "image")
    direction, fixed, driven = guess_boundary(g.X, band)
    cells = out.with_name(f"{out.stem}_cells.csv")
    cols = "xyz"[:g.dim]
    out.parent.mkdir(parents=True, exist_ok=True)
    table = np.column_stack([g.labels, g.X])
    np.savetxt(cells, table, delimiter=",", header=",".join(("label",) + tuple(cols)),
               comments="", fmt=["%d"] + ["%.9g"] * g.dim)
    mapping = ", ".join(f'{c} = "{c}"' for c in cols) + ', label = "label"'
    fmt = lambda d: "{ " + ", ".join(f"{k} = {v:.6g}" for k, v in d.items()) + " }"
    text = (f"# Made by `daetissue segment-to-scene {image_path.name} --pixel-size "
            f"{pixel_size:g}`: {g.n_nodes} cells of {int((np.unique(image) > 0).sum())} "
            f"labels, {g.n_bars} bars.\n# Edit the law, the boundary bands and the "
            f"protocol; see docs/scenes.md.\n"
            f'name = "{out.stem}"\n\n[geometry]\ntype = "points"\nfile = "{cells.name}"\n'
            f"columns = {{ {mapping} }}\n"
            + (f"filter = {filter:g}\n" if filter is not None else "")
            + f"\n{LAW}\n[boundary]                  # guessed from the tissue's extent\n"
            f"fixed = {fmt(fixed)}\ndriven = {fmt(driven)}\n"
            f'direction = "{direction}"\n\n{PROTOCOL}\n[output]\nevery = 0.5\n\n'
            f'[units]\nlength = "{length_unit}"\ntime = "s"\n')
    out.write_text(text)
    try:
        scene = load_scene(out)
    except SceneError:
        out.unlink()
        cells.unlink()
        raise
    return out, cells, scene


def handle(args):
    """``daetissue segment-to-scene`` (its parser: :func:`daetissue.apps.cli.
    add_segment_to_scene`, which imports this module only when the command runs)."""
    if args.filter is not None and not 0 <= args.filter <= 1:
        raise DaetissueError(f"segment-to-scene: --filter {args.filter:g}: must lie in "
                             f"[0, 1]")
    out, cells, scene = segment_to_scene(args.image, args.pixel_size, args.out,
                                         args.min_area, args.filter, args.length_unit,
                                         args.band)
    g, b = scene.geometry, scene.boundary
    print(f"{out}: {g.n_nodes} cells, {g.n_bars} bars; {b.fixed.size} fixed and "
          f"{b.driven.size} driven along {'xyz'[b.axis]}; centres in {cells}")
    return 0
