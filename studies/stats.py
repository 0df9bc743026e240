"""Small, exact statistics for outcome rates: Wilson intervals and McNemar's exact test.

scipy.stats is imported when a statistic is computed, not with this module: every study
module imports it, and the command line imports every study module to build its parser.
"""

from __future__ import annotations

import math


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (0, 1 for n = 0)."""
    if n == 0:
        return 0.0, 1.0
    from scipy.stats import norm

    z = norm.ppf(0.5 + confidence / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(a: list[bool], b: list[bool]) -> dict[str, float]:
    """Exact McNemar test of paired binary outcomes (same environments).

    Only the discordant pairs count: n01 (a false, b true) and n10 (a true, b false);
    under H0 each discordant pair is a fair coin.  Returns n01, n10 and the two-sided p.
    """
    if len(a) != len(b):
        raise ValueError("paired outcomes must have the same length")
    from scipy.stats import binomtest

    n10 = sum(x and not y for x, y in zip(a, b, strict=True))
    n01 = sum(y and not x for x, y in zip(a, b, strict=True))
    p = 1.0 if n01 + n10 == 0 else binomtest(n10, n01 + n10, 0.5).pvalue
    return {"n10": n10, "n01": n01, "p": float(p)}


def paired_failures(ref: dict, cell: dict) -> dict:
    """Two cells' failures on the environments both ran ({env: record} each, a record's
    ``collided``): the counts, the discordant pairs and McNemar's exact p."""
    envs = sorted(set(ref) & set(cell))
    t = mcnemar_exact([ref[e]["collided"] for e in envs], [cell[e]["collided"] for e in envs])
    return {"envs": len(envs), "ref_failures": sum(ref[e]["collided"] for e in envs),
            "failures": sum(cell[e]["collided"] for e in envs), "only_ref_failed": t["n10"],
            "only_cell_failed": t["n01"], "p_mcnemar": t["p"]}
