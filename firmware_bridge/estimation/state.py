"""Names of the nine error states of the indirect Kalman filter.

The order is the design note's (``docs: ikf-model.md``)::

    index  name      meaning                                   sign convention
    0      DX        x position error (m)                      estimate - truth
    1      DY        y position error (m)                      estimate - truth
    2      DTHETA    fused heading error (rad)                 estimate - truth
    3      DEPS_R    right encoder scale residual (1)          truth - estimate
    4      DEPS_L    left encoder scale residual (1)           truth - estimate
    5      DB        wheelbase residual (m)                    truth - estimate
    6      DTHETA_G  gyro-integrated heading error (rad)       estimate - truth
    7      DEPS_G    gyro scale residual (1)                   truth - estimate
    8      DBIAS_G   gyro bias residual (rad/s)                truth - estimate

Feedback therefore *subtracts* the pose/heading errors (0, 1, 2, 6) and *adds*
the parameter residuals (3, 4, 5, 7, 8).
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["ErrorState", "N_STATES", "POSE_STATES", "PARAMETER_STATES"]


class ErrorState(IntEnum):
    DX = 0
    DY = 1
    DTHETA = 2
    DEPS_R = 3
    DEPS_L = 4
    DB = 5
    DTHETA_G = 6
    DEPS_G = 7
    DBIAS_G = 8


N_STATES = len(ErrorState)
POSE_STATES = (ErrorState.DX, ErrorState.DY, ErrorState.DTHETA)
#: the five calibration parameters, in the order of :class:`Calibration` fields
PARAMETER_STATES = (ErrorState.DEPS_R, ErrorState.DEPS_L, ErrorState.DB, ErrorState.DEPS_G,
                    ErrorState.DBIAS_G)
