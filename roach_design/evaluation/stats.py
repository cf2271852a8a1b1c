"""Interval estimates for success rates."""

from __future__ import annotations

import math

Z95 = 1.959964  # the normal quantile of every 95% interval here


def se_of(ci95: list[float], z: float = Z95) -> float:
    """The standard error behind a normal interval ``estimate -+ z se`` (a paired difference's)."""
    return (ci95[1] - ci95[0]) / (2 * z)


def wilson_interval(successes: float, n: float, z: float = Z95) -> tuple[float, float]:
    """95% Wilson score interval: sensible at 0 and n, unlike the normal approximation.

    Counts may be fractional: ``clustered_wilson_interval`` passes effective ones.
    """
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def clustered_wilson_interval(successes: list[int], trials: list[int],
                              z: float = Z95) -> tuple[float, float]:
    """Wilson interval for a proportion pooled over clusters, such as the exits of one state
    counted over episodes: one episode can leave a state several times, and its exits are
    not independent trials. The counts are shrunk by the design effect (Kish 1965), the
    cluster-robust variance of the ratio over the binomial one, never below 1, and Wilson's
    interval is taken at that effective sample size (Korn & Graubard 1998). With every
    cluster holding one trial it is ``wilson_interval``.
    """
    if len(successes) != len(trials) or any(not 0 <= s <= t for s, t in zip(successes, trials, strict=True)):
        raise ValueError("each cluster needs 0 <= successes <= trials")
    k, m = sum(successes), sum(trials)
    clusters = sum(t > 0 for t in trials)
    if m == 0 or clusters < 2 or k in (0, m):
        return wilson_interval(k, m, z)
    p = k / m
    # the sandwich (linearisation) variance of the ratio, without the small-sample factor
    # n/(n-1), so that one trial per cluster gives back the binomial variance exactly
    robust = sum((s - p * t) ** 2 for s, t in zip(successes, trials, strict=True)) / m**2
    deff = max(1.0, robust / (p * (1 - p) / m))
    return wilson_interval(k / deff, m / deff, z)


def paired_difference(a: list[bool], b: list[bool], z: float = Z95) -> dict[str, float | list[float]]:
    """Success of ``a`` minus ``b`` on the same episodes (same seeds, same order).

    The interval is the normal one for a difference of paired proportions, with the
    variance from the discordant pairs; ``mcnemar_p`` is McNemar's exact test (a binomial
    test on the discordant pairs), the check a skeptical reader applies first.
    """
    from scipy.stats import binomtest

    if len(a) != len(b) or not a:
        raise ValueError("paired outcomes need the same, non-zero number of episodes")
    n = len(a)
    n10 = sum(bool(x) and not bool(y) for x, y in zip(a, b, strict=True))
    n01 = sum(bool(y) and not bool(x) for x, y in zip(a, b, strict=True))
    diff = (n10 - n01) / n
    se = max(n10 + n01 - (n10 - n01) ** 2 / n, 0.0) ** 0.5 / n
    p = binomtest(n10, n10 + n01, 0.5).pvalue if n10 + n01 else 1.0
    return {"difference": diff, "ci95": [diff - z * se, diff + z * se], "mcnemar_p": float(p),
            "a_only": n10, "b_only": n01, "episodes": n}


def mean_over_draws(values: list[float], within_se: list[float] | None = None,
                    ) -> dict[str, float | int | list[float] | None]:
    """The mean of independent repetitions with Student's t 95% interval over them, and the two-sided
    p that the mean is 0. Each repetition is a whole draw (its own seeds for everything that is
    random), so their spread holds every source of noise the draws vary: an interval inside one
    draw holds only what that draw resampled (a panel run's episodes, not its fine-tune seed).

    ``within_se``: each draw's standard error over its own episodes, where known. A draw's value
    varies at least that much, so the spread the interval uses is never below their root mean
    square (``within_sd``): a few draws that happen to lie close together (their sample sd has
    k - 1 degrees of freedom) do not make an interval narrower than the episodes allow. It is
    the floor the modified Hartung-Knapp interval of random-effects meta-analysis puts on its
    variance (Roever, Knapp & Friede 2015, BMC Med. Res. Methodol. 15:99), the draws weighted equally."""
    from scipy.stats import t

    if len(values) < 2:
        raise ValueError("an interval over draws needs at least two draws")
    k = len(values)
    if within_se is not None and len(within_se) != k:
        raise ValueError("one within-draw standard error a draw")
    mean = math.fsum(values) / k
    sd = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (k - 1))
    within = math.sqrt(math.fsum(s * s for s in within_se) / k) if within_se is not None else None
    out = {"mean": mean, "sd": sd, "within_sd": within, "draws": k}
    spread = max(sd, within or 0.0)
    if math.isclose(min(values), max(values), rel_tol=1e-9, abs_tol=1e-12) and not within:
        # draws that agree (to the rounding of their sums) show no spread, not certainty: every draw
        # exactly 0 is no difference; any other agreement (a few episodes of a rare outcome in each)
        # leaves the t interval undefined, and reading it as a zero-width one would call one episode
        # a draw a result
        zero = max(abs(v) for v in values) == 0
        return {**out, "ci95": [mean, mean] if zero else None, "p": 1.0 if zero else None}
    half = float(t.ppf(0.975, k - 1)) * spread / math.sqrt(k)
    p = float(2 * t.sf(abs(mean) / (spread / math.sqrt(k)), k - 1))
    return {**out, "ci95": [mean - half, mean + half], "p": p}


def holm_adjust(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjustment (Holm 1979), in the input's order: a study confirms several
    searched designs against one baseline and its result is whichever came out best, so each
    comparison is one of a family; at an adjusted p below 0.05 the chance that any of them is
    called different by luck stays below 5%. One comparison is left as it is."""
    order = sorted(range(len(pvalues)), key=lambda i: pvalues[i])
    adjusted, running = [0.0] * len(pvalues), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(pvalues) - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted


def verdict(ci95: list[float] | tuple[float, float], mcnemar_p: float, alpha: float = 0.05) -> str:
    """"better", "worse" or "not distinguishable": a paired difference counts only when its
    interval excludes 0 and McNemar's exact test agrees; on a handful of discordant pairs the
    normal interval can exclude 0 while the exact test does not (5 of 5: p = 0.06)."""
    if mcnemar_p < alpha and ci95[0] > 0:
        return "better"
    if mcnemar_p < alpha and ci95[1] < 0:
        return "worse"
    return "not distinguishable"
