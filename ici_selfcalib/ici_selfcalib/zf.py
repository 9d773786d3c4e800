"""Classical Kruppa equations, as in Zeller-Faugeras (the paper's ZF baseline, Sec. 4.2 and 7.1).

F K F^T = gamma [e']x K [e']x^T (Eq. 20); ZF keeps the two constraints of the
top row of Eq. 21, X11 / Y11 = X12 / Y12 = X22 / Y22 with X = F K F^T and
Y = [e']x K [e']x^T. When a translation lies along the x axis, F and [e']x both
have a zero first row, all of X11, X12, Y11, Y12 vanish and these constraints
are 0 / 0: the singular case of Table 2, which the simplified equations avoid.
"""

from __future__ import annotations

import numpy as np

from ici_geometry.rotations import hat
from ici_selfcalib.kruppa import RatioConstraints, bilinear_form

ZF_ENTRIES = ((0, 0), (0, 1), (1, 1))  # X11 / Y11 = X12 / Y12 = X22 / Y22
ZF_DIFFERENCES = np.array([[1.0, -1.0, 0.0], [1.0, 0.0, -1.0]])


def classical_kruppa(fundamentals) -> RatioConstraints:
    """The two ZF constraints per F: X_ab = F_a' K F_b and Y_ab = [e']x_a' K [e']x_b are linear in K."""
    Fs = np.array([np.asarray(F, float) for F in fundamentals])
    crosses = np.array([hat(np.linalg.svd(F)[0][:, 2]) for F in Fs])  # [e']x, F^T e' = 0
    numerators = np.stack([bilinear_form(Fs[:, a], Fs[:, b]) for a, b in ZF_ENTRIES], axis=1)
    denominators = np.stack([bilinear_form(crosses[:, a], crosses[:, b]) for a, b in ZF_ENTRIES], axis=1)
    return RatioConstraints(numerators, denominators, ZF_DIFFERENCES)
