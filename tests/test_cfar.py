"""CFAR: threshold factors, design false-alarm rate on speckle, known targets, edges, the real Oculus ping."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from benchmarks.sonar_images import real_ping_image
from onboard_auv.cfar import background, cfar_detect, contacts, goca_pfa, os_pfa, soca_pfa, threshold_factor
from onboard_auv.config import CfarConfig

METHODS = ("CA", "SOCA", "GOCA", "OS")
REAL_PING = Path(__file__).parent / "data" / "real" / "oculus_one_ping_8bit.raw"


def reference_cfar(img: np.ndarray, cfg: CfarConfig) -> np.ndarray:
    """Cell-by-cell CFAR written straight from the definitions in onboard_auv.cfar (slow, small images only)."""
    n, g = cfg.train_cells // 2, cfg.guard_cells // 2
    out = np.zeros(img.shape, bool)
    n_r = img.shape[0]
    for b in range(img.shape[1]):
        col = img[:, b].astype(np.float64)
        for i in range(n_r):
            lead = col[i - g - n : i - g] if i - g - n >= 0 else None
            lag = col[i + g + 1 : i + g + n + 1] if i + g + n < n_r else None
            if lead is None and lag is None:
                continue
            if lead is not None and lag is not None:
                if cfg.method == "CA":
                    noise = np.concatenate([lead, lag]).mean()
                elif cfg.method == "SOCA":
                    noise = min(lead.mean(), lag.mean())
                elif cfg.method == "GOCA":
                    noise = max(lead.mean(), lag.mean())
                else:
                    noise = np.sort(np.concatenate([lead, lag]))[cfg.rank - 1]
                factor = threshold_factor(cfg.method, n, cfg.pfa, cfg.rank, 2)
            else:
                side = lead if lead is not None else lag
                noise = np.sort(side)[(cfg.rank + 1) // 2 - 1] if cfg.method == "OS" else side.mean()
                factor = threshold_factor(cfg.method, n, cfg.pfa, cfg.rank, 1)
            out[i, b] = col[i] > factor * noise and col[i] >= cfg.intensity_threshold
    return out


def test_threshold_factors_match_the_lineage_and_their_pfa() -> None:
    # n_per_side = 20 is BRUCE's train_cells = 40 split over both sides
    assert threshold_factor("SOCA", 20, 0.1) == pytest.approx(2.749, abs=5e-4)
    assert threshold_factor("CA", 20, 0.1) == pytest.approx(40 * (0.1 ** (-1 / 40) - 1))
    assert threshold_factor("CA", 20, 0.1, sides=1) == pytest.approx(20 * (0.1 ** (-1 / 20) - 1))
    assert soca_pfa(threshold_factor("SOCA", 20, 0.1), 20) == pytest.approx(0.1)
    assert goca_pfa(threshold_factor("GOCA", 20, 0.1), 20) == pytest.approx(0.1)
    assert os_pfa(threshold_factor("OS", 20, 0.1, rank=10), 40, 10) == pytest.approx(0.1)
    assert os_pfa(threshold_factor("OS", 20, 0.1, rank=10, sides=1), 20, 5) == pytest.approx(0.1)
    # smallest-of needs a higher factor than the full average, greatest-of a lower one
    assert threshold_factor("GOCA", 20, 0.1) < threshold_factor("CA", 20, 0.1) < threshold_factor("SOCA", 20, 0.1)


@pytest.mark.parametrize("method", METHODS)
def test_matches_cell_by_cell_reference_including_edges(method: str) -> None:
    rng = np.random.default_rng(7)
    img = rng.exponential(20.0, (90, 3))
    img[[0, 13, 45, 89], [0, 1, 2, 1]] = 400.0
    for n_ranges in (90, 40, 20):  # 40: short two-sided band; 20: rows 8-11 have no window at all
        cfg = CfarConfig(method=method, intensity_threshold=30.0, train_cells=20, guard_cells=4, rank=6, background_factor=None)
        np.testing.assert_array_equal(cfar_detect(img[:n_ranges], cfg), reference_cfar(img[:n_ranges], cfg))


@pytest.mark.parametrize("method", METHODS)
def test_false_alarm_rate_on_exponential_speckle_is_the_design_pfa(method: str) -> None:
    # 2000 x 256 = 512k cells: iid binomial sd of the rate is 4e-4; neighbouring decisions share windows, which
    # inflates it a few times, so +-0.005 (5 % of Pfa) is a >4-sigma band that a wrong factor (e.g. CA's
    # factor used for SOCA gives ~0.14) still fails. The intensity gate must be off for this check.
    rng = np.random.default_rng(11)
    speckle = rng.rayleigh(1.0, (2000, 256)) ** 2  # Rayleigh amplitude -> exponential intensity
    cfg = CfarConfig(method=method, intensity_threshold=0.0, background_factor=None)
    assert cfar_detect(speckle, cfg).mean() == pytest.approx(cfg.pfa, abs=0.005)


@pytest.mark.parametrize("method", METHODS)
def test_one_sided_edge_windows_keep_the_design_pfa(method: str) -> None:
    rng = np.random.default_rng(12)
    speckle = rng.exponential(5.0, (60, 8000)).astype(np.float32)  # rows 0-24 lag-only, 35-59 lead-only
    mask = cfar_detect(speckle, CfarConfig(method=method, intensity_threshold=0.0, background_factor=None))
    assert mask[:25].mean() == pytest.approx(0.1, abs=0.005)
    assert mask[35:].mean() == pytest.approx(0.1, abs=0.005)


def test_rows_without_any_window_are_never_contacts() -> None:
    img = np.ones((30, 50))
    img[5:25] = 1000.0  # rows 5..24: neither 20-cell window (plus 5 guard) fits in 30 ranges
    mask = cfar_detect(img, CfarConfig(intensity_threshold=0.0, background_factor=None))
    assert not mask[5:25].any()


@pytest.mark.parametrize("method", METHODS)
def test_known_targets_are_found_and_nothing_else(method: str) -> None:
    rng = np.random.default_rng(3)
    img = rng.exponential(10.0, (1000, 64))
    targets = np.array([[0, 3], [1, 40], [120, 7], [500, 63], [501, 63], [777, 0], [998, 20], [999, 21]])
    img[targets[:, 0], targets[:, 1]] = 250.0
    found = contacts(cfar_detect(img, CfarConfig(method=method, intensity_threshold=150.0)))
    np.testing.assert_array_equal(found, targets)  # contacts() is sorted by (range, beam)


@pytest.mark.parametrize("background_factor", [None, 3.0])
def test_cfar_is_scale_invariant(background_factor: float | None) -> None:
    rng = np.random.default_rng(5)
    img = rng.exponential(1.0, (300, 40))
    cfg = CfarConfig(intensity_threshold=0.0, background_factor=background_factor, background_window_cells=15)
    np.testing.assert_array_equal(cfar_detect(img, cfg), cfar_detect(img * 37.0, cfg))


def test_contacts_of_an_empty_mask() -> None:
    assert contacts(np.zeros((5, 7), bool)).shape == (0, 2)


def test_config_rejects_odd_windows_and_bad_rank() -> None:
    with pytest.raises(ValidationError):
        CfarConfig(train_cells=41)
    with pytest.raises(ValidationError):
        CfarConfig(rank=41)
    with pytest.raises(ValidationError):
        CfarConfig(pfa=1.5)


def test_real_oculus_ping_gives_a_plausible_contact_set() -> None:
    img = real_ping_image(REAL_PING)
    assert img.shape == (703, 256)
    cells = contacts(cfar_detect(img, CfarConfig(background_factor=None)))
    # the ping shows a bright seabed band: a few hundred to a few thousand contacts, i.e. well under 2 %
    assert 200 <= len(cells) <= 3600
    values = img[cells[:, 0], cells[:, 1]]
    assert values.min() >= 100 and values.mean() > 2.5 * img.mean()
    # CFAR picks the leading edge of returns, not the whole bright area
    assert len(cells) < 0.1 * np.count_nonzero(img >= 100)
    # ... and with the background rule (the default) the seabed band is its own background: almost nothing is left
    assert len(contacts(cfar_detect(img, CfarConfig()))) < 0.05 * len(cells)


def test_the_background_rule_passes_two_to_the_minus_factor_of_speckle() -> None:
    # the median of exponential speckle is ln 2 times its mean: P(x > k median) = 2^-k
    img = np.random.default_rng(21).exponential(20.0, (750, 512)).clip(0, 255).astype(np.uint8)
    for factor in (2.0, 3.0):
        passed = img > factor * background(img, 61)
        assert passed.mean() == pytest.approx(2.0**-factor, rel=0.12)


def test_the_background_rule_keeps_a_thin_echo_and_drops_an_extended_one() -> None:
    """A seabed-like return (bright speckle over a dome of ranges across the central beams) and a structure's
    thin echo (3 range cells over 80 beams, no brighter than the seabed's speckle peaks): CFAR along each beam
    keeps both; with the background rule the echo stays and the seabed goes but for its onset, where the window
    still holds more water than seabed."""
    rng = np.random.default_rng(22)
    n_r, n_b = 750, 512
    rows, beams = np.mgrid[0:n_r, 0:n_b]
    seabed = rows > 500 + 0.002 * (beams - n_b / 2) ** 2
    mean = np.where(seabed, 90.0, 4.0)
    img = (mean * rng.exponential(1.0, (n_r, n_b))).clip(0, 255)
    echo = (rows >= 300) & (rows < 303) & (beams >= 100) & (beams < 180)
    img[echo] = 220.0
    img = img.astype(np.uint8)
    along = cfar_detect(img, CfarConfig(background_factor=None))
    both = cfar_detect(img, CfarConfig(background_factor=8.0, background_window_cells=61))
    assert along[echo].mean() > 0.6 and along[seabed].sum() > 2000
    assert both[echo].sum() >= 0.9 * along[echo].sum()
    assert both[seabed].sum() < 0.15 * along[seabed].sum()


def test_the_background_of_a_deeper_image_is_its_8_bit_background_scaled() -> None:
    img = np.random.default_rng(23).exponential(30.0, (200, 128)).clip(0, 255).astype(np.uint8)
    img[0, 0] = 255
    np.testing.assert_array_equal(background(img.astype(np.uint16) * 257, 31), background(img, 31) * np.float32(257.0))
    assert not background(np.zeros((50, 40), np.float32), 31).any()
    for shape in ((0, 64), (1, 1), (3, 700)):  # empty and smaller than the window: no error
        assert background(np.ones(shape, np.uint8), 61).shape == shape
        assert cfar_detect(np.ones(shape, np.uint16), CfarConfig()).shape == shape


def test_config_rejects_an_even_background_window() -> None:
    with pytest.raises(ValidationError):
        CfarConfig(background_window_cells=60)
