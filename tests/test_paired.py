"""Paired verdicts on hand-made numbers: the rule of studies/paired.py."""

import math

import pytest

from studies.paired import STANDARD_ERRORS, paired


def test_the_paired_difference_and_its_spread():
    # ours better by 0.01, 0.02, 0.03 (lower is better): mean 0.02, std 0.01, se 0.01 / sqrt(3)
    p = paired({0: 0.10, 1: 0.20, 2: 0.30}, {0: 0.11, 1: 0.22, 2: 0.33}, higher_is_better=False)
    assert p.improvements == pytest.approx((0.01, 0.02, 0.03))
    assert p.mean == pytest.approx(0.02) and p.std == pytest.approx(0.01)
    assert p.standard_error == pytest.approx(0.01 / math.sqrt(3))
    assert p.seeds_won == 3 and p.verdict == "wins"
    assert "better on 3 of 3 seeds: **wins**" in p.sentence("MRE")


def test_a_seed_shift_shared_by_both_rows_does_not_hide_a_consistent_win():
    # each seed moves both rows by 0.05 (unpaired std 0.05 >> the 0.005 difference): paired, ours
    # wins every seed by 0.005 +- 0.001
    ours = {s: 0.10 + 0.05 * s for s in range(5)}
    theirs = {s: 0.105 + 0.05 * s + 0.001 * (-1) ** s for s in range(5)}
    p = paired(ours, theirs, higher_is_better=False)
    assert p.verdict == "wins" and p.seeds_won == 5


def test_ties_losses_and_the_majority_condition():
    # large mean from one seed, behind on the others: no win although the mean is positive
    p = paired({0: 0.9, 1: 0.5, 2: 0.5}, {0: 0.5, 1: 0.51, 2: 0.51}, higher_is_better=True)
    assert p.mean > 0 and p.seeds_won == 1 and p.verdict == "tie"
    # noisy: inside two standard errors
    p = paired({0: 0.50, 1: 0.60, 2: 0.40}, {0: 0.49, 1: 0.50, 2: 0.50}, higher_is_better=True)
    assert p.mean > 0 and p.mean < STANDARD_ERRORS * p.standard_error and p.verdict == "tie"
    # the mirror: higher is better and ours is consistently lower
    p = paired({0: 0.80, 1: 0.81, 2: 0.79}, {0: 0.90, 1: 0.92, 2: 0.90}, higher_is_better=True)
    assert p.verdict == "loses" and p.seeds_lost == 3
    # fewer than three seeds: no verdict, however clear the two look
    assert paired({0: 0.1}, {0: 0.2}, higher_is_better=False).verdict == "too few seeds"
    assert paired({0: 0.1, 1: 0.1}, {0: 0.2, 1: 0.2}, False).verdict == "too few seeds"


def test_only_common_seeds_are_paired():
    p = paired({0: 1.0, 1: 2.0, 5: 9.0}, {1: 1.0, 0: 0.0, 7: 3.0}, higher_is_better=True)
    assert p.ours == (1.0, 2.0) and p.theirs == (0.0, 1.0)
    with pytest.raises(ValueError, match="no seed in common"):
        paired({0: 1.0}, {1: 1.0}, higher_is_better=True)
