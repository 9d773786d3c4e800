"""The failures ici raises on purpose, by kind, so that callers can tell them apart.

Every one is a ``ValueError`` (the public contract: bad input or unsolvable
data raise ValueError), but a caller that counts rejections catches these and
only these: a ``ValueError`` from anywhere else (numpy, a bug in ici) is a
programming error and must surface as one, not be counted as "no solution".

* :class:`InvalidInput` - the caller's data or options are malformed: shapes,
  NaN, duplicates, unknown option names, too few points for the unknowns.
* :class:`Degenerate` - the input is well formed but its geometry cannot
  determine the answer: coplanar or collinear landmarks, critical motions,
  constraints that vanish, rank-deficient systems.
* :class:`NoSolution` - the problem is well posed but the solver found no
  acceptable answer: no start converged, no consensus set, or the fit gives a
  result no real camera has.
* :class:`Refuted` - the data contradict an assumption of the model, e.g.
  constant intrinsics when the camera zoomed: an answer under it would be wrong.
"""

from __future__ import annotations


class IciError(ValueError):
    """Base of every failure ici raises on purpose; ``kind`` names it in counters and diagnostics."""

    kind = 'error'


class InvalidInput(IciError):
    """Malformed input: shapes, non-finite values, duplicates, unknown options, too few measurements."""

    kind = 'invalid_input'


class Degenerate(IciError):
    """Well-formed input whose geometry cannot determine the answer (critical configuration)."""

    kind = 'degenerate'


class NoSolution(IciError):
    """A well-posed problem for which the solver found no acceptable answer."""

    kind = 'no_solution'


class Refuted(IciError):
    """The data contradict an assumption of the model (constant intrinsics, ...)."""

    kind = 'refuted'


__all__ = ['Degenerate', 'IciError', 'InvalidInput', 'NoSolution', 'Refuted']
