"""A dense textbook IKF written from the design note (shared design/ikf-model.md), for comparison.

Independent of the package's model: nothing of ``firmware_bridge.estimation`` is
used but the configuration's numbers (``FilterConfig``, ``NoiseConfig``). F, G, Q,
H1, R1, the state/noise correlation C, H2 and R2 are derived here from the note's
definitions, by writing each quantity's first-order error as a row vector over
the error state (``d_*``) or over the noise inputs (``n_*``)::

    error state  [dx, dy, dtheta, deps_R, deps_L, db, dtheta_G, deps_G, dbias_G]
                 (pose errors estimate - truth, parameter residuals truth - estimate)
    corrected    sR = dS_R_meas / (1 + eps_R_hat), sL likewise, B = B_nominal + b_hat
                 dS = (sR + sL)/2,  dth_O = (sR - sL)/B
                 dpsi = (dpsi_meas - bias_G_hat*dt) / (1 + eps_G_hat)
    errors       d_sR = deps_R*sR,  d_sL = deps_L*sL,  d_dS = (d_sR + d_sL)/2
                 d_dth_O = (d_sR - d_sL)/B + (sR - sL)*db/B^2      (1/B_hat - 1/B = db/B^2)
                 d_dpsi = deps_G*dpsi + dbias_G*dt
    nav          a = theta + dth/2 (the note's preferred midpoint), x += dS cos a, y += dS sin a,
                 theta += dth (dth = dth_O, or dpsi in mode "gyro"), theta_G += dpsi
    so           d_a = dtheta + d_dth/2
                 dx' = dx + d_dS cos a - dS sin a d_a,   dy' = dy + d_dS sin a + dS cos a d_a
                 dtheta' = dtheta + d_dth,   dtheta_G' = dtheta_G + d_dpsi,   parameters unchanged

Noise inputs: the two corrected wheel increments (variance k_e*|s_i| each, the
note's "usual model") and the gyro increment (angle random walk, arw^2*dt), through
the same expressions (``n_*``); Q = G V G^T plus the parameters' random walks.
Update A: z1 = dth_O - dpsi = (d_dth_O - d_dpsi) x + (n_dth_O - n_dpsi) noise, so
H1 = d_dth_O - d_dpsi, R1 = g V g^T and C = cov(x, v) = G V g^T with g = n_dth_O - n_dpsi
(the same noise drives the prediction and sits in z1). Update B: z2 = wrap(theta_hat -
theta_C), H2 = e_2. Kalman: K = (P H^T + C)/S with S = H P H^T + R + 2 H C, and the
Joseph form generalised to correlated noise. Feedback as the note says.

Mode ``ogcd`` adds the compass's six states (a, B, C, D, E, tau) after the nine, truth -
estimate, constants with a random walk that enter no base row of F and only update B;
its update B is derived here (``_ogcd_row``) from the reading's model in
docs/compass-deviation.md (what the driver delivers at a heading, given the deviation,
the offset and the module's latency), not taken from deviation.py.

Modes ``oga`` and ``ogca`` add the accelerometer's four states (u_x, b_x, u_y, b_y) after the
nine and update C after B (``_update_c``), derived here from the measurement as docs/update-c.md
states it (E - T per body axis, the noise rows over the step's wheel and gyro noises, the velocity
carried to the interval's end), densely, with the state's correlation with the step's noise inputs
tracked as a matrix through the channels' updates; not taken from accel_update.py.

Where the note leaves a choice open, the reference takes the one the package
documents (model.py, ikf.py), each re-written here:

* H1 is evaluated at the corrected measured increments, as the note writes it: the
  rotation from odometry, ``w = dth_O`` (zero at standstill, both encoders exactly 0:
  "H has only -dt"), ``sR* = dS + w B/2 = dS_R``, ``sL* = dS - w B/2 = dS_L`` (model.py
  says why not the gyro's rotation: the slip and the gyro's noise are in z1);
* R1 carries the two increments' relative timing (the note has none): a gyro
  increment ``tau`` late misses ``tau (w(t1) - w(t0))``, with ``tau`` what is left after
  the feed's compensation (std ``sigma_tau``) and ``w(t1) - w(t0)`` taken as this step's
  mean odometry rate less the previous step's (zero before the first step): R1 plus
  ``(sigma_tau (w_k - w_k-1))^2``; not a noise input of the prediction, so not in C; a
  rejected update A's heading variance grows by it too (model.py);
* no gyro increment: theta_G follows odometry, and mode "gyro" falls back to the
  odometry heading;
* a rejected update A: the heading follows the gyro over the interval (theta -= y)
  and its variance grows by the gyro increment's;
* the compass in ogc (``unlearnt_deviation = "consider"``, the default): ogcd's six states and update B,
  carried as Schmidt's consider states: the gain's rows of the six are zero, so their estimates stay at
  the prior and, through the Joseph form, their own covariance as the prediction left it;
* the compass in the dwell ogc (``unlearnt_deviation = "dwell"``): one reading's variance var_C is the module's residual noise plus the
  deviation ogc does not estimate and the rotation since the module's sample
  (``_ogc_compass_var``, from docs/compass-deviation.md's model of the reading, not
  from model.py); R2 = var_C max(1, 2 tau / dt) with tau the correlation time, or the
  time spent at the present heading over all visits when that is longer (``_dwell``,
  up to compass_dwell_max_s: the deviation comes back with the heading); the gate on
  one reading's raw variance (P22 + var_C), and the note's way back from "failed":
  ``compass_recover_consistent_n`` innovations in a row that agree with the previous
  one within sqrt(gate) * sqrt(2) * sigma_C, then the heading is reset to the compass.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

N = 9
PARAMS = (3, 4, 5, 7, 8)  # deps_R, deps_L, db, deps_G, dbias_G
# the held slip model's bank (docs/update-c.md, "Slip episodes as held steps"): its columns, candidates per episode
# length, and the smallest probability of an episode at which a candidate's two hypotheses are merged
HELD_COLUMNS, HELD_SPACING, HELD_MERGE_MIN = 18, 14, 1e-3


def _wrap(a: float) -> float:
    """Into [-pi, pi) (the note: every angle difference, before it enters the filter)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _e(i: int, n: int = N) -> np.ndarray:
    v = np.zeros(n)
    v[i] = 1.0
    return v


def _phi(psi: float) -> np.ndarray:
    """The deviation's harmonics at the bearing psi: (sin psi, cos psi, sin 2psi, cos 2psi)."""
    return np.array([math.sin(psi), math.cos(psi), math.sin(2 * psi), math.cos(2 * psi)])


def _dphi(psi: float) -> np.ndarray:
    """Their derivatives d phi / d psi."""
    return np.array([math.cos(psi), -math.sin(psi), 2 * math.cos(2 * psi), -2 * math.sin(2 * psi)])


class ReferenceIKF:
    def __init__(self, config, pose=(0.0, 0.0, 0.0)):
        self.cfg = config
        noise = config.noise
        x, y, theta = pose
        self.nav = SimpleNamespace(x_m=x, y_m=y, theta_rad=theta, theta_gyro_rad=theta, eps_r=0.0, eps_l=0.0,
                                   b_m=0.0, eps_g=0.0, bias_g_rad_s=0.0)
        # mode ogcd: six more states after the nine, the compass's (a, B, C, D, E, tau), truth - estimate;
        # mode ogc (unlearnt_deviation "consider"): the same six carried as Schmidt's consider states, K's rows zero
        # (ogca: after the accelerometer's states, below)
        unlearnt = config.mode in ("ogc", "ogca") and getattr(config, "unlearnt_deviation", "consider") == "consider"
        self.block = config.mode == "ogcd" or (unlearnt and config.mode == "ogc")
        self.consider = unlearnt
        self.dev0 = N  # where the six start
        self.n = n = N + 6 if self.block else N
        p = np.zeros((n, n))
        p[0, 0] = p[1, 1] = noise.initial_position_std_m ** 2
        p[2, 2] = p[6, 6] = noise.initial_heading_std_rad ** 2
        p[np.ix_(PARAMS, PARAMS)] = np.array(noise.prior_parameter_cov())  # the start estimate is 0
        if self.block:
            period = noise.compass_update_period_s
            # estimates: no offset error, the config's deviation prior, the latency's mean (uniform in [0, T])
            self.c = np.array([0.0, *config.compass_deviation_prior_rad, period / 2])
            p[N:, N:] = np.diag([config.compass_offset_error_std_rad ** 2,
                                 *(s * s for s in config.compass_deviation_prior_std_rad), period ** 2 / 12])
            rw = noise.compass_deviation_rw_std_rad_per_rtsec ** 2
            self.q_block = np.array([rw] * 5 + [noise.compass_lag_rw_std_s_per_rtsec ** 2])
        # modes oga, ogca: the accelerometer's block (u_x, b_x, u_y, b_y), truth - estimate
        self.accel = config.mode in ("oga", "ogca")
        self.slip = False
        if self.accel:
            self.n = n = N + 4
            p = np.pad(p, ((0, 4), (0, 4)))
            v0, b0 = noise.accel_prior_velocity_std_m_s ** 2, noise.accel_prior_bias_std_m_s2 ** 2
            p[N:, N:] = np.diag([v0, b0, v0, b0])
            self.c = np.zeros(4)
            rw = noise.accel_bias_rw_std_m_s2_per_rtsec ** 2
            self.q_block = np.array([0.0, rw, 0.0, rw])
            self.rejecting_s = [0.0, 0.0]
            # with the floor's slip configured: the slip fraction f after them (truth - estimate), the share
            # of the encoders' translation the robot did not make, Gauss-Markov in wheel travel
            self.held = noise.accel_slip_rate_per_m > 0.0
            self.slip = noise.accel_slip_std > 0.0 and not self.held
            if self.held:  # the held model's bank of candidate episodes (HELD_COLUMNS), all empty at the start
                self.n = n = N + 4 + HELD_COLUMNS
                p = np.pad(p, ((0, HELD_COLUMNS), (0, HELD_COLUMNS)))
                self.c = np.zeros(4 + HELD_COLUMNS)
                self.q_block = np.append(self.q_block, np.zeros(HELD_COLUMNS))
                self.bank = [None] * HELD_COLUMNS  # per column: the odometer at the candidate's start
                self.window = [False] * HELD_COLUMNS  # in its window: in the translation
                self.odometer = 0.0
            if self.slip:
                self.n = n = N + 5
                p = np.pad(p, ((0, 1), (0, 1)))
                p[N + 4, N + 4] = noise.accel_slip_std ** 2
                self.c = np.zeros(5)
                self.q_block = np.append(self.q_block, 0.0)
            if self.consider:  # ogca: the compass's six last, consider states (their estimates: the prior's)
                period = noise.compass_update_period_s
                self.dev0 = n
                self.dev_c = np.array([0.0, *config.compass_deviation_prior_rad, period / 2])
                self.n = n = n + 6
                p = np.pad(p, ((0, 6), (0, 6)))
                p[self.dev0:, self.dev0:] = np.diag([config.compass_offset_error_std_rad ** 2,
                                                     *(s * s for s in config.compass_deviation_prior_std_rad),
                                                     period ** 2 / 12])
                rw = noise.compass_deviation_rw_std_rad_per_rtsec ** 2
                self.q_block = np.append(self.q_block, [rw] * 5 + [noise.compass_lag_rw_std_s_per_rtsec ** 2])
        self.P = p
        self.x = np.zeros(n)
        self.state = "ok"
        self.reject_since = None
        self.good_in_a_row = 0
        self.prev_y = None
        # ogc's compass noise: the deviation it does not estimate, correlated while the heading is held
        self.theta_ref = theta
        lim = math.radians(noise.compass_decorrelation_deg)
        self.dwell_fine = lim / 9.0  # the time at each heading, in bins a ninth of the decorrelation angle
        self.dwell_bins = [0.0] * (max(9, math.ceil(2 * math.pi / self.dwell_fine - 1e-9)) if lim > 0 else 1)
        self.rotation = 0.0  # this step's rotation (the gyro's, else odometry's): the reading is older than the tick
        self.odo_rate = 0.0  # the previous step's odometry rate dth_O/dt (update A's timing term)

    # -- one step of the main system, and its linearisation --------------------------------------
    def _propagate(self, dt: float, d_left: float, d_right: float, dpsi_meas: float | None):
        n, cfg, noise = self.nav, self.cfg, self.cfg.noise
        gyro = dpsi_meas is not None
        sr, sl = d_right / (1.0 + n.eps_r), d_left / (1.0 + n.eps_l)
        b = cfg.wheelbase_nominal_m + n.b_m
        ds, dth_o = (sr + sl) / 2.0, (sr - sl) / b
        dpsi = (dpsi_meas - n.bias_g_rad_s * dt) / (1.0 + n.eps_g) if gyro else 0.0
        from_gyro = cfg.mode == "gyro" and gyro
        dth = dpsi if from_gyro else dth_o
        a = n.theta_rad + dth / 2.0
        c, s = math.cos(a), math.sin(a)
        n.x_m += ds * c
        n.y_m += ds * s
        n.theta_rad += dth
        n.theta_gyro_rad += dpsi if gyro else dth_o
        self.rotation = dpsi if gyro else dth_o

        # first-order errors over the state (d_) and over the noise inputs (n_: right wheel, left wheel, gyro)
        d_sr, d_sl = sr * _e(3), sl * _e(4)
        d_ds = (d_sr + d_sl) / 2.0
        d_dth_o = (d_sr - d_sl) / b + (sr - sl) / b ** 2 * _e(5)
        d_dpsi = dpsi * _e(7) + dt * _e(8)
        d_dth = d_dpsi if from_gyro else d_dth_o
        d_a = _e(2) + d_dth / 2.0
        F = np.eye(N)
        F[0] = _e(0) + d_ds * c - ds * s * d_a
        F[1] = _e(1) + d_ds * s + ds * c * d_a
        F[2] = _e(2) + d_dth
        F[6] = _e(6) + (d_dpsi if gyro else d_dth_o)

        n_sr, n_sl, n_dpsi = np.eye(3)
        n_ds = (n_sr + n_sl) / 2.0
        n_dth_o = (n_sr - n_sl) / b
        n_dth = n_dpsi if from_gyro else n_dth_o
        n_a = n_dth / 2.0
        G = np.zeros((N, 3))
        G[0] = n_ds * c - ds * s * n_a
        G[1] = n_ds * s + ds * c * n_a
        G[2] = n_dth
        G[6] = n_dpsi if gyro else n_dth_o
        # what update C needs of this step: the rotation and distance with their error and noise rows
        self.step_c = SimpleNamespace(dt=dt, ds=ds, a=a, rho=dpsi if gyro else dth_o,
                                      d_rho=d_dpsi if gyro else d_dth_o, n_rho=n_dpsi if gyro else n_dth_o,
                                      d_ds=d_ds, n_ds=n_ds, G=G, at_rest=sr == 0.0 and sl == 0.0, sr=sr, sl=sl)
        V = np.diag([noise.encoder_var_m2_per_m * abs(sr), noise.encoder_var_m2_per_m * abs(sl),
                     noise.gyro_arw_rad_per_rtsec ** 2 * dt if gyro else 0.0])
        Q = G @ V @ G.T
        for row, rate in zip(PARAMS, noise.parameter_rw_var_per_s()):
            Q[row, row] += rate * dt

        # update A's measurement z1 = dth_O - dpsi, its H at the odometry's increments (no noise of z1 in H)
        w = 0.0 if sr == 0.0 and sl == 0.0 else dth_o
        sr_t, sl_t = ds + w * b / 2.0, ds - w * b / 2.0
        H1 = (sr_t * _e(3) - sl_t * _e(4)) / b + (sr_t - sl_t) / b ** 2 * _e(5) - (w * _e(7) + dt * _e(8))
        g = n_dth_o - n_dpsi
        # the two increments' relative timing: the gyro's covers the interval tau_r late, so it misses
        # tau_r (w(t1) - w(t0)), w(t1) - w(t0) taken as this step's mean odometry rate less the previous one's;
        # no input of the prediction (not in V, G or C)
        rate = dth_o / dt
        change = rate - self.odo_rate
        self.odo_rate = rate
        timing = (noise.gyro_lag_std_s * change) ** 2
        upd_a = {"z": dth_o - dpsi, "H": H1, "R": float(g @ V @ g) + timing, "C": G @ V @ g, "timing": timing}
        self.step_c.V = V
        return F, Q, upd_a

    # -- Kalman update -------------------------------------------------------------------------------
    def _innovation(self, H: np.ndarray, R: float, z: float, C: np.ndarray | None = None):
        C = np.zeros(self.n) if C is None else C
        S = float(H @ self.P @ H) + R + 2.0 * float(H @ C)
        y = z - float(H @ self.x)
        return S, y

    def _apply(self, H: np.ndarray, R: float, S: float, y: float, C: np.ndarray | None = None):
        """K = (P H^T + C)/S; P = (I-KH) P (I-KH)^T + K R K^T - (I-KH) C K^T - K C^T (I-KH)^T."""
        n = self.n
        C = np.zeros((n, 1)) if C is None else C.reshape(n, 1)
        H = H.reshape(1, n)
        K = (self.P @ H.T + C) / S
        if self.consider:  # Schmidt-Kalman: the consider states keep their estimate; P by the Joseph form below
            K[self.dev0:self.dev0 + 6, :] = 0.0
        self.x = self.x + K[:, 0] * y
        I_KH = np.eye(n) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ K.T * R - I_KH @ C @ K.T - K @ C.T @ I_KH.T
        self._feedback()

    def _feedback(self):
        """Estimate-minus-truth errors are subtracted, truth-minus-estimate residuals added; x = 0 again."""
        x, n = self.x, self.nav
        n.x_m -= x[0]
        n.y_m -= x[1]
        n.theta_rad -= x[2]
        n.eps_r += x[3]
        n.eps_l += x[4]
        n.b_m += x[5]
        n.theta_gyro_rad -= x[6]
        n.eps_g += x[7]
        n.bias_g_rad_s += x[8]
        if self.block:
            self.c = self.c + x[N:]
        elif self.accel:  # ogca's consider states (the last six) keep their estimate: their x is dropped
            self.c = self.c + x[N:self.dev0 if self.consider else self.n]
        self.x = np.zeros(self.n)

    # -- the step ------------------------------------------------------------------------------------
    def step(self, t, dt, d_left, d_right, dpsi, compass, bearing_deg=None, read_t=None, acc=None):
        """One tick; ``bearing_deg`` and ``read_t``: the compass reading's bearing and read time (the
        offset o = theta_C + bearing, the reading's age t - read_t; without them o is the config's, age 0);
        ``acc``: the accelerometer over the interval (oga, ogca), an object with ds_x_m, ds_y_m, dv_x_m_s,
        dv_y_m_s, saturated, or None."""
        cfg = self.cfg
        F, Q, a = self._propagate(dt, d_left, d_right, dpsi)
        if self.block:  # the block: constants with a random walk, in no base row of F, not in H1 or C
            F = np.block([[F, np.zeros((N, 6))], [np.zeros((6, N)), np.eye(6)]])
            Q = np.block([[Q, np.zeros((N, 6))], [np.zeros((6, N)), np.diag(self.q_block * dt)]])
            a = {k: (np.concatenate([v, np.zeros(6)]) if k in ("H", "C") else v) for k, v in a.items()}
        if self.accel:  # the velocities: no noise in the prediction (added when carried); the biases walk
            m = self.n - N
            F = np.block([[F, np.zeros((N, m))], [np.zeros((m, N)), np.eye(m)]])
            Q = np.block([[Q, np.zeros((N, m))], [np.zeros((m, N)), np.diag(self.q_block * dt)]])
            a = {k: (np.concatenate([v, np.zeros(m)]) if k in ("H", "C") else v) for k, v in a.items()}
            if self.slip:  # the translation's error d_dS gains f dS: x' = x + d_dS cos a, y' likewise
                st = self.step_c
                F[0, N + 4], F[1, N + 4] = st.ds * math.cos(st.a), st.ds * math.sin(st.a)
            if self.held:  # likewise each candidate in its window
                st = self.step_c
                for i in range(HELD_COLUMNS):
                    if self.window[i]:
                        F[0, N + 4 + i], F[1, N + 4 + i] = st.ds * math.cos(st.a), st.ds * math.sin(st.a)
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        out = {"A": "off", "B": "off"}
        if cfg.mode in ("og", "ogc", "ogcd", "oga", "ogca"):
            if dpsi is None:
                out["A"] = "skipped"
            else:
                S, y = self._innovation(a["H"], a["R"], a["z"], a["C"])
                if y * y / S <= cfg.gate_a_chi2:
                    self._apply(a["H"], a["R"], S, y, a["C"])
                    out["A"] = "applied"
                else:
                    out["A"] = "rejected"
                    self.nav.theta_rad -= y  # follow the gyro over a rejected interval
                    self.P[2, 2] += cfg.noise.gyro_arw_rad_per_rtsec ** 2 * dt + a["timing"]
        if cfg.mode in ("ogc", "ogcd", "ogca"):
            if compass is None:
                out["B"] = "skipped"
            else:
                o = (_wrap(compass + math.radians(bearing_deg)) if bearing_deg is not None
                     else math.radians(cfg.compass_offset_deg))
                age = 0.0 if read_t is None else t - read_t
                out["B"] = self._compass(t, dt, compass, o, age)
        if self.accel:
            if self.consider:  # C's steps (the held model's too) take the six as estimated; then put back
                carried = self.P[self.dev0:, self.dev0:].copy()
            out.update(self._update_c(acc))
            if self.consider:
                self.P[self.dev0:, self.dev0:] = carried
        return out

    # -- update C (oga, ogca), from docs/update-c.md ---------------------------------------------------
    def _update_c(self, acc):
        """Both channels of update C and the velocities carried to the interval's end.

        Per body axis k (x, y) the mounting point's translation from the encoders and the gyro, E_k,
        against the accelerometer's from the carried velocity, T_k: with r the lever arm, rho this step's
        rotation, E_x = dS - r_y rho, E_y = r_x rho, T_x = u_x dt + ds_x - b_x dt^2/2 + r_x rho^2/2,
        T_y = u_y dt + ds_y - b_y dt^2/2 - rho E_x/2, z = E - T. Written as first-order rows (d_: over
        the state, estimate - truth of E and T; n_: over the step's wheel and gyro noises), the block's
        errors truth - estimate: T's error is -dt du + dt^2/2 db + (the rotation and distance terms).
        The state's covariance with the step's noise inputs (Cn, n x 3) starts as after the prediction
        (G V) and follows each channel's update; C = Cn g^T, S = H P H^T + R + 2 H C, the correlated
        Joseph form; a rejected channel (its gate open once its bias variance is below the threshold)
        moves the position by -z along its axis (a unit gain there), at rest nothing; rejected for
        accel_reset_after_s without a break: its velocity from the encoders (E/dt), its bias back to
        the prior variance. Then each velocity: u += dv - b dt + (r_x rho^2/dt | -rho E_x/dt), its
        error du - db dt - n_dv, n_dv correlated with the n_ds the updates used (q dt^2/2).
        """
        cfg, noise, st = self.cfg, self.cfg.noise, self.step_c
        n, dt = self.n, st.dt
        rx, ry = cfg.accel_lever_arm_m
        iu, ib = (N, N + 2), (N + 1, N + 3)
        names = ("C", "C_lat")

        def pad(v):
            out = np.zeros(n)
            out[:N] = v
            return out

        d_rho, d_ds = pad(st.d_rho), pad(st.d_ds)
        n_rho, n_ds, rho = st.n_rho, st.n_ds, st.rho
        f0 = self.c[4] if self.slip else 0.0
        if self.slip:  # the robot went (1 - f) of the encoders' translation: dS's error gains f dS
            d_ds[N + 4] = st.ds
        if self.held:  # the same with the candidates in their window, f their sum
            f0 = sum(self.c[4 + i] for i in range(HELD_COLUMNS) if self.window[i])
            for i in range(HELD_COLUMNS):
                if self.window[i]:
                    d_ds[N + 4 + i] = st.ds
        e_x = st.ds * (1.0 - f0) - ry * rho
        e = (e_x, rx * rho)
        if acc is None or acc.saturated > 0:
            for k in (0, 1):  # restart from the encoders
                self.P[iu[k], :] = 0.0
                self.P[:, iu[k]] = 0.0
                self.P[iu[k], iu[k]] = noise.accel_velocity_reset_std_m_s ** 2
                self.c[iu[k] - N] = e[k] / dt
            self._slip_step(f0)
            self._feedback()  # the held model's decisions may move the pose too
            return dict.fromkeys(names, "skipped")
        d_ex, n_ex = d_ds - ry * d_rho, n_ds - ry * n_rho
        u, b = self.c[[0, 2]], self.c[[1, 3]]
        q, tau = noise.accel_vrw_m_s_per_rtsec ** 2, noise.accel_delay_std_s
        ds, dv = (acc.ds_x_m, acc.ds_y_m), (acc.dv_x_m_s, acc.dv_y_m_s)
        T = (u[0] * dt + ds[0] - b[0] * dt * dt / 2 + rx * rho * rho / 2,
             u[1] * dt + ds[1] - b[1] * dt * dt / 2 - rho * e_x / 2)
        du = (dv[0] - b[0] * dt + rx * rho * rho / dt, dv[1] - b[1] * dt - rho * e_x / dt)
        H = (d_ex - rx * rho * d_rho, (rx + e_x / 2) * d_rho + rho / 2 * d_ex)
        g = (n_ex - rx * rho * n_rho, (rx + e_x / 2) * n_rho + rho / 2 * n_ex)
        V = st.V
        cn = np.vstack([st.G @ V, np.zeros((n - N, 3))])
        w = []  # cov(state, n_dv) of each channel
        out = {}
        for k in (0, 1):
            h = H[k].copy()
            h[iu[k]], h[ib[k]] = dt, -dt * dt / 2
            R = float(g[k] @ V @ g[k]) + q * dt ** 3 / 3 + (du[k] * tau) ** 2
            C = cn @ g[k]
            S, y = self._innovation(h, R, e[k] - T[k], C)
            gated = self.P[ib[k], ib[k]] <= noise.accel_gate_bias_std_m_s2 ** 2
            K = None
            s_gate = S
            if self.held and k == 0:  # the gate: beyond the noise and an episode starting in this interval
                s_gate = S + st.ds ** 2 * (noise.accel_slip_loss_mean ** 2 + noise.accel_slip_loss_std ** 2)
            if y * y / s_gate <= cfg.gate_c_chi2 or not gated:
                K = (self.P @ h + C) / S
                out[names[k]] = "applied"
                self.rejecting_s[k] = 0.0
            elif self.rejecting_s[k] >= cfg.accel_reset_after_s:
                for i in (iu[k], ib[k]):
                    self.P[i, :] = 0.0
                    self.P[:, i] = 0.0
                self.P[iu[k], iu[k]] = noise.accel_velocity_reset_std_m_s ** 2
                self.P[ib[k], ib[k]] = noise.accel_prior_bias_std_m_s2 ** 2
                self.x[iu[k]] = e[k] / dt - u[k] - du[k]
                for wv in w:  # the restarted states are correlated with nothing
                    if wv is not None:
                        wv[[iu[k], ib[k]]] = 0.0
                out[names[k]] = "reset"
                self.rejecting_s[k] = 0.0
            elif st.at_rest:
                out[names[k]] = "rejected"
            else:  # follow the accelerometer: the position moves by -z along this axis
                K = np.zeros(n)
                K[0], K[1] = (math.cos(st.a), math.sin(st.a)) if k == 0 else (-math.sin(st.a), math.cos(st.a))
                out[names[k]] = "rejected"
            if out[names[k]] == "rejected":
                self.rejecting_s[k] += dt
            if K is not None:
                I_KH = np.eye(n) - np.outer(K, h)
                self.x = self.x + K * y
                self.P = (I_KH @ self.P @ I_KH.T + np.outer(K, K) * R - I_KH @ np.outer(C, K)
                          - np.outer(K, C) @ I_KH.T)
                cn = I_KH @ cn - np.outer(K, g[k] @ V)
                w = [wv if wv is None else I_KH @ wv for wv in w]
                w.append(K * q * dt * dt / 2)
            else:
                w.append(None)
        # carry the velocities to the interval's end
        Tm = np.eye(n)
        for k in (0, 1):
            Tm[iu[k], ib[k]] = -dt
        P = Tm @ self.P @ Tm.T
        for k in (0, 1):
            P[iu[k], iu[k]] += q * dt
            if w[k] is not None:
                tw = Tm @ w[k]
                P -= np.outer(tw, _e(iu[k], n)) + np.outer(_e(iu[k], n), tw)
            self.x[iu[k]] += du[k]
        self.P = P
        self._slip_step(f0)
        self._feedback()
        return out

    def _slip_step(self, f0):
        """The slip fraction over this step (with the floor's slip configured): the nav's position back by
        the share f0 dS the estimate had when the step was predicted (what C learnt of f since reached the
        position through P), then f carried over the step's wheel travel d: f' = phi f, phi = exp(-d/L),
        its error likewise plus a drive of variance sigma^2 (1 - phi^2) (stationary at sigma)."""
        if not (self.slip or self.held):
            return
        st, noise = self.step_c, self.cfg.noise
        self.nav.x_m -= f0 * st.ds * math.cos(st.a)
        self.nav.y_m -= f0 * st.ds * math.sin(st.a)
        if self.held:
            self._held_step()
            return
        phi = math.exp(-(abs(st.sr) + abs(st.sl)) / 2.0 / noise.accel_slip_length_m)
        j = N + 4
        f_now = self.c[4] + self.x[j]
        self.x[j] = phi * f_now - self.c[4]
        Phi = np.eye(self.n)
        Phi[j, j] = phi
        self.P = Phi @ self.P @ Phi.T
        self.P[j, j] += noise.accel_slip_std ** 2 * (1.0 - phi * phi)

    def _set_f(self, j, f_new, var_new):
        """Candidate column j's marginal replaced by N(f_new, var_new), the rest as it was given f_j (dense:
        K = P e_j / P_jj; var_new 0: conditioned on f_j = f_new)."""
        pjj = self.P[j, j]
        if pjj <= 0.0:
            self.x[j] = f_new - self.c[j - N]
            return
        K = self.P[:, j] / pjj
        self.x = self.x + K * (f_new - (self.c[j - N] + self.x[j]))
        self.P = self.P + np.outer(K, K) * (var_new - pjj)
        if var_new == 0.0:
            self.P[j, :] = 0.0
            self.P[:, j] = 0.0

    def _held_step(self):
        """The held model's bank after C (docs/update-c.md, "Slip episodes as held steps"): windows close after
        the episode length; the oldest candidate, one spacing past its window, is decided by the Bayes factor
        of its loss given the others are 0 against the floor's onset rate; a new candidate every spacing."""
        st, noise = self.step_c, self.cfg.noise
        ell, m, v = noise.accel_slip_length_m, noise.accel_slip_loss_mean, noise.accel_slip_loss_std ** 2
        spacing = ell / HELD_SPACING
        prior = 1.0 - math.exp(-noise.accel_slip_rate_per_m * spacing)
        s0 = prior * (m * m + v)  # a candidate's zero-mean prior: the switching process's second moment
        cols = [N + 4 + i for i in range(HELD_COLUMNS)]
        d = (abs(st.sr) + abs(st.sl)) / 2.0
        self.odometer += d
        odo = self.odometer
        for i in range(HELD_COLUMNS):
            if self.bank[i] is not None and self.window[i] and odo - self.bank[i] >= ell:
                self.window[i] = False
        while True:
            alive = sorted((self.bank[i], i) for i in range(HELD_COLUMNS) if self.bank[i] is not None)
            if not alive or self.window[alive[0][1]] or odo - alive[0][0] < ell + spacing:
                break
            js = [cols[i] for _, i in alive]
            mu = np.array([self.c[j - N] + self.x[j] for j in js])
            sig = self.P[np.ix_(js, js)]
            odds, lik = [], []
            for b in range(len(js)):
                keep = [c for c in range(len(js)) if c != b]
                # f_b given the others are 0 (dense Gaussian conditioning)
                mc = mu[b] - sig[b, keep] @ np.linalg.solve(sig[np.ix_(keep, keep)], mu[keep]) if keep else mu[b]
                vc = sig[b, b] - sig[b, keep] @ np.linalg.solve(sig[np.ix_(keep, keep)], sig[keep, b]) if keep \
                    else sig[b, b]
                info = 1.0 / vc - 1.0 / s0 if vc > 0.0 else 0.0
                if info <= 1e-9 / s0:
                    odds.append(prior / (1.0 - prior))
                    lik.append(None)
                    continue
                vl = 1.0 / info
                fl = vl * mc / vc  # the likelihood of f_b: the conditional posterior less the prior N(0, s0)
                bf = math.sqrt(vl / (vl + v)) * math.exp(min(-0.5 * (fl - m) ** 2 / (vl + v) + 0.5 * fl * fl / vl,
                                                             700.0 - math.log(prior / (1.0 - prior))))
                odds.append(prior / (1.0 - prior) * bf)
                lik.append((fl, vl))
            a = alive[0][1]
            ja = cols[a]
            w1 = odds[0] / (1.0 + sum(odds)) if lik[0] is not None else 0.0
            if w1 > HELD_MERGE_MIN:
                x, P = self.x.copy(), self.P.copy()
                self._set_f(ja, 0.0, 0.0)  # none
                x0, P0 = self.x, self.P
                self.x, self.P = x, P
                inside = [i for _, i in alive[1:] if self.bank[i] < alive[0][0] + ell]
                for i in inside:  # an episode here: none at the candidates inside its window
                    self._set_f(cols[i], 0.0, 0.0)
                info = 1.0 / self.P[ja, ja] - 1.0 / s0
                vl = 1.0 / info
                fl = vl * (self.c[ja - N] + self.x[ja]) / self.P[ja, ja]
                pn = 1.0 / (info + 1.0 / v)
                self._set_f(ja, pn * (fl / vl + m / v), pn)  # its loss under the floor's prior
                x1, P1 = self.x, self.P
                xm = (1.0 - w1) * x0 + w1 * x1
                self.P = (1.0 - w1) * (P0 + np.outer(x0 - xm, x0 - xm)) + w1 * (P1 + np.outer(x1 - xm, x1 - xm))
                self.x = xm
                if w1 > 0.5:
                    for i in inside:
                        self.P[cols[i], :] = 0.0
                        self.P[:, cols[i]] = 0.0
                        self.x[cols[i]] = -self.c[cols[i] - N]
                        self.bank[i] = None
                        self.window[i] = False
                self.P[ja, :] = 0.0
                self.P[:, ja] = 0.0
                self.x[ja] = -self.c[ja - N]
            else:
                self._set_f(ja, 0.0, 0.0)
            self.bank[a] = None
            self.window[a] = False
        newest = max((o for o in self.bank if o is not None), default=-math.inf)
        if d > 0.0 and odo - newest >= spacing:
            free = [i for i in range(HELD_COLUMNS) if self.bank[i] is None]
            if free:
                j = cols[free[0]]
                self.P[j, :] = 0.0
                self.P[:, j] = 0.0
                self.P[j, j] = s0
                self.bank[free[0]] = odo
                self.window[free[0]] = True

    def _ogc_compass_var(self, dt, o, age):
        """One reading's variance in ogc: the residual noise, the deviation it does not estimate, the timing.

        The reading is theta_C = o - (psi + a + h(psi)) at the bearing psi, h(psi) = B sin psi + C cos psi
        + D sin 2psi + E cos 2psi; with the offset captured at the start heading (o = psi0 + a + h(psi0))
        its error is a + h(psi) - h(psi0), psi = psi0 - (theta - theta_ref), psi0 = o (the filter takes
        the coefficients as zero-mean with the config's prior second moments, so its variance is
        E[a^2] + sum_k E[c_k^2] (phi_k(psi) - phi_k(psi0))^2); a configured offset: psi0 = o, the
        reference terms drop (phi_k(psi0) = 0). The module's sample is older than the tick by the
        reading's age plus a time uniform in [0, T] (T its update period): at the rate w of this step the
        heading moved by w times that, mean w (age + T/2), variance w^2 T^2/12.
        """
        cfg = self.cfg
        captured = cfg.compass_offset_captured
        psi = o - (self.nav.theta_rad - self.theta_ref) if captured else o - self.nav.theta_rad
        m2 = [cfg.compass_offset_error_std_rad ** 2] + [s * s + m * m for s, m in zip(
            cfg.compass_deviation_prior_std_rad, cfg.compass_deviation_prior_rad)]

        phi0 = _phi(o) if captured else np.zeros(4)
        w, period = self.rotation / dt, cfg.noise.compass_update_period_s
        return (math.radians(cfg.noise.compass_residual_std_deg) ** 2 + m2[0]
                + float(np.dot(m2[1:], (_phi(psi) - phi0) ** 2))
                + (w * (age + period / 2)) ** 2 + w * w * period * period / 12)

    def _ogcd_row(self, dt, compass, o, age):
        """ogcd's update B from the reading's model (docs/compass-deviation.md), derived here.

        The truth: the reading shows the heading theta_c = theta - w (age + tau) of the module's sample;
        captured offset: psi0 + h(psi0) = o - a fixes the bearing psi0 at the start heading theta_ref,
        psi = psi0 - (theta_c - theta_ref), and theta_C = o - psi - h(psi) = theta_c - theta_ref + h(psi0)
        - h(psi) + a; configured: psi = o - a - theta_c, theta_C = a + theta_c - h(psi). With f(estimate)
        the predicted reading, z2 = wrap(f - theta_C) ~ f_theta dtheta - f_c dc (dc = truth - estimate), so
        H2 = (f_theta at theta, -f_c at the block). Differentiating (implicitly for psi0: d psi0 / d a =
        -1 / (1 + h'(psi0)), d psi0 / d c_k = -phi_k(psi0) / (1 + h'(psi0))):
        f_theta = 1 + h'(psi), f_a = rho, f_ck = rho phi_k(psi0) - phi_k(psi) with rho = (1 + h'(psi)) /
        (1 + h'(psi0)) (configured: rho = 1 + h'(psi), no psi0 terms), f_tau = -w (1 + h'(psi)).
        R2 = sigma_r^2 max(1, 2 tau_r / dt); the gate's raw variance sigma_r^2. Returns (z, H, R, raw).
        """
        cfg, noise = self.cfg, self.cfg.noise
        c = self.dev_c if self.dev0 != N else self.c
        a, k, tau = c[0], c[1:5], c[5]
        w = self.rotation / dt
        theta_c = self.nav.theta_rad - w * (age + tau)

        def h(p):
            return float(k @ _phi(p))

        def dh(p):
            return float(k @ _dphi(p))

        if cfg.compass_offset_captured:
            psi0 = o - a  # Newton on g(p) = p + h(p) - (o - a)
            for _ in range(50):
                step = (psi0 + h(psi0) - (o - a)) / (1.0 + dh(psi0))
                psi0 -= step
                if abs(step) < 1e-16:
                    break
            psi = psi0 - (theta_c - self.theta_ref)
            rho = (1.0 + dh(psi)) / (1.0 + dh(psi0))
            f = theta_c - self.theta_ref + h(psi0) - h(psi) + a
            f_c = rho * _phi(psi0) - _phi(psi)
        else:
            psi = o - a - theta_c
            rho = 1.0 + dh(psi)
            f = a + theta_c - h(psi)
            f_c = -_phi(psi)
        H = np.zeros(self.n)
        H[2] = 1.0 + dh(psi)
        d0 = self.dev0
        H[d0] = -rho
        H[d0 + 1:d0 + 5] = -f_c
        H[d0 + 5] = w * (1.0 + dh(psi))
        raw = math.radians(noise.compass_residual_std_deg) ** 2
        R = raw * max(1.0, 2.0 * noise.compass_residual_correlation_time_s / dt)
        return _wrap(f - compass), H, R, raw

    def _dwell(self, dt):
        """The time spent at the present heading over all visits: the reading's dt added to its heading's
        bin, summed over the nine bins centred on it (a window of compass_decorrelation_deg)."""
        if self.dwell_fine <= 0.0:
            return 0.0
        bins = self.dwell_bins
        k = int((self.nav.theta_rad % (2 * math.pi)) // self.dwell_fine) % len(bins)
        bins[k] += dt
        return sum(bins[(k + j) % len(bins)] for j in range(-4, 5))

    def _compass(self, t, dt, compass, o, age):
        cfg, noise = self.cfg, self.cfg.noise
        sigma = math.radians(noise.compass_std_deg)
        if self.block or self.consider:
            z, H, R, var = self._ogcd_row(dt, compass, o, age)
        else:
            H = _e(2, self.n)
            var = self._ogc_compass_var(dt, o, age)
            R = var * max(1.0, 2.0 * max(noise.compass_correlation_time_s,
                                         min(self._dwell(dt), noise.compass_dwell_max_s)) / dt)
            z = _wrap(self.nav.theta_rad - compass)
        S, y = self._innovation(H, R, z)
        if y * y / (float(H @ self.P @ H) + var) <= cfg.gate_b_chi2:
            self._apply(H, R, S, y)
            self.state, self.reject_since = "ok", None
            return "applied"
        if self.state == "ok":
            self.state, self.reject_since = "rejecting", t
        if self.state == "rejecting":
            if t - self.reject_since >= cfg.compass_fail_after_s:
                self.state, self.good_in_a_row, self.prev_y = "failed", 0, y
            return "rejected"
        if abs(_wrap(y - self.prev_y)) <= math.sqrt(cfg.gate_b_chi2) * math.sqrt(2) * sigma:
            self.good_in_a_row += 1
        else:
            self.good_in_a_row = 0
        self.prev_y = y
        if self.good_in_a_row >= cfg.compass_recover_consistent_n:
            self.nav.theta_rad -= y
            self.P[2, :] = 0.0
            self.P[:, 2] = 0.0
            self.P[2, 2] = sigma ** 2
            self.state, self.reject_since, self.good_in_a_row = "ok", None, 0
            return "reset"
        return "rejected"
