"""The path protocol every interpolation method implements and the time-parameterizer consumes,
and the array types of the planning core.

A path is a geometric curve in joint space q(s), s ∈ [0, s_end], with no notion of time
(toppra's path interface). ``path(s, order)`` returns the ``order``-th derivative d^k q / ds^k.
"""
from __future__ import annotations

from typing import Any, Protocol, TypeAlias, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: float64 arrays: positions, limits, grids, samples (the core's numbers)
FloatArray: TypeAlias = NDArray[np.float64]
#: integer arrays of any width: pulses (int64), indices (intp), phase and layer labels (int8, int16)
IntArray: TypeAlias = NDArray[np.signedinteger[Any]]
#: boolean masks
BoolArray: TypeAlias = NDArray[np.bool_]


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

    @property
    def s_end(self) -> float: ...

    @property
    def breakpoints(self) -> FloatArray: ...

    @property
    def rest_points(self) -> FloatArray: ...

    def __call__(self, s: ArrayLike, order: int = 0) -> FloatArray:
        """Evaluate.

        s : array_like, shape (n,), values in [0, s_end]
        returns : ndarray, shape (n, dof), [mm, mm, mm, deg] per unit of s^order
        """
        ...
