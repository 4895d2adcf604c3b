"""Visual features per image region (thesis sec. 4.4.3), computed with OpenCV.

Filters: Gabor filters at 2 scales x 6 orientations (the coarser scale as the finer kernels on a
half-size image, which costs a quarter) and difference-of-Gaussian filters at 2 scales (14 responses).
Per region (a CELL x CELL pixel cell of a grid over the image) and per filter: the raw response
averaged over the cell, the cell's mean absolute response, the maximum and the average of that
absolute response over the 3x3 and 5x5 neighbourhoods of cells, and the response's standard deviation
in the cell (14 x 7 = 98). Colour: patch-averaged RGB, its standard deviation, hue (as cosine and
sine), saturation and value, and the grey level's mean and deviation over the 5x5 neighbourhood (12).
110 features in all, the thesis's largest cardinality.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from dlrobo.errors import BadInputError

CELL = 8
GABOR_SIGMA, GABOR_WAVELENGTH, GABOR_SIZE = 2.0, 5.0, 11  # pixels, at the finer scale
GABOR_SCALES = 2  # the coarser scale (sigma 4, wavelength 10) runs the same kernels on a half-size image
ORIENTATIONS = 6
DOG_SCALES = ((1.0, 2.0), (2.5, 5.0))
N_FILTERS = GABOR_SCALES * ORIENTATIONS + len(DOG_SCALES)
FILTER_STATS = ("raw", "abs", "max3", "mean3", "max5", "mean5", "std")
COLOUR_FEATURES = (
    "r",
    "g",
    "b",
    "r_std",
    "g_std",
    "b_std",
    "hue_cos",
    "hue_sin",
    "sat",
    "val",
    "grey5",
    "grey5_std",
)
N_FEATURES = N_FILTERS * len(FILTER_STATS) + len(COLOUR_FEATURES)


def feature_names() -> list[str]:
    filters = [f"gabor{s}_o{o * 30}" for s in range(GABOR_SCALES) for o in range(ORIENTATIONS)]
    filters += [f"dog{s}" for s in range(len(DOG_SCALES))]
    return [f"{f}_{stat}" for f in filters for stat in FILTER_STATS] + list(COLOUR_FEATURES)


@lru_cache(maxsize=1)
def _gabor_kernels() -> list[np.ndarray]:
    kernels = []
    for o in range(ORIENTATIONS):
        theta = o * np.pi / ORIENTATIONS
        k = cv2.getGaborKernel((GABOR_SIZE,) * 2, GABOR_SIGMA, theta, GABOR_WAVELENGTH, 0.5, 0.0, ktype=cv2.CV_32F)
        kernels.append(k - k.mean())  # zero DC: flat regions give no response
    return kernels


@dataclass(frozen=True)
class RegionGrid:
    rows: int
    cols: int

    @classmethod
    def of(cls, height: int, width: int) -> RegionGrid:
        if height < 5 * CELL or width < 5 * CELL:
            raise BadInputError(f"image of {width}x{height} px is too small: at least {5 * CELL}x{5 * CELL} needed")
        return cls(height // CELL, width // CELL)

    def band_of_rows(self, bands: int) -> np.ndarray:
        """Band index (0 = top) of each region row, the image divided vertically into `bands` equal areas."""
        return np.minimum(np.arange(self.rows) * bands // self.rows, bands - 1)


def _cells(img: np.ndarray, grid: RegionGrid) -> np.ndarray:
    """Mean over each region's pixels (of a full- or half-size map cropped to the grid)."""
    return cv2.resize(img, (grid.cols, grid.rows), interpolation=cv2.INTER_AREA)


def region_features(rgb: np.ndarray) -> np.ndarray:
    """(rows, cols, 110) float32 features of an (H, W, 3) uint8 image. The 14 filters and the colour run as
    separate jobs on a small thread pool (OpenCV releases the interpreter; each job's arithmetic is the same
    as run alone, so the features do not depend on the pool)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise BadInputError(f"expected an (H, W, 3) uint8 colour image, got {rgb.shape} {rgb.dtype}")
    grid = RegionGrid.of(*rgb.shape[:2])
    rgb = rgb[: grid.rows * CELL, : grid.cols * CELL]
    grey = _grey(rgb)
    jobs = _filter_jobs(grey)
    colour = _pool().submit(_colour_features, rgb, grey, grid)  # the longest jobs first: they share out best
    gabors = GABOR_SCALES * ORIENTATIONS
    done = {k: _pool().submit(_filter_statistics, grey, jobs[k], grid) for k in [*range(gabors, len(jobs)),
                                                                                 *range(gabors)]}  # fmt: skip
    stats = [stat for k in range(len(jobs)) for stat in done[k].result()]
    return np.stack(stats + colour.result(), axis=-1).astype(np.float32)


def _filter_jobs(grey: np.ndarray) -> list[tuple]:
    """The 14 filters as (image, Gabor kernel) or (sigma, sigma) of a DoG on `grey`."""
    half = cv2.pyrDown(grey)  # blurred and halved: the same kernels there are the coarser scale
    return [(grey, k) for k in _gabor_kernels()] + [(half, k) for k in _gabor_kernels()] + list(DOG_SCALES)


@lru_cache(maxsize=1)
def _pool():
    from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

    return ThreadPoolExecutor(max_workers=2, thread_name_prefix="features")


os.register_at_fork(after_in_child=_pool.cache_clear)  # a forked child has none of the pool's threads


def _unit(img: np.ndarray) -> np.ndarray:
    """uint8 to float32 in [0, 1]: x / 255 in float32, as `img.astype(np.float32) / 255` but in one pass
    (no float copy first: on a 320x240 colour frame, 0.15 ms against 1.3)."""
    return np.divide(img, np.float32(255.0), dtype=np.float32)


def _grey(rgb: np.ndarray) -> np.ndarray:
    return _unit(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))


def _response(grey: np.ndarray, job: tuple) -> np.ndarray:
    """One filter's response (a job of `_filter_jobs`)."""
    first, second = job
    if isinstance(second, np.ndarray):  # a Gabor kernel on the image or the half-size image
        return cv2.filter2D(first, cv2.CV_32F, second)
    return cv2.GaussianBlur(grey, (0, 0), first) - cv2.GaussianBlur(grey, (0, 0), second)


def _filter_statistics(grey: np.ndarray, job, grid: RegionGrid) -> list[np.ndarray]:
    """The 7 FILTER_STATS of one filter's response, per region."""
    r = _response(grey, job)
    mean = _cells(r, grid)
    absolute = _cells(np.abs(r), grid)
    sq = _cells(r * r, grid)
    k3, k5 = np.ones((3, 3), np.uint8), np.ones((5, 5), np.uint8)
    return [
        mean,
        absolute,
        cv2.dilate(absolute, k3, borderType=cv2.BORDER_REPLICATE),
        cv2.blur(absolute, (3, 3), borderType=cv2.BORDER_REPLICATE),
        cv2.dilate(absolute, k5, borderType=cv2.BORDER_REPLICATE),
        cv2.blur(absolute, (5, 5), borderType=cv2.BORDER_REPLICATE),
        np.sqrt(np.maximum(sq - mean * mean, 0.0)),
    ]


def _colour_features(rgb: np.ndarray, grey: np.ndarray, grid: RegionGrid) -> list[np.ndarray]:
    """The 12 COLOUR_FEATURES per region."""
    grey_cells = _cells(grey, grid)
    grey5 = cv2.blur(grey_cells, (5, 5), borderType=cv2.BORDER_REPLICATE)
    grey5_sq = cv2.blur(grey_cells * grey_cells, (5, 5), borderType=cv2.BORDER_REPLICATE)
    return colour_statistics(rgb, grid) + [grey5, np.sqrt(np.maximum(grey5_sq - grey5**2, 0.0))]


def filter_responses(rgb: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """The grey image of a grid-cropped uint8 image and its 14 filter responses (module docstring)."""
    grey = _grey(rgb)
    return grey, [_response(grey, job) for job in _filter_jobs(grey)]


@lru_cache(maxsize=1)
def _hue_tables() -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of the 256 hue codes of OpenCV's full-range HSV, as float32 (a table, not per pixel)."""
    hue = np.arange(256, dtype=np.float32) * (2 * np.pi / 256.0)
    return np.cos(hue), np.sin(hue)


def colour_statistics(rgb: np.ndarray, grid: RegionGrid) -> list[np.ndarray]:
    """The first 10 colour features per cell: mean and deviation of R, G, B, hue (cos, sin), S, V."""
    colour = _unit(rgb)
    mean_rgb = _cells(colour, grid)
    std_rgb = np.sqrt(np.maximum(_cells(colour * colour, grid) - mean_rgb**2, 0.0))
    hue, sat, val = cv2.split(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL))
    cos_hue, sin_hue = _hue_tables()
    out = [mean_rgb[..., i] for i in range(3)] + [std_rgb[..., i] for i in range(3)]
    out += [_cells(cv2.LUT(hue, cos_hue), grid), _cells(cv2.LUT(hue, sin_hue), grid)]
    return out + [_cells(_unit(sat), grid), _cells(_unit(val), grid)]


def region_labels(obstacle: np.ndarray, min_fraction: float = 0.5) -> np.ndarray:
    """(rows, cols) bool: a region is an obstacle when at least `min_fraction` of its pixels are."""
    grid = RegionGrid.of(*obstacle.shape[:2])
    return _cells(obstacle.astype(np.float32), grid) >= min_fraction
