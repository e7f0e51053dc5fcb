"""The statistics over seeds, from the field's libraries: rliable for the mean and the
interquartile mean (IQM) with stratified-bootstrap intervals and for the probability of
improvement, scipy.stats for the t-interval of a paired difference.

Every bootstrap reseeds the generators it draws from (rliable draws from NumPy's global one as
well as from the RandomState it is given), so a figure depends on its data alone, not on what was
computed before it, and a render is the same every time."""

import functools
import warnings

CONFIDENCE = 0.95
REPS = 2000  # bootstrap resamples of each interval
SEED = 49

try:
    import numpy as np
    import scipy.stats
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rliable import library as rly
        from rliable import metrics as rly_metrics
except ModuleNotFoundError as e:
    raise SystemExit(f"results-page: {e.name} is not installed in this Python; run the builder with the set-up's "
                     "Python (scripts/requirements.txt pins rliable and scipy: . scripts/setup.sh, or "
                     "AERL_PYTHON=<venv>/bin/python)") from None


def _state():
    np.random.seed(SEED)
    return np.random.RandomState(SEED)


@functools.lru_cache(maxsize=None)
def _iqm_of_sorted(values):
    return float(rly_metrics.aggregate_iqm(np.array(values)))


def _mean_and_iqm(scores):
    """rliable's mean and IQM of a (runs x 1) score matrix. The IQM of a resample depends only on
    its sorted values, so it is cached on them: a few seeds make few distinct resamples."""
    return np.array([rly_metrics.aggregate_mean(scores), _iqm_of_sorted(tuple(sorted(scores.ravel())))])


@functools.lru_cache(maxsize=None)
def mean_iqm(values):
    """(mean, (lo, hi), iqm, (lo, hi)) of a tuple of per-seed scores: stratified-bootstrap
    percentile intervals over seeds at CONFIDENCE; None for no scores."""
    if not values:
        return None
    scores = np.array(values, dtype=float).reshape(-1, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        point, interval = rly.get_interval_estimates({"x": scores}, _mean_and_iqm, reps=REPS,
                                                     confidence_interval_size=CONFIDENCE, random_state=_state())
    (mean, iqm), ci = point["x"], interval["x"]
    return float(mean), (float(ci[0][0]), float(ci[1][0])), float(iqm), (float(ci[0][1]), float(ci[1][1]))


@functools.lru_cache(maxsize=None)
def paired_difference(x, y):
    """(mean of x - y, lo, hi) over paired seeds: the t-interval of the mean difference at
    CONFIDENCE (scipy.stats.ttest_rel); None under two pairs."""
    if len(x) != len(y):
        raise ValueError("a paired difference needs as many scores on both sides")
    if len(x) < 2:
        return None
    d = [a - b for a, b in zip(x, y)]
    if max(d) == min(d):
        return (d[0], d[0], d[0])
    ci = scipy.stats.ttest_rel(x, y).confidence_interval(CONFIDENCE)
    return (sum(d) / len(d), float(ci.low), float(ci.high))


@functools.lru_cache(maxsize=None)
def probability_of_improvement(x, y):
    """(P(X > Y), lo, hi): rliable's probability that a run of x beats a run of y, with its
    stratified-bootstrap interval (each side resampled on its own); None without scores."""
    if not x or not y:
        return None
    xs, ys = np.array(x, dtype=float).reshape(-1, 1), np.array(y, dtype=float).reshape(-1, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        point, interval = rly.get_interval_estimates(
            {"p": [xs, ys]}, lambda a, b: np.array([rly_metrics.probability_of_improvement(a, b)]),
            reps=REPS, confidence_interval_size=CONFIDENCE, random_state=_state())
    return float(point["p"][0]), float(interval["p"][0][0]), float(interval["p"][1][0])


def versions():
    """The libraries' versions, as the pages name them."""
    import importlib.metadata as md
    return {name: md.version(name) for name in ("rliable", "scipy", "numpy")}
