"""CFAR contact detection along each beam of a polar sonar image (rows = range, columns = beams).

Windows, for the cell under test at range index ``i`` with ``n = train_cells // 2`` and ``g = guard_cells // 2``:
the *leading* window is ranges ``i-g-n .. i-g-1`` and the *lagging* window ``i+g+1 .. i+g+n``.

* Two-sided (both windows inside the image): CA uses the mean of all ``2n`` cells, SOCA the smaller and GOCA
  the larger of the two window means, OS the ``rank``-th smallest of the ``2n`` cells.
* Near the image ends only one window fits; that window alone is used (CA/SOCA/GOCA all reduce to the
  ``n``-cell mean, OS to rank ``ceil(rank / 2)`` of its ``n`` cells), each with its own threshold factor, so
  the design false-alarm rate holds up to the first and last range line.
* Cells where neither window fits (only in images shorter than ``2 (n + g) + 1`` ranges) are never contacts.

Threshold factors assume exponentially distributed intensities (square-law detected speckle), the model
under which all four detectors are exactly CFAR. A cell is a contact when it exceeds factor x noise level
and is at least ``intensity_threshold`` bright.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from onboard_auv.config import CfarConfig

FilterableImage = NDArray[np.uint8 | np.uint16 | np.float32 | np.float64]  # dtypes the box filter takes as they are


def ca_pfa(factor: float, n: int) -> float:
    """False-alarm rate of CA-CFAR with ``n`` averaged cells: ``(1 + T/n)^-n``."""
    return (1.0 + factor / n) ** (-n)


def soca_pfa(factor: float, n: int) -> float:
    """False-alarm rate of SOCA-CFAR with ``n`` cells per side, threshold ``T * min(mean_lead, mean_lag)``."""
    k = np.arange(n)
    log_binom = np.array([math.lgamma(n + j) - math.lgamma(j + 1) - math.lgamma(n) for j in k])
    return float(2.0 * np.sum(np.exp(log_binom - (n + k) * math.log(2.0 + factor / n))))


def goca_pfa(factor: float, n: int) -> float:
    """False-alarm rate of GOCA-CFAR with ``n`` cells per side (SOCA + GOCA = 2 x one-sided CA)."""
    return 2.0 * ca_pfa(factor, n) - soca_pfa(factor, n)


def os_pfa(factor: float, n_total: int, rank: int) -> float:
    """False-alarm rate of OS-CFAR using the ``rank``-th smallest (1-based) of ``n_total`` cells."""
    i = np.arange(rank)
    return float(np.prod((n_total - i) / (n_total - i + factor)))


@lru_cache(maxsize=64)
def threshold_factor(method: str, n_per_side: int, pfa: float, rank: int = 10, sides: int = 2) -> float:
    """Multiplier of the noise level that gives false-alarm rate ``pfa`` under exponential noise.

    ``n_per_side`` is the number of training cells in *one* window; ``sides`` is 2 for the two-sided
    detector and 1 for the one-sided windows used near the image ends. For BRUCE's defaults
    (``train_cells=40`` -> ``n_per_side=20``, Pfa 0.1) SOCA gives 2.7491 and CA ``40 (0.1^(-1/40) - 1) = 2.3701``.
    """
    n = n_per_side
    if method == "CA" or (sides == 1 and method in ("SOCA", "GOCA")):
        n_avg = n * sides
        root: float = pfa ** (-1.0 / n_avg)
        return n_avg * (root - 1.0)
    f: Callable[[float], float]
    if method == "SOCA":
        f = lambda t: soca_pfa(t, n) - pfa  # noqa: E731
    elif method == "GOCA":
        f = lambda t: goca_pfa(t, n) - pfa  # noqa: E731
    elif method == "OS":
        k = rank if sides == 2 else (rank + 1) // 2
        f = lambda t: os_pfa(t, n * sides, k) - pfa  # noqa: E731
    else:
        raise ValueError(f"unknown CFAR method {method!r}")
    hi = 1.0
    while f(hi) > 0.0:  # Pfa falls monotonically with the factor; bracket the root
        hi *= 2.0
    factor: float = brentq(f, 0.0, hi, xtol=1e-12)
    return factor


def _row_ranges(n_ranges: int, n: int, g: int) -> tuple[slice, slice, slice]:
    """Row slices with (both windows, lagging window only, leading window only) inside the image."""
    first_lead = g + n  # first row whose leading window fits
    last_lag = n_ranges - n - g - 1  # last row whose lagging window fits
    both = slice(first_lead, max(first_lead, last_lag + 1))
    lag_only = slice(0, max(0, min(first_lead, last_lag + 1)))
    lead_only = slice(max(first_lead, last_lag + 1), n_ranges)
    return both, lag_only, lead_only


def _as_filterable(image: NDArray[Any]) -> FilterableImage:
    if image.ndim != 2:
        raise ValueError(f"CFAR needs a 2-D polar image (nRanges x nBeams), got shape {image.shape}")
    if image.dtype in (np.uint8, np.uint16, np.float32, np.float64):
        return np.ascontiguousarray(image)
    return np.ascontiguousarray(image, dtype=np.float32)


def _mean_threshold(img: FilterableImage, cfg: CfarConfig) -> NDArray[np.float32]:
    """Per-cell threshold for CA / SOCA / GOCA from sliding window sums (inf where no window fits)."""
    n, g = cfg.train_cells // 2, cfg.guard_cells // 2
    n_r = img.shape[0]
    thr = np.full(img.shape, np.inf, dtype=np.float32)
    if n_r < n:
        return thr
    ddepth = cv2.CV_64F if img.dtype == np.float64 else cv2.CV_32F
    # sums[j] = sum of rows j .. j+n-1 (anchor at the window's first row)
    sums = cv2.boxFilter(img, ddepth, (1, n), anchor=(0, 0), normalize=False, borderType=cv2.BORDER_CONSTANT)
    sums = sums.reshape(img.shape)[: n_r - n + 1]
    both, lag_only, lead_only = _row_ranges(n_r, n, g)
    one_sided = threshold_factor(cfg.method, n, cfg.pfa, cfg.rank, sides=1) / n
    if both.stop > both.start:
        lead = sums[both.start - g - n : both.stop - g - n]
        lag = sums[both.start + g + 1 : both.stop + g + 1]
        two_sided = threshold_factor(cfg.method, n, cfg.pfa, cfg.rank, sides=2)
        if cfg.method == "CA":
            thr[both] = (lead + lag) * (two_sided / (2 * n))
        elif cfg.method == "SOCA":
            thr[both] = np.minimum(lead, lag) * (two_sided / n)
        else:
            thr[both] = np.maximum(lead, lag) * (two_sided / n)
    if lag_only.stop > lag_only.start:
        thr[lag_only] = sums[lag_only.start + g + 1 : lag_only.stop + g + 1] * one_sided
    if lead_only.stop > lead_only.start:
        thr[lead_only] = sums[lead_only.start - g - n : lead_only.stop - g - n] * one_sided
    return thr


def _os_contacts(img: FilterableImage, candidates: NDArray[np.bool_], cfg: CfarConfig) -> NDArray[np.bool_]:
    """OS-CFAR evaluated at the candidate cells only, by gathering each one's training cells."""
    n, g = cfg.train_cells // 2, cfg.guard_cells // 2
    n_r = img.shape[0]
    out = np.zeros(img.shape, dtype=bool)
    lead_off = np.arange(-g - n, -g)
    lag_off = np.arange(g + 1, g + n + 1)
    both, lag_only, lead_only = _row_ranges(n_r, n, g)
    cases = (
        (both, np.concatenate([lead_off, lag_off]), cfg.rank, 2),
        (lag_only, lag_off, (cfg.rank + 1) // 2, 1),
        (lead_only, lead_off, (cfg.rank + 1) // 2, 1),
    )
    for rows, offsets, k, sides in cases:
        r, b = np.nonzero(candidates[rows])
        if r.size == 0:
            continue
        r = r + rows.start
        train = img[r[:, None] + offsets[None, :], b[:, None]]
        noise = np.partition(train, k - 1, axis=1)[:, k - 1].astype(np.float64)
        factor = threshold_factor("OS", n, cfg.pfa, cfg.rank, sides=sides)
        out[r, b] = img[r, b] > factor * noise
    return out


def cfar_detect(image: NDArray[Any], cfg: CfarConfig) -> NDArray[np.bool_]:
    """Boolean contact mask of a polar sonar image (nRanges x nBeams), CFAR run along each beam."""
    img = _as_filterable(image)
    bright = img >= cfg.intensity_threshold
    if cfg.background_factor is not None and bright.any():  # a dark ping has no contact to test against it
        bright &= img > cfg.background_factor * background(img, cfg.background_window_cells)
    if cfg.method == "OS":
        return _os_contacts(img, bright, cfg)
    return (img > _mean_threshold(img, cfg)) & bright


def background(img: FilterableImage, window_cells: int) -> NDArray[np.float32]:
    """Each cell's background: the median of the ``window_cells`` square around it (the edge cells repeated outwards),
    which a thin echo through the window does not raise. Computed on 8 bits (OpenCV's constant-time median): a
    deeper image is scaled to its maximum first and the median scaled back."""
    if img.size == 0:
        return np.zeros(img.shape, dtype=np.float32)
    if img.dtype == np.uint8:
        median: NDArray[np.float32] = cv2.medianBlur(img, window_cells).astype(np.float32)
        return median
    top = float(img.max())
    if not top > 0.0:  # all dark, or not a number: no background
        return np.zeros(img.shape, dtype=np.float32)
    scaled = np.rint(img.astype(np.float32) * np.float32(255.0 / top)).astype(np.uint8)
    rescaled: NDArray[np.float32] = cv2.medianBlur(scaled, window_cells).astype(np.float32) * np.float32(top / 255.0)
    return rescaled


def contacts(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """(N, 2) int64 array of (range_idx, beam_idx) of the contact cells, sorted by range then beam."""
    return np.argwhere(mask).astype(np.int64, copy=False)
