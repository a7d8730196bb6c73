"""Paired verdicts: rows that share a seed share its scene set, so they are compared seed by seed.

A seed moves every row together (its scenes are easier or harder for all of them), so the spread
of each row over seeds says little about the difference between two rows. The study compares the
per-seed differences instead.

**The rule** (used for every verdict line): with the per-seed improvement ``d_i`` of ours over
the other row on a measure (positive = ours is better), ours *wins* when the mean of ``d`` exceeds
:data:`STANDARD_ERRORS` standard errors of that mean *and* ours is better on more than half of the
seeds; it *loses* under the mirror condition; anything else is a *tie* (within the paired
spread). Fewer than :data:`MIN_SEEDS` seeds give no verdict: two differences make a standard
error, not evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

STANDARD_ERRORS = 2.0
"""How many standard errors of the mean paired difference a verdict needs."""

MIN_SEEDS = 3
"""Seeds a verdict needs."""

RULE = (
    f"ours wins a measure when its mean per-seed improvement exceeds {STANDARD_ERRORS:g} standard "
    "errors of that mean and it is better on more than half of the seeds; it loses under the "
    "mirror condition; anything else is a tie (within the paired spread); fewer than "
    f"{MIN_SEEDS} seeds give no verdict"
)
"""The rule in words, as the report states it."""


@dataclass(frozen=True)
class Paired:
    """The per-seed differences of one measure between two rows."""

    ours: tuple[float, ...]
    theirs: tuple[float, ...]
    higher_is_better: bool

    @property
    def improvements(self) -> tuple[float, ...]:
        """Per seed: how much better ours is (positive = better, in the measure's units)."""
        sign = 1.0 if self.higher_is_better else -1.0
        return tuple(sign * (a - b) for a, b in zip(self.ours, self.theirs))

    @property
    def n(self) -> int:
        """Seeds compared."""
        return len(self.ours)

    @property
    def mean(self) -> float:
        """Mean improvement."""
        return sum(self.improvements) / self.n

    @property
    def std(self) -> float:
        """Standard deviation of the improvements over seeds (``n - 1``; 0 for one seed)."""
        if self.n < 2:
            return 0.0
        m = self.mean
        return math.sqrt(sum((d - m) ** 2 for d in self.improvements) / (self.n - 1))

    @property
    def standard_error(self) -> float:
        """Standard error of :attr:`mean`."""
        return self.std / math.sqrt(self.n)

    @property
    def seeds_won(self) -> int:
        """Seeds on which ours is strictly better."""
        return sum(d > 0 for d in self.improvements)

    @property
    def seeds_lost(self) -> int:
        """Seeds on which ours is strictly worse."""
        return sum(d < 0 for d in self.improvements)

    @property
    def verdict(self) -> str:
        """``"wins"``, ``"loses"``, ``"tie"`` or ``"too few seeds"`` by the module's rule."""
        if self.n < MIN_SEEDS:
            return "too few seeds"
        bound = STANDARD_ERRORS * self.standard_error
        if self.mean > bound and self.seeds_won > self.n / 2:
            return "wins"
        if self.mean < -bound and self.seeds_lost > self.n / 2:
            return "loses"
        return "tie"

    def sentence(self, what: str) -> str:
        """One verdict line: the means, the paired difference and its spread, the seeds won."""
        a, b = sum(self.ours) / self.n, sum(self.theirs) / self.n
        return (
            f"{what}: {a:.4f} vs {b:.4f}; paired improvement {self.mean:+.4f} ± {self.std:.4f} "
            f"(standard error {self.standard_error:.4f}), better on {self.seeds_won} of {self.n} "
            f"seeds: **{self.verdict}**"
        )


def paired(ours: dict[int, float], theirs: dict[int, float], higher_is_better: bool) -> Paired:
    """Pair two rows' values by seed (``{seed: value}``); seeds only one row has are left out."""
    seeds = sorted(set(ours) & set(theirs))
    if not seeds:
        raise ValueError(f"no seed in common: {sorted(ours)} vs {sorted(theirs)}")
    return Paired(tuple(ours[s] for s in seeds), tuple(theirs[s] for s in seeds), higher_is_better)


__all__ = ["MIN_SEEDS", "RULE", "STANDARD_ERRORS", "Paired", "paired"]
