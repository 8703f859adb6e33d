"""Optional Gaussian smoothing of anomaly maps in the evaluator (off by default).

M2AD's official evaluation smooths each map with ``scipy.ndimage.gaussian_filter(map, sigma=4)``
(truncate 4.0, mode "reflect"); in PiCo-Lab the models' scorers already do that, so the evaluator
smooths only when configured (``sigma > 0``), e.g. for a model whose scorer does not.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def gaussian_smooth(maps: np.ndarray, sigma: float, truncate: float = 4.0) -> np.ndarray:
    """Smooth each (H, W) map of an (N, H, W) stack independently; ``sigma <= 0`` returns the input."""
    if sigma <= 0:
        return maps
    maps = np.asarray(maps, dtype=np.float32)
    return ndimage.gaussian_filter(maps, sigma=(0.0, sigma, sigma), mode="reflect", truncate=truncate)
