"""Running statistics of the control-loop period in constant memory.

A session may run for hours at up to 1 kHz; keeping every period (as cadel did) grows
by about 32 bytes a period.  :class:`PeriodStats` keeps the count, mean, minimum and
maximum exactly and the quantiles from a log-spaced histogram (bins 0.5 % wide from
10 us to 100 s), so the median and p99 are exact to within 0.5 %.
"""

from __future__ import annotations

import math

import numpy as np

#: Histogram range [s] and bins per decade (ratio 10**(1/460) ~ 1.005 per bin).
LOW_S, HIGH_S, BINS_PER_DECADE = 1e-5, 1e2, 460


class PeriodStats:
    """Count, mean, min, max and histogram quantiles of loop periods [s]."""

    def __init__(self) -> None:
        n = int(round(math.log10(HIGH_S / LOW_S) * BINS_PER_DECADE))
        self._hist = np.zeros(n + 2, dtype=np.int64)  # [under, bins..., over]
        self.count = 0
        self._sum = 0.0
        self.min_s = math.inf
        self.max_s = 0.0
        self._recent = 0.0  # exponentially weighted mean (about the last 100 periods)

    def add(self, period_s: float) -> None:
        """Record one period [s] (non-finite or negative values are ignored)."""
        if not (math.isfinite(period_s) and period_s >= 0):
            return
        self.count += 1
        self._sum += period_s
        self.min_s = min(self.min_s, period_s)
        self.max_s = max(self.max_s, period_s)
        self._recent = period_s if self.count == 1 else 0.99 * self._recent + 0.01 * period_s
        if period_s < LOW_S:
            self._hist[0] += 1
        elif period_s >= HIGH_S:
            self._hist[-1] += 1
        else:
            k = int(math.log10(period_s / LOW_S) * BINS_PER_DECADE)
            self._hist[1 + min(k, len(self._hist) - 3)] += 1

    @property
    def mean_s(self) -> float:
        return self._sum / self.count if self.count else math.nan

    @property
    def recent_rate_hz(self) -> float:
        """Loop rate over about the last 100 periods [Hz]."""
        return 1.0 / self._recent if self._recent > 0 else math.nan

    def quantile(self, q: float) -> float:
        """The ``q`` quantile (0..1) [s], the geometric centre of its bin."""
        if not self.count:
            return math.nan
        target = q * (self.count - 1)
        cum = np.cumsum(self._hist)
        k = int(np.searchsorted(cum, target + 1))
        if k == 0:
            return self.min_s
        if k >= len(self._hist) - 1:
            return self.max_s
        centre = LOW_S * 10 ** ((k - 1 + 0.5) / BINS_PER_DECADE)
        return min(max(centre, self.min_s), self.max_s)

    def summary(self) -> dict[str, float | None]:
        """The session summary's loop figures (None where nothing was measured)."""
        if not self.count:
            return {
                "loop_period_median_s": None,
                "loop_period_p99_s": None,
                "loop_period_max_s": None,
                "loop_rate_hz": None,
            }
        return {
            "loop_period_median_s": self.quantile(0.5),
            "loop_period_p99_s": self.quantile(0.99),
            "loop_period_max_s": self.max_s,
            "loop_rate_hz": 1.0 / self.mean_s if self.mean_s > 0 else None,
        }
