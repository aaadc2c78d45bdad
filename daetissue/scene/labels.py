"""Tissues from segmentations: integer label images (CellPose, StarDist, scikit-image).

A label image holds, at every pixel (voxel), the label of the cell it belongs to, 0 for
the background.  The nodes are the labels in ascending order, each at its region's
centroid; a pixel at (row, column) lies at (x, y) = (column, row) x ``pixel_size`` (a
voxel at (plane, row, column) at (x, y, z) = (column, row, plane) x ``pixel_size``), so
y grows downwards in the picture as it does in the image.  The bars are either the
filtered Delaunay triangulation of the centroids (:mod:`daetissue.scene.points`) or
the pairs of labels that touch (share a pixel face).
"""

from pathlib import Path

import numpy as np

from ..errors import SceneError
from .geometry import Geometry
from .points import listed, points_geometry, warn_dropped

CONNECTIVITY = ("delaunay", "contacts")
SUFFIXES = (".tif", ".tiff", ".npy")


def read_label_image(path: str | Path, source: str = "<labels>",
                     key: str = "geometry.file") -> np.ndarray:
    """The integer label image in ``path`` (TIFF via tifffile, or ``.npy``), 2D or 3D.

    Parameters
    ----------
    path : path
        The image file.
    source, key : str
        File and key named by the refusals.

    Returns
    -------
    (rows, columns) or (planes, rows, columns) int array
        Singleton axes squeezed.

    Refuses (one SceneError line) a missing or unreadable file, another format, a
    non-integer or negative image, and an image of other than 2 or 3 dimensions.
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise SceneError(source, key, f"{path.name}: a label image must be a TIFF "
                                      f"(.tif, .tiff) or a NumPy array (.npy)")
    try:
        if path.suffix.lower() == ".npy":
            image = np.load(path, allow_pickle=False)
        else:
            import tifffile

            image = tifffile.imread(path)
    except FileNotFoundError:
        raise SceneError(source, key, f"no such file {str(path)!r}") from None
    except Exception as exc:                       # tifffile raises many kinds
        raise SceneError(source, key, f"cannot read {path.name} as a label image "
                                      f"({type(exc).__name__}: {exc})") from None
    image = np.squeeze(np.asarray(image))
    if not np.issubdtype(image.dtype, np.integer):
        raise SceneError(source, key, f"{path.name}: holds {image.dtype} values; a label "
                                      f"image holds integers (0 = background)")
    if image.ndim not in (2, 3):
        raise SceneError(source, key, f"{path.name}: has {image.ndim} dimensions; a label "
                                      f"image is 2D (rows, columns) or 3D (planes, rows, "
                                      f"columns)")
    if image.size and image.min() < 0:
        raise SceneError(source, key, f"{path.name}: holds negative labels")
    return image


def centroids(image: np.ndarray, pixel_size: float = 1.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels, centroids and sizes of the regions of a label image.

    Parameters
    ----------
    image : (rows, columns) or (planes, rows, columns) int array
        0 is the background.
    pixel_size : float
        Length units per pixel.

    Returns
    -------
    labels : (n,) int array
        The labels present, ascending.
    P : (n, 2 or 3) array
        Each region's centroid (the mean of its pixels' positions), (x, y[, z]) =
        (column, row[, plane]) x ``pixel_size``.
    areas : (n,) int array
        Pixels (voxels) per region.
    """
    flat = image.ravel()
    inside = flat > 0
    labels, inverse, areas = np.unique(flat[inside], return_inverse=True,
                                       return_counts=True)
    index = np.indices(image.shape).reshape(image.ndim, -1)[:, inside]
    sums = np.stack([np.bincount(inverse, weights=c, minlength=labels.size)
                     for c in index[::-1]], axis=1)     # (column, row[, plane])
    return labels, pixel_size * sums / areas[:, None], areas


def contact_pairs(image: np.ndarray) -> np.ndarray:
    """The pairs of labels whose regions share a pixel face (4-connectivity in 2D, 6 in
    3D; the background touches nothing).

    Parameters
    ----------
    image : int array
        A label image, 0 = background.

    Returns
    -------
    (m, 2) int array
        Label pairs (a, b) with a < b, sorted lexicographically.
    """
    pairs = []
    for axis in range(image.ndim):
        n = image.shape[axis]
        a = np.take(image, np.arange(n - 1), axis=axis).ravel()
        b = np.take(image, np.arange(1, n), axis=axis).ravel()
        touch = (a != b) & (a > 0) & (b > 0)
        pairs.append(np.column_stack([a[touch], b[touch]]))
    pairs = np.sort(np.vstack(pairs), axis=1)
    return np.unique(pairs, axis=0) if len(pairs) else np.zeros((0, 2), image.dtype)


def labels_geometry(image: np.ndarray, pixel_size: float = 1.0,
                    connectivity: str = "delaunay", filter: float | None = None,
                    min_area: float = 0, isolated: str = "drop", source: str = "<labels>",
                    key: str = "geometry.file") -> Geometry:
    """A Geometry from a label image: one node per label, bars by ``connectivity``.

    Parameters
    ----------
    image : int array
        The label image (2D or 3D, 0 = background).
    pixel_size : float
        Length units per pixel.
    connectivity : {"delaunay", "contacts"}
        Filtered Delaunay triangulation of the centroids (``filter`` is its r/R
        tolerance), or one bar per pair of touching labels.
    min_area : float
        Labels of fewer pixels are dropped, with one warning line (debris, split
        nuclei), whatever ``isolated`` says.
    isolated : {"drop", "error"}
        A label left without a bar is dropped with one warning line, or refused.
    source, key : str
        File and key named by refusals and warnings.

    Returns
    -------
    Geometry
        With ``labels`` the label of each node, ascending.
    """
    labels, P, areas = centroids(image, pixel_size)
    small = areas < min_area
    total, parts = labels.size, []
    if small.any():
        parts.append((int(small.sum()), f"labels {listed(labels[small])} smaller than "
                                        f"min_area = {min_area:g} pixels"))
        labels, P = labels[~small], P[~small]
    dim = image.ndim
    if labels.size < dim + 1:
        raise SceneError(source, key, f"holds {labels.size} labelled cell"
                                      f"{'' if labels.size == 1 else 's'}"
                                      f"{' of at least min_area pixels' if small.any() else ''}"
                                      f": a {dim}D tissue needs at least {dim + 1}")
    if connectivity == "delaunay":
        return points_geometry(P, filter, source, key, None, "geometry.filter", isolated,
                               labels, (total, parts))
    pairs = contact_pairs(image)
    known = np.isin(pairs, labels).all(axis=1)       # dropped labels touch nothing
    bars = np.searchsorted(labels, pairs[known])
    if len(bars) == 0:
        raise SceneError(source, key, "no two labels touch: connectivity = 'contacts' "
                                      "gives no bar")
    lonely = np.setdiff1d(np.arange(labels.size), bars.ravel())
    if lonely.size:
        if isolated == "error":
            raise SceneError(source, key, f"label {labels[lonely[0]]} touches no other "
                                          f"label" + (f" ({lonely.size} such labels)"
                                                      if lonely.size > 1 else ""))
        parts.append((lonely.size, f"labels {listed(labels[lonely])} touching no other "
                                   f"label"))
        keep = np.ones(labels.size, bool)
        keep[lonely] = False
        bars = (np.cumsum(keep) - 1)[bars]
        labels, P = labels[keep], P[keep]
    warn_dropped(source, key, total, parts)
    return Geometry(P, bars.astype(np.int64), labels=labels)
