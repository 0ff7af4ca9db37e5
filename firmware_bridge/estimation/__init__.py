"""Estimation: the odometry main system, its 9-state error model (plus per-mode blocks) and the indirect Kalman filter.

Modules, one concept each::

    state.py        ErrorState: names and order of the nine error states
    nav.py          the main system: corrected increments, midpoint pose, gyro heading
    model.py        F, G/Q, H1, H2, R and the update-A noise correlation of one step
    noise.py        NoiseConfig: every figure with its kind (std/var) and basis in its name
    fast.py         the structure-exploiting covariance arithmetic used by ikf.py
    blocks.py       StateBlock, StateLayout: optional blocks of error states after the nine, per mode
    deviation.py    the compass block (offset error, deviation, latency) and ogcd's update B
    accel_update.py the accelerometer block (velocity, bias per axis) and update C of oga, ogca
    ikf.py          FilterConfig, IndirectKalmanFilter, StepResult
    batched.py      BatchedIKF: N filters as arrays (Monte Carlo, sweeps)
    calibration.py  Calibration: the five learnt parameters and their JSON file
    consistency.py  NEES / NIS and chi-square bounds without scipy
"""

from .batched import BatchedIKF
from .calibration import Calibration
from .ikf import MODES, FilterConfig, IndirectKalmanFilter, StepResult
from .noise import NoiseConfig
from .state import ErrorState

__all__ = ["BatchedIKF", "Calibration", "ErrorState", "FilterConfig", "IndirectKalmanFilter", "MODES",
           "NoiseConfig", "StepResult"]
