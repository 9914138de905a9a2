"""The thesis's decision rule (eq. 6.4) over Q values, for trees and networks alike.

    c* = argmax_{c in C} Q(F_H, c)   subject to   Q(F_H, 'NaN') < eps   and   Q(F_H, c*) > 0;
    otherwise do not drive forward. While Q(F_H, 'NaN') >= eps the arm explores.
"""
from __future__ import annotations

import numpy as np

from jaxtrav.config import EPS
from jaxtrav.env.traverse import STOP


def decide(q_configs: np.ndarray, q_nan: np.ndarray, eps: float = EPS):
    """q_configs [..., 4] (I, V, L, U), q_nan [...] -> (action [...] in 0..3 or STOP, probe [...] bool).

    ``probe`` is True where the terrain ahead is too unknown to decide (q_nan >= eps); then the action is
    STOP and the arm should probe. Where q_nan < eps but no configuration has Q > 0, the action is STOP and
    probing will not help. Ties between configurations go to the first in I, V, L, U order.
    """
    q_configs = np.asarray(q_configs, np.float64)
    q_nan = np.asarray(q_nan, np.float64)
    best = np.argmax(q_configs, axis=-1)
    q_best = np.take_along_axis(q_configs, best[..., None], axis=-1)[..., 0]
    informed = q_nan < eps
    drive = informed & (q_best > 0)
    return np.where(drive, best, STOP), ~informed
