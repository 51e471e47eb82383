"""Exact zero-order-hold discretisation of the per-axis triple integrator (paper eq. 6-10).

Per axis the state is ``[p, v, a]`` (m, m/s, m/s^2) and the input is the jerk ``j`` (m/s^3), held
constant over each sampling interval of length ``h`` (s)::

    A = [[0, 1, 0], [0, 0, 1], [0, 0, 0]],   B = [0, 0, 1]^T
    A_d = exp(A h) = [[1, h, h^2/2], [0, 1, h], [0, 0, 1]]
    B_d = int_0^h exp(A s) ds B = [h^3/6, h^2/2, h]^T

In *step-normalised* units (tau = t/h, v~ = v h, a~ = a h^2, j~ = j h^3, see
``indi-mpc-notes.md`` §2) the same maps become the h-free constants returned by
:func:`step_normalised_matrices`; the QP in :mod:`companion.mpc.qp` is written in those units.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def discretize(h_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation of one triple-integrator axis.

    Parameters
    ----------
    h_s : float
        Sampling time in seconds, finite and > 0.

    Returns
    -------
    Ad : ndarray, shape (3, 3)
        State transition ``exp(A h)``.
    Bd : ndarray, shape (3, 1)
        Input map ``int_0^h exp(A s) ds B``.

    Raises
    ------
    ValueError
        If ``h_s`` is not finite and positive.
    """
    h = float(h_s)
    if not (np.isfinite(h) and h > 0.0):
        raise ValueError(f"sampling time must be finite and > 0 s, got {h_s!r}")
    ad = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    bd = np.array([[h ** 3 / 6.0], [0.5 * h * h], [h]])
    return ad, bd


def step_normalised_matrices() -> tuple[FloatArray, FloatArray]:
    """ZOH matrices in step-normalised units (h = 1): ``discretize(1.0)``.

    Returns
    -------
    Ad : ndarray, shape (3, 3)
    Bd : ndarray, shape (3, 1)
    """
    return discretize(1.0)


def zoh_state(p: FloatArray, v: FloatArray, a: FloatArray, j: FloatArray,
              tau_s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Evaluate the ZOH-jerk polynomial ``tau_s`` seconds after a knot (broadcasting).

    Parameters
    ----------
    p, v, a : ndarray
        Position (m), velocity (m/s), acceleration (m/s^2) at the knot.
    j : ndarray
        Jerk (m/s^3) held over the interval.
    tau_s : float or ndarray
        Time since the knot, s.

    Returns
    -------
    (p, v, a) : tuple of ndarray
        State at ``tau_s``, same broadcast shape.
    """
    t = tau_s
    if type(t) is float and _is_vec3(p) and _is_vec3(v) and _is_vec3(a) and _is_vec3(j):
        # the planner samples one knot at a time (100 Hz): the same IEEE operations per element in
        # Python floats, then one array each, cost a third of ten 3-element ufunc calls
        t2, t3 = t * t / 2.0, t ** 3 / 6.0
        p0, p1, p2 = p.tolist()
        v0, v1, v2 = v.tolist()
        a0, a1, a2 = a.tolist()
        j0, j1, j2 = j.tolist()
        return (np.array([p0 + v0 * t + a0 * t2 + j0 * t3, p1 + v1 * t + a1 * t2 + j1 * t3,
                          p2 + v2 * t + a2 * t2 + j2 * t3]),
                np.array([v0 + a0 * t + j0 * t2, v1 + a1 * t + j1 * t2, v2 + a2 * t + j2 * t2]),
                np.array([a0 + j0 * t, a1 + j1 * t, a2 + j2 * t]))
    return (p + v * t + a * (t * t / 2.0) + j * (t ** 3 / 6.0),
            v + a * t + j * (t * t / 2.0),
            a + j * t)


def _is_vec3(x: object) -> bool:
    return type(x) is np.ndarray and x.shape == (3,) and x.dtype == np.float64
