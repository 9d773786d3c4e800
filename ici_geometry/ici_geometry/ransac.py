"""Robust estimation: RANSAC with MSAC scoring and local optimisation over an estimator protocol.

The loop knows nothing of cameras. An :class:`Estimator` says how many data
a minimal sample has, turns a sample into model hypotheses (its minimal
solver), gives each datum's error under a model and refines a model on an
inlier set, as in PoseLib's ``ransac_impl.h`` and COLMAP's
``RANSAC<Estimator>``. Every solver of the project plugs in the same way.

* Scoring is MSAC (Torr and Zisserman): sum of min(e, threshold)^2, so among
  hypotheses with the same consensus the better fitting one wins.
* Stopping: after k samples the chance of having missed every all-inlier
  sample is (1 - p)^k, with p = prod_{i<s} (I - i) / (N - i) the chance that
  s data drawn *without replacement* are all inliers (I of N). Sampling runs
  until that is below 1 - confidence, within [min_iterations,
  max_iterations].
* Local optimisation (LO-RANSAC, Chum et al.): a new best hypothesis whose
  consensus could be accepted is refined on its inliers at once; a refined
  model explains more of the true inliers than a noisy minimal sample, so
  the stopping count it implies is reached sooner.
* Samples are drawn from uniforms in [0, 1) by a partial Fisher-Yates
  shuffle (:func:`sample_indices`). The uniforms come from a numpy
  Generator in one fixed order, so a compiled loop given the same uniforms
  draws the same samples and the two can be compared.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import Degenerate, InvalidInput, NoSolution

Model = TypeVar('Model')
FIRST_DRAW = 128  # samples drawn before the rest are needed: most problems stop well before


@dataclass(frozen=True)
class RansacOptions:
    """How hard to look. ``threshold`` is in the estimator's error unit (pixels for poses).

    ``min_inlier_ratio``: the caller refuses a smaller consensus, so sampling stops once a
    consensus this large would have been found with ``confidence`` (random data would
    otherwise cost ``max_iterations`` samples).
    """

    threshold: float
    confidence: float = 0.999
    min_iterations: int = 0
    max_iterations: int = 5000
    min_inlier_ratio: float = 0.0
    local_optimization: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold) and self.threshold > 0):
            raise InvalidInput(f'RANSAC threshold must be positive and finite, got {self.threshold}')
        if not 0.0 < self.confidence < 1.0:
            raise InvalidInput(f'RANSAC confidence must be in (0, 1), got {self.confidence}')
        if not 0 <= self.min_iterations <= self.max_iterations:
            raise InvalidInput(f'need 0 <= min_iterations <= max_iterations, got {self.min_iterations}, {self.max_iterations}')
        if self.max_iterations < 1:
            raise InvalidInput(f'max_iterations must be at least 1, got {self.max_iterations}')
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise InvalidInput(f'min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio}')

    def iteration_cap(self, data: int, sample_size: int) -> int:
        """At most this many samples: ``max_iterations``, or fewer if ``min_inlier_ratio`` bounds the search."""
        if self.min_inlier_ratio <= 0.0:
            return self.max_iterations
        inliers = math.ceil(self.min_inlier_ratio * data)
        needed = required_iterations(inliers, data, sample_size, self.confidence)
        return max(self.min_iterations, min(self.max_iterations, needed))


@dataclass(frozen=True)
class RansacStats:
    iterations: int  # samples drawn
    inliers: int  # of the returned model
    inlier_ratio: float
    refinements: int  # local optimisations run
    degenerate_samples: int  # samples the minimal solver refused
    hypotheses: int  # models scored
    score: float  # MSAC score of the returned model


@dataclass(frozen=True)
class RansacResult(Generic[Model]):
    model: Model
    inliers: NDArray[np.bool_]  # error below the threshold under ``model``
    refined_on: NDArray[np.bool_] | None  # the set ``model`` was refined on, or None for a minimal-sample model
    stats: RansacStats


class Estimator(Protocol[Model]):
    """What RANSAC needs of a problem. Raise :class:`Degenerate` from ``generate`` for a degenerate sample."""

    sample_size: int
    data: int  # N: how many data there are

    def generate(self, sample: NDArray[np.intp]) -> Sequence[Model]: ...

    def errors(self, model: Model) -> NDArray[np.float64]: ...  # (N,), inf where the model cannot explain a datum

    def refine(self, model: Model, inliers: NDArray[np.bool_]) -> Model | None: ...  # None: the refinement failed


def required_iterations(inliers: int, data: int, sample_size: int, confidence: float) -> int:
    """Samples to draw one all-inlier sample (without replacement) with ``confidence``."""
    if inliers >= data:
        return 1
    p = 1.0
    for i in range(sample_size):
        p *= max(inliers - i, 0) / (data - i)
    if p <= 0.0:
        return 2**31 - 1
    if p >= 1.0:
        return 1
    return max(1, math.ceil(math.log(1.0 - confidence) / math.log1p(-p)))


def sample_indices(uniform: NDArray[np.float64], data: int) -> NDArray[np.intp]:
    """s distinct indices in [0, data) from s uniforms, by a partial Fisher-Yates shuffle."""
    pool = list(range(data))
    chosen = np.empty(len(uniform), dtype=np.intp)
    for j, u in enumerate(uniform):
        pick = j + min(int(u * (data - j)), data - j - 1)
        pool[j], pool[pick] = pool[pick], pool[j]
        chosen[j] = pool[j]
    return chosen


def draw_uniforms(rng: np.random.Generator, cap: int, sample_size: int, first: bool) -> NDArray[np.float64]:
    """The uniforms of the first ``FIRST_DRAW`` samples (``first``) or of the rest up to ``cap``."""
    if first:
        return rng.random((min(cap, FIRST_DRAW), sample_size))
    return rng.random((max(cap - FIRST_DRAW, 0), sample_size))


def msac_score(errors: NDArray[np.float64], threshold: float) -> float:
    return float(np.sum(np.minimum(errors, threshold) ** 2))


def ransac(estimator: Estimator[Model], options: RansacOptions, rng: np.random.Generator) -> RansacResult[Model]:
    """The best model by MSAC score, its inliers and how the search went.

    Raises :class:`InvalidInput` when there are no more data than a sample and
    :class:`NoSolution` when no hypothesis explains more than a sample's worth.
    """
    n, s = estimator.data, estimator.sample_size
    if n <= s:
        raise InvalidInput(f'RANSAC needs more data than the {s} of a minimal sample, got {n}')
    threshold = options.threshold
    cap = options.iteration_cap(n, s)
    uniforms = draw_uniforms(rng, cap, s, first=True)
    accept_ratio = max(options.min_inlier_ratio, 0.1)  # below this a consensus is not worth refining
    best_score, best_model, best_inliers, refined_on = math.inf, None, None, None
    needed = cap
    iteration = refinements = degenerate = hypotheses = 0
    while iteration < max(min(needed, cap), options.min_iterations):
        if iteration == len(uniforms):
            uniforms = np.vstack([uniforms, draw_uniforms(rng, cap, s, first=False)])
        sample = sample_indices(uniforms[iteration], n)
        iteration += 1
        try:
            models = estimator.generate(sample)
        except Degenerate:
            degenerate += 1
            continue
        for model in models:
            hypotheses += 1
            errors = estimator.errors(model)
            if (score := msac_score(errors, threshold)) >= best_score:
                continue
            best_score, best_model, best_inliers, refined_on = score, model, errors < threshold, None
            if options.local_optimization and best_inliers.sum() > s and best_inliers.mean() >= accept_ratio:
                refinements += 1
                refined = estimator.refine(model, best_inliers)
                if refined is not None:
                    errors = estimator.errors(refined)
                    if (score := msac_score(errors, threshold)) < best_score:
                        refined_on = best_inliers
                        best_score, best_model, best_inliers = score, refined, errors < threshold
            needed = required_iterations(int(best_inliers.sum()), n, s, options.confidence)
    if best_inliers is None or best_inliers.sum() <= s:
        raise NoSolution(f'RANSAC found no consistent set of more than {s} data in {iteration} samples')
    count = int(best_inliers.sum())
    stats = RansacStats(iteration, count, count / n, refinements, degenerate, hypotheses, best_score)
    return RansacResult(best_model, best_inliers, refined_on, stats)
