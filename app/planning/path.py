"""The path protocol every interpolation method implements and the time-parameterizer consumes.

A path is a geometric curve in joint space q(s), s ∈ [0, s_end], with no notion of time
(toppra's path interface). ``path(s, order)`` returns the ``order``-th derivative d^k q / ds^k.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike


@runtime_checkable
class Path(Protocol):
    """Joint-space path.

    s_end : float
        Parameter range is [0, s_end].
    breakpoints : ndarray, shape (m,)
        Increasing parameters of the segment joints, including 0 and s_end. Between two
        breakpoints q(s) is smooth (a polynomial); at a breakpoint some derivative may jump.
        Time-parameterizers align their grid to them.
    rest_points : ndarray, shape (r,)
        Parameters (subset of breakpoints, excluding 0 and s_end) where q'(s) is discontinuous
        (e.g. polyline corners): the motion must come to rest there.
    """

    s_end: float
    breakpoints: np.ndarray
    rest_points: np.ndarray

    def __call__(self, s: ArrayLike, order: int = 0) -> np.ndarray:
        """Evaluate.

        s : array_like, shape (n,), values in [0, s_end]
        returns : ndarray, shape (n, dof), [mm, mm, mm, deg] per unit of s^order
        """
        ...
