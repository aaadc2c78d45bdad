"""Make tests/data/ihc_nuclei.tif: a real segmentation for the tests (run once).

The nuclei of scikit-image's bundled immunohistochemistry image (512 x 512 pixels):
the haematoxylin channel by colour deconvolution (Ruifrok & Johnston), Otsu's
threshold, objects of 20 pixels or fewer removed, connected components labelled.
Needs scikit-image and tifffile; scikit-image is NOT a dependency of daetissue (only
this script uses it, and the file it writes is shipped):

    pip install scikit-image
    python tests/data/make_ihc_nuclei.py
"""

from pathlib import Path

import numpy as np
import tifffile
from skimage import color, data, filters, measure, morphology

haematoxylin = color.rgb2hed(data.immunohistochemistry())[..., 0]
mask = haematoxylin > filters.threshold_otsu(haematoxylin)
mask = morphology.remove_small_objects(mask, max_size=20)
labels = measure.label(mask).astype(np.uint16)
out = Path(__file__).with_name("ihc_nuclei.tif")
tifffile.imwrite(out, labels, compression="zlib")
print(f"{out}: {labels.max()} labels, {labels.shape[1]} x {labels.shape[0]} pixels")
