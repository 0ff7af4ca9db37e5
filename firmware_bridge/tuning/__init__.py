"""``firmware-bridge tune``: noise settings ranked by innovation consistency over recorded sensor streams.

::

    capture --(one replay, its tick inputs kept)--> RecordedStream      streams.py
    settings (grid or seeded sample of --vary)                          variants.py
    RecordedStream x settings --BatchedIKF, the bridge's step--> NIS    stepper.py
        (modes with block states, ogcd and the consider-state ogc: one IndirectKalmanFilter per setting)
    NIS of A and B against their chi-square bands, compass whiteness   consistency.py
    per capture a task on the executor; ranking and the TOML snippet   tune.py, tune_cli.py
"""

from __future__ import annotations

__all__: list[str] = []
