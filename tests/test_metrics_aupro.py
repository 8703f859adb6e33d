"""AUPRO: exact vs a brute-force reference, bounds, hand-made cases, legacy vs the official loop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage import measure

from pico_lab.metrics import MetricInputError, UndefinedMetricWarning, aupro, aupro_legacy
from pico_lab.metrics.aupro import region_ids
from pico_lab.metrics.curves import threshold_counts


def brute_force_aupro(maps: np.ndarray, masks: np.ndarray, limit: float = 0.3) -> float:
    """Per-threshold PRO/FPR over every distinct value, trapezoid to ``limit`` (interpolated), / limit."""
    regions = [r.coords for m in masks for r in measure.regionprops(measure.label(m, connectivity=2))]
    owner = [i for i, m in enumerate(masks) for _ in measure.regionprops(measure.label(m, connectivity=2))]
    normal = maps[~masks]
    fpr, pro = [0.0], [0.0]
    for t in np.unique(maps)[::-1]:
        fpr.append(float((normal >= t).mean()))
        pro.append(float(np.mean([(maps[i][c[:, 0], c[:, 1]] >= t).mean() for i, c in zip(owner, regions)])))
    fpr.append(1.0)
    pro.append(1.0)
    fpr, pro = np.array(fpr), np.array(pro)
    area = 0.0
    for k in range(1, len(fpr)):
        x0, x1, y0, y1 = fpr[k - 1], fpr[k], pro[k - 1], pro[k]
        if x0 >= limit:
            break
        if x1 > limit:
            y1 = y0 + (y1 - y0) * (limit - x0) / (x1 - x0)
            x1 = limit
        area += (x1 - x0) * (y0 + y1) / 2
    return area / limit


def official_cal_pro_score(masks: np.ndarray, amaps: np.ndarray, max_step: int = 200, expect_fpr: float = 0.3):
    """The per-image regionprops loop of M2AD's / cflow-ad's ``cal_pro_score``, transcribed."""
    binary_amaps = np.zeros_like(amaps, dtype=bool)
    min_th, max_th = amaps.min(), amaps.max()
    delta = (max_th - min_th) / max_step
    pros, fprs = [], []
    for th in np.arange(min_th, max_th, delta):
        binary_amaps[amaps <= th], binary_amaps[amaps > th] = 0, 1
        pro = []
        for binary_amap, mask in zip(binary_amaps, masks):
            for region in measure.regionprops(measure.label(mask)):
                tp_pixels = binary_amap[region.coords[:, 0], region.coords[:, 1]].sum()
                pro.append(tp_pixels / region.area)
        inverse_masks = 1 - masks
        fprs.append(np.logical_and(inverse_masks, binary_amaps).sum() / inverse_masks.sum())
        pros.append(np.array(pro).mean())
    pros, fprs = np.array(pros), np.array(fprs)
    keep = fprs < expect_fpr
    fprs = fprs[keep]
    fprs = (fprs - fprs.min()) / (fprs.max() - fprs.min())
    return -np.trapezoid(pros[keep], fprs)


def random_case(rng: np.random.Generator, n: int = 3, size: int = 12, levels: int | None = None):
    masks = np.zeros((n, size, size), dtype=bool)
    for i in range(n):
        for _ in range(int(rng.integers(0, 3))):
            y, x = rng.integers(0, size - 3, 2)
            h, w = rng.integers(1, 4, 2)
            masks[i, y : y + h, x : x + w] = True
    masks[0, 1:3, 1:3] = True
    maps = rng.random((n, size, size)) + masks * rng.uniform(0.0, 0.8)
    if levels:  # heavy ties
        maps = np.round(maps * levels) / levels
    return maps.astype(np.float32), masks


@pytest.mark.parametrize("levels", [None, 4, 12])
def test_exact_matches_brute_force(levels):
    rng = np.random.default_rng(3)
    for _ in range(6):
        maps, masks = random_case(rng, levels=levels)
        assert aupro(maps, masks) == pytest.approx(brute_force_aupro(maps, masks), abs=1e-4)
        for limit in (0.05, 1.0):
            assert aupro(maps, masks, fpr_limit=limit) == pytest.approx(brute_force_aupro(maps, masks, limit), abs=1e-4)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([None, 2, 5]), st.floats(0.01, 1.0))
def test_value_always_in_unit_interval(seed, levels, limit):
    maps, masks = random_case(np.random.default_rng(seed), n=2, size=8, levels=levels)
    maps = maps * np.float32(np.random.default_rng(seed).choice([-1e4, 1e-4, 1.0]))  # raw scale is irrelevant
    value = aupro(maps, masks, fpr_limit=limit)
    assert 0.0 <= value <= 1.0


def test_perfect_and_inverted_maps():
    masks = np.zeros((2, 16, 16), dtype=bool)
    masks[0, 2:6, 2:6] = masks[1, 8:10, 3:12] = True
    perfect = masks.astype(np.float32)
    assert aupro(perfect, masks) == 1.0
    assert aupro(1.0 - perfect, masks) == 0.0
    # Defects below the top 30 % of normal scores, on an input large enough (> 4 Mi pixels, float32) for the
    # exact search to cut the curve at the limit: no threshold inside it remains; PRO is 0 there, not an error.
    big = np.zeros((17, 512, 512), dtype=bool)
    big[:, 100:110, 100:110] = True
    rng = np.random.default_rng(1)
    below = np.where(big, 0.1 + 0.1 * rng.random(big.shape), 0.5 + 0.5 * rng.random(big.shape)).astype(np.float32)
    assert aupro(below, big) == 0.0
    # The official 200-threshold code divides by zero here (every kept threshold has FPR 0): null, not NaN.
    with pytest.warns(UndefinedMetricWarning, match="fewer than two distinct FPR"):
        assert aupro_legacy(perfect + 0.01 * np.random.default_rng(0).random(masks.shape), masks) is None


def test_regions_weigh_equally_not_by_pixel_count():
    masks = np.zeros((1, 20, 20), dtype=bool)
    masks[0, 0:10, 0:10] = True  # large region (100 px), found
    masks[0, 15:17, 15:17] = True  # small region (4 px), missed
    maps = np.full((1, 20, 20), 0.5, dtype=np.float32)
    maps[0, 0:10, 0:10] = 1.0
    maps[0, 15:17, 15:17] = 0.0
    # curve: (0,0) -> t=1: (0, 0.5) -> t=0.5: (1, 0.5) -> t=0: (1, 1); area to 0.3 is 0.5 * 0.3
    assert aupro(maps, masks) == pytest.approx(0.5, abs=1e-12)
    # the same two regions in two images (normals at 0.5 in both): still 0.5, whatever the areas
    split_masks = np.zeros((2, 20, 20), dtype=bool)
    split_masks[0, 0:10, 0:10] = split_masks[1, 15:17, 15:17] = True
    split_maps = np.full((2, 20, 20), 0.5, dtype=np.float32)
    split_maps[0][split_masks[0]] = 1.0
    split_maps[1][split_masks[1]] = 0.0
    assert aupro(split_maps, split_masks) == pytest.approx(0.5, abs=1e-12)
    assert brute_force_aupro(split_maps, split_masks) == pytest.approx(0.5, abs=1e-12)


def test_diagonal_neighbours_form_one_region_by_default():
    masks = np.zeros((1, 6, 6), dtype=bool)
    masks[0, 1, 1] = masks[0, 2, 2] = True
    assert region_ids(masks, connectivity=2)[1] == 1
    assert region_ids(masks, connectivity=1)[1] == 2


def test_region_ids_match_skimage_labels():
    rng = np.random.default_rng(5)
    masks = rng.random((4, 30, 30)) > 0.8
    ids, num = region_ids(masks)
    expected, offset = [], 0
    for m in masks:
        labels = measure.label(m, connectivity=2)
        expected.append(labels[m] + offset)
        offset += labels.max()
    assert num == offset
    np.testing.assert_array_equal(ids, np.concatenate(expected))


def test_legacy_reproduces_the_official_loop_exactly():
    rng = np.random.default_rng(11)
    for _ in range(3):
        maps, masks = random_case(rng, n=3, size=16)
        assert aupro_legacy(maps, masks) == pytest.approx(official_cal_pro_score(masks, maps), abs=1e-12)


def test_top_of_range_cut_is_exact_on_large_input():
    # > 4M pixels so that only scores above the FPR-limit cut are sorted; counts must not change
    rng = np.random.default_rng(0)
    maps = rng.random((72, 256, 256), dtype=np.float32)
    masks = np.zeros(maps.shape, dtype=bool)
    masks[::3, 100:120, 50:90] = True
    maps[masks] += 0.3
    cut = threshold_counts(maps, masks, neg_fraction=0.3)
    full = threshold_counts(maps, masks, neg_fraction=1.0)
    assert cut.thresholds.size < full.thresholds.size  # the cut was taken
    k = cut.thresholds.size
    np.testing.assert_array_equal(cut.neg_ge, full.neg_ge[:k])
    np.testing.assert_array_equal(cut.neg_gt, full.neg_gt[:k])
    np.testing.assert_array_equal(cut.pos_ge, full.pos_ge[:k])
    assert full.neg_ge[k] >= 0.3 * full.num_neg  # everything omitted lies beyond the limit
    assert aupro(maps, masks) == pytest.approx(aupro(maps.astype(np.float64)[:, None], masks), abs=1e-12)


def test_float16_maps_give_the_same_value_as_their_float32_copy():
    maps, masks = random_case(np.random.default_rng(2), n=4, size=32)
    half = maps.astype(np.float16)
    assert aupro(half, masks) == pytest.approx(aupro(half.astype(np.float32), masks), abs=1e-12)


def test_bad_input():
    maps, masks = random_case(np.random.default_rng(1))
    with pytest.raises(MetricInputError, match="shape"):
        aupro(maps[:, :10], masks)
    bad = maps.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(MetricInputError, match="non-finite"):
        aupro(bad, masks)
    with pytest.warns(UndefinedMetricWarning, match="no defect region"):
        assert aupro(maps, np.zeros_like(masks)) is None
    with pytest.warns(UndefinedMetricWarning):
        assert aupro_legacy(np.ones_like(maps), masks) is None
