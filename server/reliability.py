"""Agreement statistics of a study's judgements, written out here (no dependency).

Krippendorff's alpha for nominal data (Krippendorff 2004, *Content Analysis*, ch. 11; Hayes &
Krippendorff 2007). A *unit* is one pair of w (unordered); its *values* are the answers of the
participants who judged it, one per participant, as what they say of the two w ("w1", "w2" of
the unit's own order, or "equal"). Units with fewer than two values are not pairable and count
for nothing. From the coincidence matrix

    o[c][k] = sum over units u of (number of ordered pairs of values (c, k) in u) / (m_u - 1)

with n_c = sum_k o[c][k] and n = sum_c n_c,

    alpha = 1 - (n - 1) * sum_{c != k} o[c][k] / sum_{c != k} n_c * n_k.

alpha is 1 for perfect agreement, 0 for agreement at chance, below 0 for systematic
disagreement; it is undefined (None) when fewer than two values are pairable or every value is
the same (no expected disagreement).

Its 95% interval is a percentile bootstrap over units (units drawn with replacement, 1000
times, seeded): the participants' answers within a unit stay together.
"""
from __future__ import annotations

from collections import Counter
from itertools import permutations

import numpy as np


def krippendorff_alpha_nominal(units: list[list]) -> float | None:
    """alpha of ``units``, each the list of values given to one unit (any hashable values)."""
    o: Counter = Counter()
    for values in units:
        m = len(values)
        if m < 2:
            continue
        for c, k in permutations(values, 2):  # ordered pairs of distinct positions
            o[(c, k)] += 1.0 / (m - 1)
    n_c: Counter = Counter()
    for (c, _k), x in o.items():
        n_c[c] += x
    n = sum(n_c.values())
    if n < 2:
        return None
    observed = sum(x for (c, k), x in o.items() if c != k)
    expected = sum(n_c[c] * n_c[k] for c in n_c for k in n_c if c != k)
    if expected == 0:
        return None
    return 1.0 - (n - 1) * observed / expected


def alpha_with_ci(units: list[list], n_boot: int = 1000, seed: int = 0, level: float = 0.95) -> dict:
    """alpha, the number of pairable units and values, and a percentile bootstrap interval."""
    pairable = [u for u in units if len(u) >= 2]
    alpha = krippendorff_alpha_nominal(pairable)
    out = {"statistic": "Krippendorff's alpha (nominal)", "alpha": alpha, "units": len(pairable),
           "values": sum(len(u) for u in pairable), "ci95": None}
    if alpha is None or len(pairable) < 2:
        return out
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(n_boot):
        a = krippendorff_alpha_nominal([pairable[i] for i in rng.integers(len(pairable), size=len(pairable))])
        if a is not None:
            boots.append(a)
    if boots:
        lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
        out["ci95"] = [float(lo), float(hi)]
    return out
