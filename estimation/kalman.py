"""Mocap + IMU Kalman filter: position, velocity, accelerometer bias, yaw, gyro-z bias.

Use::

    kf = MocapImuFilter(KalmanConfig())
    kf.predict(imu)        # every IMU sample, in time order
    kf.update(pose)        # every mocap pose, when it arrives
    kf.estimate(), kf.health(now_s)

or, as the flight app does, once a control period with what arrived in it::

    kf.predict_span(samples)   # one step over the period's IMU samples (exact composition)
    kf.update_mean(poses)      # each pose gated alone, those that pass fused as their mean

The model is :mod:`estimation.model`. Before the first pose the filter is not initialised:
``predict`` ignores (and counts) samples and :meth:`MocapImuFilter.estimate` raises; the first
valid pose sets the position and yaw, with zero velocity and biases.

Latency
    A pose refers to ``t_capture_s``, some ms before the newest IMU sample. The filter keeps
    a short history of past states (:mod:`estimation.history`) and computes the innovation
    against the state at the capture time: it takes the first stored state ``x_j`` at or
    after the capture time, ``δ = t_j − t_c`` later (less than one IMU period), predicts the
    pose the model gives at ``t_c`` (``p_j − δ v_j + δ²/2 a``, ``ψ_j − δ ψ̇``, exact for the
    model's constant acceleration over the interval) and shifts the measurement matrix the
    same way (``∂p_c/∂v_j = −δ I``; the bias couplings and the process noise over ``δ``,
    below 1e-5 of the mocap variance once the biases have converged, are left out). Gate and
    gain are computed there, with ``P_j``.

    Because the model is linear given the IMU inputs, every later state is
    ``x_i = Φ(j→i) x_j + …``, so the correction found at ``t_j`` moves it in closed form,
    ``x_i += Φ K y``, ``P_i −= Φ K S Kᵀ Φᵀ`` (the idea of Larsen et al., 1998, applied to
    the whole history): exactly what re-propagating through the stored IMU samples would
    give, in one batched product instead of a loop of predicts. The current state is the
    newest of them; the stored ones are corrected so that the next pose sees them corrected.

    Poses must come in capture order: one older than the last accepted, or older than the
    history, is rejected and counted. A capture up to ``max_capture_lead_s`` after the
    newest IMU sample is fused there (``δ < 0``, an extrapolation).

Outliers and dropouts
    A pose whose position NIS ``yᵀ S⁻¹ y`` exceeds ``gate_chi2_position`` is rejected and
    counted (its yaw is gated on its own). During a dropout the filter coasts on the IMU and
    ``P`` grows, which widens the gate, so the first pose after the dropout is accepted when
    the drift is what the noise model predicts. A persistent inconsistency (say a bias step
    the model does not cover) shows as consecutive rejections in :meth:`health`; the filter
    re-initialises its position only if ``reset_after_rejections`` is set.

filterpy
    A ``filterpy.kalman.KalmanFilter`` holds ``x`` and ``P``. With ``predict_backend="filterpy"``
    its ``predict(u, B, F, Q)`` does the predict; the default ``"numpy"`` backend does the same
    arithmetic without filterpy's per-call prior copies and generic argument handling
    (``bench/bench_kf.py`` times both; ``tests`` check they agree). The delayed update is numpy:
    filterpy's ``update`` works on the current state only. With zero latency it reduces to
    filterpy's update (tested).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from estimation import model
from estimation._filterpy import KalmanFilter
from estimation.config import KalmanConfig
from estimation.history import StateHistory
from estimation.measurements import ImuSample, MocapPose
from estimation.model import ACC_BIAS, GYRO_BIAS, POS, STATE_SIZE, VEL, YAW
from estimation.report import (
    FilterCounts,
    FilterHealth,
    FilterNotInitialisedError,
    StateEstimate,
    Verdict,
)

Array = NDArray[np.float64]
Measurement = tuple[float, float, float, float]  # position_m (x, y, z), yaw_rad
# One IMU sample on floats: time, R world ← body row-major (9), specific force and rates (3)
ImuFloats = tuple[float, Sequence[float], Sequence[float], Sequence[float]]

logger = logging.getLogger(__name__)


class MocapImuFilter:
    """One drone's filter. Not thread-safe; the caller owns the clock (every input is stamped)."""

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = config if config is not None else KalmanConfig()
        cfg = self.config
        self._kf = KalmanFilter(dim_x=STATE_SIZE, dim_z=model.MEAS_SIZE)
        self._kf.H = np.eye(STATE_SIZE)[model.MEAS_ROWS]
        self._h: Array = self._kf.H
        self._r_var = (cfg.mocap_position_sigma_m**2,) * 3 + (cfg.mocap_yaw_sigma_rad**2,)
        self._q_basis = model.process_noise_basis(
            cfg.accel_noise_m_s2_per_rthz,
            cfg.accel_bias_walk_m_s3_per_rthz,
            cfg.gyro_noise_rad_s_per_rthz,
            cfg.gyro_bias_walk_rad_s2_per_rthz,
        )
        self._gravity_m_s2 = cfg.gravity_m_s2
        self._eye = np.eye(STATE_SIZE)
        self._history = StateHistory(cfg.history_len, STATE_SIZE)
        self._counts = FilterCounts.zeros()
        self._t_s: float | None = None  # time of the state; None until initialised
        self._prev_terms: list[float] | None = None  # the last valid IMU sample's terms
        self._prev_imu_t_s = -math.inf
        self._last_accepted_capture_s = -math.inf
        self._nis_mean = float(model.POSITION_DOF)
        self._consecutive_rejections = 0
        self._last_latency_s = math.nan

    @property
    def initialised(self) -> bool:
        return self._t_s is not None

    @property
    def counts(self) -> FilterCounts:
        return FilterCounts(**self._counts)

    # ------------------------------------------------------------------ predict

    def predict(self, imu: ImuSample) -> Verdict:
        """Propagate to ``imu.t_s`` with the trapezoid of this and the previous sample."""
        return self.predict_floats(
            imu.t_s,
            imu.r_world_body.ravel().tolist(),
            imu.accel_body_m_s2.tolist(),
            imu.gyro_body_rad_s.tolist(),
        )

    def predict_floats(
        self,
        t_s: float,
        r_world_body: Sequence[float],
        accel_body_m_s2: Sequence[float],
        gyro_body_rad_s: Sequence[float],
    ) -> Verdict:
        """:meth:`predict` of a sample given as plain floats: ``R`` world ← body row-major
        (9 numbers), the specific force and the rates (3 each), as :class:`ImuSample`
        documents them."""
        return self.predict_span(((t_s, r_world_body, accel_body_m_s2, gyro_body_rad_s),))[0]

    def predict_span(self, samples: Sequence[ImuFloats]) -> list[Verdict]:
        """Propagate over several samples (each ``(t_s, R rows, f, ω)`` as
        :meth:`predict_floats` takes them, in time order) as one step, to the newest valid one:
        the flight app's once-a-period predict. Each sample is checked, counted and gets its
        verdict as alone; the trapezoid intervals between them are composed exactly
        (:func:`estimation.model.span_sums`), so the state is what one predict per sample
        gives, to rounding, with one covariance product and one history entry in all."""
        verdicts: list[Verdict] = []
        intervals: list[tuple[float, list[float]]] = []
        t_state = self._t_s
        gravity = self._gravity_m_s2
        for t_s, r_world_body, accel, gyro in samples:
            terms = model.sample_terms_floats(r_world_body, accel, gyro)
            if terms is None or not math.isfinite(t_s):
                verdicts.append(self._count("imu_rejected_invalid", Verdict.REJECTED_INVALID))
                continue
            if t_s <= self._prev_imu_t_s or (t_state is not None and t_s <= t_state):
                verdict = self._count("imu_rejected_out_of_order", Verdict.REJECTED_OUT_OF_ORDER)
                verdicts.append(verdict)
                continue
            prev = self._prev_terms if self._prev_terms is not None else terms
            self._prev_terms, self._prev_imu_t_s = terms, t_s
            if t_state is None:
                verdict = self._count("imu_ignored_uninitialised", Verdict.IGNORED_UNINITIALISED)
                verdicts.append(verdict)
                continue
            inputs = [0.5 * (a + b) for a, b in zip(prev, terms, strict=True)]
            inputs[model.IN_ACC.stop - 1] -= gravity
            intervals.append((t_s - t_state, inputs))
            t_state = t_s
            verdicts.append(self._count("imu_applied", Verdict.APPLIED))
        if len(intervals) == 1:
            self._step(t_state, model.discretise(*intervals[0], self._q_basis))
        elif intervals:
            dt, h_sums, d_sums = model.span_sums(intervals)
            self._step(t_state, model.discretise_span(dt, h_sums, d_sums, self._q_basis))
        return verdicts

    def _step(self, t_s: float | None, fuq: tuple[Array, Array, Array]) -> None:
        """The state and covariance moved to ``t_s`` by ``(F, u, Q)``, stored in the history."""
        assert t_s is not None
        f, u, q = fuq
        self._propagate(f, u, q)
        hist = self._history
        phi = f @ hist.phi[hist.newest]
        self._t_s = t_s
        hist.push(t_s, self._kf.x[:, 0], self._kf.P, phi)

    def _propagate(self, f: Array, u: Array, q: Array) -> None:
        kf = self._kf
        if self.config.predict_backend == "filterpy":
            kf.predict(u=u[:, None], B=self._eye, F=f, Q=q)
        else:
            kf.x = f @ kf.x + u[:, None]
            kf.P = f @ kf.P @ f.T + q

    # ------------------------------------------------------------------ update

    def update(self, pose: MocapPose) -> Verdict:
        """Fuse a pose at its capture time (see the module docstring)."""
        return self.update_mean((pose,))[0]

    def update_mean(self, poses: Sequence[MocapPose]) -> list[Verdict]:
        """Fuse several poses (in capture order) in one correction: the flight app's
        once-a-period update. Each pose is checked, gated and counted as :meth:`update`
        would alone (not finite, older than the history or than the last accepted pose, too
        far ahead, or beyond the gate with one pose's covariance: rejected, the others still
        fused; the first pose of an uninitialised filter initialises it). Those that pass are
        fused as their mean at their mean capture time with ``R / n``: for poses a few ms
        apart that is what fusing them one by one tells of the state (the mean of ``p(t_k)``
        is ``p(t̄)`` to ``O(a δt²)``), less the velocity their differences would give, which
        the IMU gives far better. The innovation of the mean is the mean of the poses'
        innovations, and its ``H`` is shifted by the mean ``δ``: both exact, being linear."""
        verdicts: list[Verdict | None] = [None] * len(poses)
        taken: list[tuple[int, float, Measurement]] = []  # (index, capture time, z)
        last = self._last_accepted_capture_s
        lead = self.config.max_capture_lead_s
        for i, pose in enumerate(poses):
            z = self._measurement(pose)
            if z is None:
                verdicts[i] = self._count("mocap_rejected_invalid", Verdict.REJECTED_INVALID)
                continue
            self._last_latency_s = pose.latency_s
            if self._t_s is None:
                self._initialise(pose, z)
                last = pose.t_capture_s
                verdicts[i] = self._count("mocap_accepted", Verdict.INITIALISED)
                continue
            t_c = pose.t_capture_s
            if self._history.first_at_or_after(t_c) is None:
                verdicts[i] = self._count("mocap_rejected_too_old", Verdict.REJECTED_TOO_OLD)
                continue
            if t_c <= last or t_c > self._t_s + lead:
                verdict = self._count("mocap_rejected_out_of_order", Verdict.REJECTED_OUT_OF_ORDER)
                verdicts[i] = verdict
                continue
            taken.append((i, t_c, z))
            last = t_c
        reset_at = self._fuse(taken, verdicts) if taken else None
        if reset_at is not None:  # the filter restarted from that pose: check the rest again
            later = range(reset_at + 1, len(poses))
            again = self.update_mean([poses[i] for i in later])
            for i, verdict in zip(later, again, strict=True):
                verdicts[i] = verdict
        out = [v for v in verdicts if v is not None]
        assert len(out) == len(poses)
        return out

    def _fuse(
        self, taken: list[tuple[int, float, Measurement]], verdicts: list[Verdict | None]
    ) -> int | None:
        """Gate each of the checked poses ``taken`` and fuse those that pass, writing each
        one's verdict into ``verdicts``. Returns the index of the pose the filter was reset
        from (``reset_after_rejections``), whose later poses the caller checks again."""
        hist, cfg = self._history, self.config
        n = len(taken)
        t_mean = taken[0][1] if n == 1 else math.fsum(t for _, t, _ in taken) / n
        j = hist.first_at_or_after(t_mean)
        assert j is not None  # every pose taken is within the history
        delta = hist.time_of(j) - t_mean
        h = self._shifted_h(delta)
        pht = hist.p[j] @ h.T
        s = h @ pht
        m00, m10, m11, m20, m21, m22, m33 = _whitening(s, self._r_var)
        passed: list[tuple[float, tuple[float, float, float, float]]] = []  # (t_c, innovation)
        yaw_rejected = 0
        for i, t_c, (px, py, pz, yaw) in taken:
            j_c = hist.first_at_or_after(t_c)
            assert j_c is not None
            hx, hy, hz, h_yaw = self._predicted(j_c, hist.time_of(j_c) - t_c)
            y0, y1, y2 = px - hx, py - hy, pz - hz
            e0, e1, e2 = m00 * y0, m10 * y0 + m11 * y1, m20 * y0 + m21 * y1 + m22 * y2
            nis = e0 * e0 + e1 * e1 + e2 * e2
            # Clipped at the gate, one outlier moves the mean by at most gate / window.
            self._nis_mean += (min(nis, cfg.gate_chi2_position) - self._nis_mean) / cfg.nis_window
            if nis > cfg.gate_chi2_position:
                verdicts[i] = self._count("mocap_rejected_gate", Verdict.REJECTED_GATE)
                self._consecutive_rejections += 1
                limit = cfg.reset_after_rejections
                if limit is not None and self._consecutive_rejections >= limit:
                    self._apply(passed, yaw_rejected)
                    self._counts["mocap_rejected_gate"] -= 1  # not rejected: the reset's pose
                    verdicts[i] = self._reset(t_c, (px, py, pz, yaw), nis)
                    return i
                continue
            y3 = model.wrap_angle(yaw - h_yaw)
            if (m33 * y3) ** 2 > cfg.gate_chi2_yaw:
                yaw_rejected += 1
            verdicts[i] = Verdict.APPLIED
            self._consecutive_rejections = 0
            passed.append((t_c, (y0, y1, y2, y3)))
        if len(passed) == n:  # the usual case: the covariance at the mean time is at hand
            self._apply(passed, yaw_rejected, (j, pht, s))
        else:
            self._apply(passed, yaw_rejected)
        return None

    def _apply(
        self,
        passed: list[tuple[float, tuple[float, float, float, float]]],
        yaw_rejected: int,
        at: tuple[int, Array, Array] | None = None,
    ) -> None:
        """The correction from the mean of the innovations ``passed`` (``(t_c, y)``) with
        ``R / n``; ``at`` the history index of their mean time with its ``P Hᵀ`` and ``H P Hᵀ``
        when the caller has them. The yaw is left out if any pose's was beyond its gate."""
        k = len(passed)
        if not k:
            return
        hist = self._history
        if at is None:
            t_mean = passed[0][0] if k == 1 else math.fsum(t for t, _ in passed) / k
            j = hist.first_at_or_after(t_mean)
            assert j is not None
            h = self._shifted_h(hist.time_of(j) - t_mean)
            pht = hist.p[j] @ h.T
            s = h @ pht
        else:
            j, pht, s = at
        r_var: tuple[float, ...] = self._r_var
        if k == 1:
            y0, y1, y2, y3 = passed[0][1]
        else:
            r_var = tuple(v / k for v in r_var)
            y0, y1, y2, y3 = (math.fsum(y[c] for _, y in passed) / k for c in range(4))
        m00, m10, m11, m20, m21, m22, m33 = _whitening(s, r_var)
        e0, e1, e2 = m00 * y0, m10 * y0 + m11 * y1, m20 * y0 + m21 * y1 + m22 * y2
        e3 = m33 * y3
        if yaw_rejected:  # fuse the position alone
            m33 = e3 = 0.0
            self._counts["yaw_rejected_gate"] += yaw_rejected
        m_t = np.array([m00, m10, m20, 0, 0, m11, m21, 0, 0, 0, m22, 0, 0, 0, 0, m33])
        # W = P Hᵀ L⁻ᵀ with S = L Lᵀ: the gain is K = W L⁻¹ and K S Kᵀ = W Wᵀ.
        self._correct(j, pht @ m_t.reshape(4, 4), np.array([e0, e1, e2, e3]))
        self._last_accepted_capture_s = passed[-1][0]
        self._counts["mocap_accepted"] += k

    def _shifted_h(self, delta_s: float) -> Array:
        """``H`` of the pose at ``t_j − δ`` seen from the state at ``t_j``: ``p_c ≈ p_j − δ v_j``.
        The O(δ²) accelerometer-bias and O(δ) gyro-bias couplings are left out: below 1e-5 of
        ``R`` once the biases have converged, below 2e-3 right after initialisation."""
        if delta_s == 0.0:
            return self._h
        h = self._h.copy()
        h[0, 3] = h[1, 4] = h[2, 5] = -delta_s
        return h

    def _predicted(self, j: int, delta_s: float) -> Measurement:
        """The model's position and yaw at ``t_j − δ``: ``p_j − δ v_j + δ²/2 a`` and
        ``ψ_j − δ ψ̇``, with ``a`` and ``ψ̇`` of the IMU interval that ends at ``t_j`` (held
        constant over it, so from the two stored states; the previous interval's for a
        capture after the newest sample)."""
        hist = self._history
        xj = hist.x[j].tolist()
        px, py, pz, vx, vy, vz = xj[:6]
        if delta_s == 0.0:
            return px, py, pz, xj[YAW]
        ax = ay = az = yaw_rate = 0.0
        if j > hist.lo:
            xk = hist.x[j - 1].tolist()
            inv_dt = 1.0 / (hist.time_of(j) - hist.time_of(j - 1))
            ax, ay, az = (vx - xk[3]) * inv_dt, (vy - xk[4]) * inv_dt, (vz - xk[5]) * inv_dt
            yaw_rate = (xj[YAW] - xk[YAW]) * inv_dt
        d, hd2 = delta_s, 0.5 * delta_s * delta_s
        return (
            px - d * vx + hd2 * ax,
            py - d * vy + hd2 * ay,
            pz - d * vz + hd2 * az,
            xj[YAW] - d * yaw_rate,
        )

    def _measurement(self, pose: MocapPose) -> Measurement | None:
        """``z = (x, y, z, yaw)`` of the pose, or ``None`` if any of it is not finite."""
        px, py, pz = pose.position_m.tolist()
        norm2 = float(pose.quat_wxyz @ pose.quat_wxyz)
        total = px + py + pz + norm2 + pose.t_capture_s + pose.t_arrival_s
        if not (math.isfinite(total) and norm2 > 1e-12):
            return None
        return px, py, pz, pose.yaw_rad

    def _correct(self, j: int, w: Array, e: Array) -> None:
        """Apply the correction found at stored state ``j`` (``dx = W e``, ``dP = W Wᵀ``) to it
        and every later state, the current one included. With ``G = Φ(j→i) W`` the covariance
        correction ``Φ dP Φᵀ = G Gᵀ`` is symmetric positive semi-definite by construction."""
        hist = self._history
        newest = hist.newest
        dx = w @ e
        if j == newest:
            # The current state alone, the usual case (a pose is fused once the IMU has passed
            # its capture): Φ(t_j → t_j) = I, and the batched products below reduce to these
            # (a third of their numpy calls, at 200 Hz).
            hist.x[j] += dx
            hist.p[j] -= w @ w.T
            hist.phi[j] = self._eye
        else:
            sl = slice(j, newest + 1)
            phi = hist.phi[sl] @ model.transition_inverse(hist.phi[j])  # Φ(t_j → t_i), (m, 11, 11)
            hist.x[sl] += phi @ dx
            g = phi @ w
            hist.p[sl] -= g @ g.transpose(0, 2, 1)
            hist.phi[sl] = phi  # re-based on t_j
        p_now = hist.p[newest]
        self._kf.x = hist.x[newest][:, None].copy()
        self._kf.P = 0.5 * (p_now + p_now.T)

    def _reset(self, t_capture_s: float, z: Measurement, nis: float) -> Verdict:
        """``reset_after_rejections`` consecutive poses beyond the gate: the position starts
        again from the last of them (captured at ``t_capture_s``)."""
        logger.warning(
            "%d consecutive mocap poses beyond the gate (NIS %.3g): resetting position",
            self._consecutive_rejections,
            nis,
        )
        assert self._t_s is not None
        self._reset_position(t_capture_s, z, self._t_s)
        return Verdict.INITIALISED

    # ------------------------------------------------------------------ (re)initialise

    def _initialise(self, pose: MocapPose, z: Measurement) -> None:
        cfg = self.config
        t0 = max(pose.t_capture_s, self._prev_imu_t_s)
        sig = [cfg.init_position_sigma_m] * 3 + [cfg.init_velocity_sigma_m_s] * 3
        sig += [cfg.init_accel_bias_sigma_m_s2] * 3
        sig += [cfg.init_yaw_sigma_rad, cfg.init_gyro_bias_sigma_rad_s]
        self._start(t0, model.initial_state(np.array(z[:3]), z[3]), np.diag(np.square(sig)))
        self._last_accepted_capture_s = pose.t_capture_s
        logger.info("initialised from the mocap pose captured at %.6f s", pose.t_capture_s)

    def _reset_position(self, t_capture_s: float, z: Measurement, t_now_s: float) -> None:
        """Position from the pose (at the current time); velocity and bias kept, their
        covariance re-inflated; the yaw pair untouched."""
        cfg = self.config
        x: Array = self._kf.x[:, 0].copy()
        x[POS] = z[:3]
        p = np.zeros((STATE_SIZE, STATE_SIZE))
        p[YAW:, YAW:] = self._kf.P[YAW:, YAW:]
        for block, sigma in (
            (POS, cfg.init_position_sigma_m),
            (VEL, cfg.init_velocity_sigma_m_s),
            (ACC_BIAS, cfg.init_accel_bias_sigma_m_s2),
        ):
            p[block, block] = np.eye(3) * sigma**2
        self._start(t_now_s, x, p)
        self._last_accepted_capture_s = t_capture_s
        self._consecutive_rejections = 0
        self._counts["resets"] += 1
        self._counts["mocap_accepted"] += 1

    def _start(self, t_s: float, x: Array, p: Array) -> None:
        self._t_s = t_s
        self._kf.x = x[:, None].copy()
        self._kf.P = p.copy()
        self._history.reset(t_s, x, p)

    # ------------------------------------------------------------------ queries

    def estimate(self) -> StateEstimate:
        """The current state (at the newest IMU sample); raises before initialisation."""
        if self._t_s is None:
            raise FilterNotInitialisedError("no mocap pose yet: the filter is not initialised")
        x: Array = self._kf.x[:, 0]
        return StateEstimate(
            t_s=self._t_s,
            position_m=x[POS].copy(),
            velocity_m_s=x[VEL].copy(),
            accel_bias_body_m_s2=x[ACC_BIAS].copy(),
            yaw_rad=model.wrap_angle(float(x[YAW])),
            gyro_bias_z_rad_s=float(x[GYRO_BIAS]),
            covariance=np.array(self._kf.P, dtype=np.float64),
        )

    def health(self, now_s: float) -> FilterHealth:
        """Health against the configured thresholds, at the caller's time ``now_s``."""
        cfg = self.config
        age = now_s - self._last_accepted_capture_s
        sigma = math.inf
        reasons: list[str] = []
        if self._t_s is None:
            reasons.append("not initialised")
        else:
            sigma = math.sqrt(max(largest_eigenvalue_sym3(self._kf.P[POS, POS]), 0.0))
            if age > cfg.health_max_mocap_age_s:
                reasons.append(f"no accepted mocap for {age:.3f} s")
            if sigma > cfg.health_max_position_sigma_m:
                reasons.append(f"position sigma {sigma:.4f} m")
            if self._nis_mean > cfg.health_max_nis_mean:
                reasons.append(f"mean NIS {self._nis_mean:.2f}")
            if self._consecutive_rejections >= cfg.health_max_consecutive_rejections:
                reasons.append(f"{self._consecutive_rejections} consecutive gated poses")
        return FilterHealth(
            ok=not reasons,
            reasons=tuple(reasons),
            initialised=self._t_s is not None,
            time_since_mocap_s=age,
            position_sigma_m=sigma,
            nis_mean=self._nis_mean,
            consecutive_rejections=self._consecutive_rejections,
            last_latency_s=self._last_latency_s,
            counts=self.counts,
        )

    def _count(self, key: str, verdict: Verdict) -> Verdict:
        self._counts[key] += 1
        return verdict


class FilterNumericalError(RuntimeError):
    """The innovation covariance lost positive definiteness (a bug, never bad input)."""


def largest_eigenvalue_sym3(m: Array) -> float:
    """The largest eigenvalue of a symmetric 3×3 matrix, in closed form (the trigonometric
    solution of its characteristic cubic, Smith 1961) on floats: the flight app asks for
    the position sigma every period, where ``np.linalg.eigvalsh`` costs some 30 µs of call
    overhead for nine numbers. Agrees with it to ~1e-12 of the spread (``tests``)."""
    rows: list[list[float]] = m.tolist()
    (a, b, c), (_, d, e), (_, _, f) = rows
    off = b * b + c * c + e * e
    if off == 0.0:
        return max(a, d, f)
    q = (a + d + f) / 3.0
    aq, dq, fq = a - q, d - q, f - q
    p = math.sqrt((aq * aq + dq * dq + fq * fq + 2.0 * off) / 6.0)
    # det((m - q I) / p) / 2, clamped against rounding
    det = aq * (dq * fq - e * e) - b * (b * fq - e * c) + c * (b * e - dq * c)
    r = min(max(det / (2.0 * p * p * p), -1.0), 1.0)
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0)


def _whitening(s: Array, r_var: tuple[float, ...]) -> tuple[float, ...]:
    """``M = L⁻¹`` for ``S + R = L Lᵀ`` (``S = H P Hᵀ``), as ``(m00, m10, m11, m20, m21, m22,
    m33)``.

    ``S`` is block diagonal (position 3×3, yaw 1×1), so this is a closed-form 3×3 Cholesky
    and one square root, in floats. ``M y`` is the whitened innovation: ``|M y|²`` is the NIS.
    Only the upper triangle of ``S`` is read.
    """
    (s00, s01, s02, _), (_, s11, s12, _), (_, _, s22, _), (_, _, _, s33) = s.tolist()
    s00, s11, s22, s33 = s00 + r_var[0], s11 + r_var[1], s22 + r_var[2], s33 + r_var[3]
    if not s00 > 0.0 or not s33 > 0.0:
        raise FilterNumericalError(f"innovation covariance not positive: {s00!r}, {s33!r}")
    l00 = math.sqrt(s00)
    l10, l20 = s01 / l00, s02 / l00
    d11 = s11 - l10 * l10
    if not d11 > 0.0:
        raise FilterNumericalError(f"innovation covariance not positive definite: {d11!r}")
    l11 = math.sqrt(d11)
    l21 = (s12 - l20 * l10) / l11
    d22 = s22 - l20 * l20 - l21 * l21
    if not d22 > 0.0:
        raise FilterNumericalError(f"innovation covariance not positive definite: {d22!r}")
    l22 = math.sqrt(d22)
    m00, m11, m22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    m10 = -l10 * m00 * m11
    m21 = -l21 * m11 * m22
    m20 = -(l20 * m00 + l21 * m10) * m22
    return m00, m10, m11, m20, m21, m22, 1.0 / math.sqrt(s33)


__all__ = ["FilterNumericalError", "MocapImuFilter"]
