"""The paper's statistics of the 100-task evaluation (appendix "Statistic results"): descriptives
(N, mean, SD, SE, COV), Shapiro-Wilk on the paired differences, and the Wilcoxon signed-rank test
(W, z, p) between two algorithms on the same tasks.

The paper's tables come from JASP, which reports W as the sum of the ranks of the positive
differences (measure 1 - measure 2) and z from the normal approximation; we report the same, with
p from scipy.stats.wilcoxon.
"""

import math

import numpy as np
from scipy import stats


def descriptives(x) -> dict:
    x = np.asarray(x, np.float64)
    n = int(x.size)
    if n == 0:
        return {"N": 0, "mean": math.nan, "SD": math.nan, "SE": math.nan, "COV": math.nan}
    mean = float(x.mean())
    sd = float(x.std(ddof=1)) if n > 1 else 0.0
    return {"N": n, "mean": mean, "SD": sd, "SE": sd / math.sqrt(n), "COV": sd / mean if mean else math.nan}


def wilcoxon_signed_rank(first, second) -> dict:
    """Paired test of first - second: W (sum of positive ranks), z, two-sided p. Zero differences
    are dropped (Wilcoxon's convention, scipy's zero_method="wilcox"); ties share mean ranks."""
    d = np.asarray(first, np.float64) - np.asarray(second, np.float64)
    d = d[d != 0]
    n = int(d.size)
    if n == 0:
        return {"n": 0, "W": math.nan, "z": math.nan, "p": math.nan}
    ranks = stats.rankdata(np.abs(d))
    w_plus = float(ranks[d > 0].sum())
    _, counts = np.unique(np.abs(d), return_counts=True)
    variance = n * (n + 1) * (2 * n + 1) / 24 - (counts**3 - counts).sum() / 48
    z = (w_plus - n * (n + 1) / 4) / math.sqrt(variance) if variance > 0 else math.nan
    p = float(stats.wilcoxon(first, second, zero_method="wilcox", correction=False, method="approx").pvalue)
    return {"n": n, "W": w_plus, "z": float(z), "p": p}


def shapiro_wilk(first, second) -> dict:
    """Normality of the paired differences (the paper's check before choosing Wilcoxon)."""
    d = np.asarray(first, np.float64) - np.asarray(second, np.float64)
    if d.size < 3 or np.all(d == d[0]):
        return {"W": math.nan, "p": math.nan}
    result = stats.shapiro(d)
    return {"W": float(result.statistic), "p": float(result.pvalue)}


def paired(per_task_a: dict, per_task_b: dict, key: str) -> tuple:
    """The values of `key` on the tasks both solved, in task order (a failed task has no
    completion time or energy), as (a, b)."""
    both = (np.asarray(per_task_a["success"]) > 0) & (np.asarray(per_task_b["success"]) > 0)
    return np.asarray(per_task_a[key], np.float64)[both], np.asarray(per_task_b[key], np.float64)[both]
