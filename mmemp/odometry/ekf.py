"""EKF fusing drifting VI poses with learned inertial displacements: pseudo-ground-truth transforms.

State (nominal) and error state
-------------------------------
``R`` = R_world_imu, ``v``, ``p`` (IMU point, world), gyro and accel biases ``b_g``, ``b_a``, and
the VI odometry's relative scale error ``s``; the error state (16) is ``(dtheta, dv, dp, db_g,
db_a, ds)`` with ``R = R_hat exp([dtheta]x)`` (right perturbation, :mod:`mmemp.odometry.lie`).
Stochastic clones ``(R, p)`` (6 error dims each) are taken at every radar frame and kept while a
measurement may still need them (TLIO's scheme).

Propagation: the IMU, bias-corrected, integrated sample by sample (trapezoid); covariance with the
preset's white-noise and bias random-walk densities.

Measurements at each radar frame k:

* **VI relative pose** between frames k-1 and k, in the VI body frame of k-1:
  ``R_v(k-1)^T R_v(k)`` and ``(1 + s) R_v(k-1)^T (p_v(k) - p_v(k-1))``. Under the drift model of
  :mod:`mmemp.recon.pose_source` the yaw drift cancels from a relative translation (to first
  order) and leaves a white rotation error about world z; the scale drift is a slowly varying
  bias, so it is a state, not noise. Noise: ``sigma_p^2 dt`` per translation axis and
  ``sigma_psi^2 dt`` about world z (plus small floors).
* **Learned displacement** (TLIO): the network's ``G^T (p_k - p_{k-m})`` over the window of
  ``m`` radar periods ending at frame k, with G the gravity-aligned yaw frame of the clone at
  k-m, and its predicted per-axis sigma as noise. The network reads the IMU rotated with the
  filter's own orientations and bias estimates, as in TLIO.

Jacobians are taken numerically on the error state (central differences), which keeps the
measurement models readable; the state is small (16 + 6 x clones).

Outputs (:class:`FusedTrajectory`): IMU and radar poses at the radar frames, their covariance,
and the paper-convention relative transforms ``T_p^c`` between consecutive radar frames with
their 6x6 covariances: the pseudo ground truth ``T_truth`` that supervises the radar network.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mmemp.odometry.lie import T_inv, hat, make_T, rot_z, so3_exp, so3_log, yaw_of

__all__ = ["EkfConfig", "FusedTrajectory", "ImuVioEkf", "fuse"]

_G = np.array([0.0, 0.0, -9.80665])
_NX = 16


@dataclass(frozen=True)
class EkfConfig:
    """Noise models and switches.

    Attributes:
        gyro_noise, accel_noise: white-noise densities [rad/s/sqrt(Hz)], [m/s^2/sqrt(Hz)].
        gyro_bias_rw, accel_bias_rw: bias random-walk densities.
        gyro_bias_sigma, accel_bias_sigma: initial bias uncertainty.
        vio_position_rw, vio_yaw_rw, vio_scale_rw: the VI drift densities (m/sqrt(s), rad/sqrt(s),
            1/sqrt(s)).
        vio_floor_m, vio_floor_rad: noise floors of a VI relative pose [m], [rad].
        use_vio, use_network: which measurements to apply.
        network_sigma_scale: factor on the network's sigmas (1: as predicted).
        network_stride_frames: radar frames between network updates; None: one window length, so
            that the windows do not overlap. Overlapping windows share most of their IMU samples and
            their errors: an update at every frame with 1 s windows counted the same information ten
            times, and the filter was overconfident (ANEES 10.4 against a 95 % band of [4.0, 8.3]).
        init_velocity_sigma: initial velocity uncertainty [m/s].
    """

    gyro_noise: float = 1.4e-4
    accel_noise: float = 1.0e-3
    gyro_bias_rw: float = 3.0e-5
    accel_bias_rw: float = 4.0e-4
    gyro_bias_sigma: float = 1.7e-3
    accel_bias_sigma: float = 0.05
    vio_position_rw: float = 0.01
    vio_yaw_rw: float = 1.0e-3
    vio_scale_rw: float = 1.5e-3
    vio_floor_m: float = 2e-4
    vio_floor_rad: float = 2e-5
    use_vio: bool = True
    use_network: bool = True
    network_sigma_scale: float = 1.0
    network_stride_frames: int | None = None
    init_velocity_sigma: float = 0.05

    @classmethod
    def for_imu_preset(cls, name: str, **kw) -> EkfConfig:
        """Densities from a ``simtest.imu`` preset (consumer, industrial)."""
        from simtest.imu import load_preset

        p = load_preset(name)
        return cls(gyro_noise=p.gyro_noise_density_rad_s_rthz, accel_noise=p.accel_noise_density_m_s2_rthz,
                   gyro_bias_rw=p.gyro_bias_rw_rad_s2_rthz, accel_bias_rw=p.accel_bias_rw_m_s3_rthz,
                   gyro_bias_sigma=p.gyro_bias_sigma_rad_s, accel_bias_sigma=p.accel_bias_sigma_m_s2, **kw)


@dataclass
class FusedTrajectory:
    """Filter output at the radar frames (K frames).

    Attributes:
        time_s: [K] radar frame times [s].
        T_world_imu: [K, 4, 4] IMU poses.
        T_world_radar: [K, 4, 4] radar poses (``T_world_imu @ T_imu_radar``).
        pose_cov: [K, 6, 6] covariance of the pose error (dtheta, dp) at each frame.
        T_rel: [K-1, 4, 4] radar ``T_p^c`` from frame k-1 to k (the pseudo ground truth).
        T_rel_cov: [K-1, 6, 6] covariance of its error ``log(T_true^-1 T_est)`` ordered
            (rotation, translation), radar frame k.
        scale_error: [K] estimated VI scale error.
        n_network_updates: network measurements applied.
    """

    time_s: np.ndarray
    T_world_imu: np.ndarray
    T_world_radar: np.ndarray
    pose_cov: np.ndarray
    T_rel: np.ndarray
    T_rel_cov: np.ndarray
    scale_error: np.ndarray
    n_network_updates: int = 0
    info: dict = field(default_factory=dict)


@dataclass
class _Clone:
    R: np.ndarray
    p: np.ndarray
    col: int  # first column of its 6 error dims in P
    frame: int


class ImuVioEkf:
    """The filter. Use :func:`fuse` for a whole sequence; the class is the step-by-step form.

    Args:
        config: noise models.
        R0, p0, v0: initial IMU orientation [3, 3], position [3] and velocity [3] (world).
        pose_sigma: initial (rotation rad, position m) uncertainty.
    """

    def __init__(self, config: EkfConfig, R0: np.ndarray, p0: np.ndarray, v0: np.ndarray,
                 pose_sigma: tuple[float, float] = (1e-4, 1e-3)):
        c = config
        self.c = c
        self.R, self.p, self.v = np.array(R0, float), np.array(p0, float), np.array(v0, float)
        self.bg, self.ba, self.s = np.zeros(3), np.zeros(3), 0.0
        sig = np.concatenate([[pose_sigma[0]] * 3, [c.init_velocity_sigma] * 3, [pose_sigma[1]] * 3,
                              [c.gyro_bias_sigma] * 3, [c.accel_bias_sigma] * 3, [1e-4]])
        self.P = np.diag(sig**2)
        self.clones: list[_Clone] = []

    # -- propagation --------------------------------------------------------------------------
    def propagate(self, h: float, w0: np.ndarray, w1: np.ndarray, f0: np.ndarray, f1: np.ndarray) -> None:
        """One IMU interval of length h [s] between samples (gyro w, specific force f, IMU frame)."""
        c = self.c
        wa, wb = w0 - self.bg, w1 - self.bg
        fa, fb = f0 - self.ba, f1 - self.ba
        phi = 0.5 * h * (wa + wb) + (h * h / 12.0) * np.cross(wa, wb)
        dR = so3_exp(phi)
        R0 = self.R
        R1 = R0 @ dR
        a0 = R0 @ fa + _G
        a1 = R1 @ fb + _G
        self.p = self.p + h * self.v + (h * h / 6.0) * (2.0 * a0 + a1)
        self.v = self.v + 0.5 * h * (a0 + a1)
        self.R = R1
        w, f = 0.5 * (wa + wb), 0.5 * (fa + fb)
        Fx = np.eye(_NX)
        Fx[0:3, 0:3] = dR.T
        Fx[0:3, 9:12] = -h * np.eye(3)
        Fx[3:6, 0:3] = -h * R0 @ hat(f)
        Fx[3:6, 12:15] = -h * R0
        Fx[6:9, 3:6] = h * np.eye(3)
        Fx[6:9, 0:3] = -0.5 * h * h * R0 @ hat(f)
        Fx[6:9, 12:15] = -0.5 * h * h * R0
        del w
        q = np.concatenate([[c.gyro_noise**2 * h] * 3, [c.accel_noise**2 * h] * 3, [c.accel_noise**2 * h**3 / 3] * 3,
                            [c.gyro_bias_rw**2 * h] * 3, [c.accel_bias_rw**2 * h] * 3, [c.vio_scale_rw**2 * h]])
        P = self.P
        P[:_NX, :_NX] = Fx @ P[:_NX, :_NX] @ Fx.T + np.diag(q)
        if P.shape[0] > _NX:
            P[:_NX, _NX:] = Fx @ P[:_NX, _NX:]
            P[_NX:, :_NX] = P[:_NX, _NX:].T

    # -- clones ------------------------------------------------------------------------------
    def clone(self, frame: int) -> None:
        """Append a clone of the current (R, p) and its error columns."""
        n = self.P.shape[0]
        J = np.zeros((6, n))
        J[0:3, 0:3] = np.eye(3)
        J[3:6, 6:9] = np.eye(3)
        P = np.zeros((n + 6, n + 6))
        P[:n, :n] = self.P
        P[n:, :n] = J @ self.P
        P[:n, n:] = P[n:, :n].T
        P[n:, n:] = J @ self.P @ J.T
        self.P = P
        self.clones.append(_Clone(self.R.copy(), self.p.copy(), n, frame))

    def drop_clones_before(self, frame: int) -> None:
        keep = [c for c in self.clones if c.frame >= frame]
        if len(keep) == len(self.clones):
            return
        idx = list(range(_NX))
        for c in keep:
            idx.extend(range(c.col, c.col + 6))
        self.P = self.P[np.ix_(idx, idx)]
        col = _NX
        for c in keep:
            c.col = col
            col += 6
        self.clones = keep

    def get_clone(self, frame: int) -> _Clone:
        for c in self.clones:
            if c.frame == frame:
                return c
        raise KeyError(frame)

    # -- updates -----------------------------------------------------------------------------
    def _inject(self, dx: np.ndarray) -> None:
        self.R = self.R @ so3_exp(dx[0:3])
        self.v = self.v + dx[3:6]
        self.p = self.p + dx[6:9]
        self.bg = self.bg + dx[9:12]
        self.ba = self.ba + dx[12:15]
        self.s = self.s + dx[15]
        for c in self.clones:
            c.R = c.R @ so3_exp(dx[c.col:c.col + 3])
            c.p = c.p + dx[c.col + 3:c.col + 6]

    def _snapshot(self):
        return (self.R.copy(), self.v.copy(), self.p.copy(), self.bg.copy(), self.ba.copy(), self.s,
                [(c.R.copy(), c.p.copy()) for c in self.clones])

    def _restore(self, snap) -> None:
        self.R, self.v, self.p, self.bg, self.ba, self.s, cl = snap
        self.R, self.v, self.p, self.bg, self.ba = (x.copy() for x in (self.R, self.v, self.p, self.bg, self.ba))
        for c, (R, p) in zip(self.clones, cl):
            c.R, c.p = R.copy(), p.copy()

    def update(self, residual: Callable[[], np.ndarray], Rn: np.ndarray, cols: np.ndarray, eps: float = 1e-6
               ) -> tuple[np.ndarray, np.ndarray]:
        """EKF update with a residual ``z - h(x)`` evaluated on the current nominal state.

        Args:
            residual: function of the (temporarily perturbed) nominal state returning [m].
            Rn: [m, m] measurement noise covariance.
            cols: error-state columns the measurement depends on (the rest of H is zero).
            eps: finite-difference step.

        Returns:
            (innovation [m], its covariance S [m, m]).
        """
        r0 = residual()
        n = self.P.shape[0]
        H = np.zeros((len(r0), n))
        snap = self._snapshot()
        for col in cols:
            dx = np.zeros(n)
            dx[col] = eps
            self._inject(dx)
            rp = residual()
            self._restore(snap)
            dx[col] = -eps
            self._inject(dx)
            rm = residual()
            self._restore(snap)
            H[:, col] = -(rp - rm) / (2 * eps)  # residual = z - h: dh = -dresidual
        S = H @ self.P @ H.T + Rn
        K = np.linalg.solve(S, H @ self.P).T
        self._inject(K @ r0)
        IKH = np.eye(n) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ Rn @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        return r0, S

    def clone_cols(self, c: _Clone) -> list[int]:
        return list(range(c.col, c.col + 6))


def _vio_update(f: ImuVioEkf, prev: _Clone, T_v_prev: np.ndarray, T_v_cur: np.ndarray, T_imu_vio: np.ndarray,
                dt: float, config: EkfConfig) -> None:
    """VI relative-pose update between clone ``prev`` and the current state (see the module doc)."""
    Rv0, pv0 = T_v_prev[:3, :3], T_v_prev[:3, 3]
    Rv1, pv1 = T_v_cur[:3, :3], T_v_cur[:3, 3]
    z_rot = Rv0.T @ Rv1
    z_t = Rv0.T @ (pv1 - pv0)
    R_iv, t_iv = T_imu_vio[:3, :3], T_imu_vio[:3, 3]

    def residual() -> np.ndarray:
        Ra, pa = prev.R @ R_iv, prev.p + prev.R @ t_iv
        Rb, pb = f.R @ R_iv, f.p + f.R @ t_iv
        h_rot = Ra.T @ Rb
        h_t = (1.0 + f.s) * (Ra.T @ (pb - pa))
        return np.concatenate([so3_log(h_rot.T @ z_rot), z_t - h_t])

    # the white part of the VI error: yaw increment about world z (in the body frame of k) and the
    # position random walk (in the body frame of k-1)
    ez = (f.R @ R_iv).T @ np.array([0.0, 0.0, 1.0])
    Rn = np.zeros((6, 6))
    Rn[:3, :3] = config.vio_yaw_rw**2 * dt * np.outer(ez, ez) + config.vio_floor_rad**2 * np.eye(3)
    Rn[3:, 3:] = (config.vio_position_rw**2 * dt + config.vio_floor_m**2) * np.eye(3)
    cols = [*range(0, 3), *range(6, 9), 15, *f.clone_cols(prev)]
    f.update(residual, Rn, np.array(cols))


def _network_update(f: ImuVioEkf, start: _Clone, disp: np.ndarray, sigma: np.ndarray) -> None:
    def residual() -> np.ndarray:
        G = rot_z(yaw_of(start.R))
        return disp - G.T @ (f.p - start.p)

    cols = [*range(6, 9), *f.clone_cols(start)]
    f.update(residual, np.diag(sigma**2), np.array(cols))


def fuse(imu_t_s: np.ndarray, gyro_radps: np.ndarray, accel_mps2: np.ndarray, frame_times_s: np.ndarray,
         T_world_vio: np.ndarray | None, T_imu_vio: np.ndarray, T_imu_radar: np.ndarray, *,
         config: EkfConfig | None = None, network=None, init: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
         ) -> FusedTrajectory:
    """Run the filter over a sequence.

    Args:
        imu_t_s: [M] IMU sample times [s], uniformly spaced, covering the frame times.
        gyro_radps, accel_mps2: [M, 3] measured angular rate and specific force (IMU frame).
        frame_times_s: [K] radar frame times [s]; each should coincide with an IMU sample (else
            the nearest sample is used).
        T_world_vio: [K, 4, 4] VI poses of the VI body frame at the frame times (drifting), or None
            for an inertial(-network)-only run.
        T_imu_vio: [4, 4] the VI body frame in the IMU frame.
        T_imu_radar: [4, 4] the radar in the IMU frame.
        config: noise models; ``config.use_network`` needs ``network``.
        network: an :class:`~mmemp.odometry.inertial.InertialModel` (None: no network updates).
        init: (R0 [3, 3], p0 [3], v0 [3]) of the IMU at the first frame; default from the first two
            VI poses.

    Returns:
        The fused trajectory at the frame times.
    """
    from mmemp.odometry.inertial import gravity_aligned_inputs

    config = config or EkfConfig()
    t = np.asarray(imu_t_s, float)
    ft = np.asarray(frame_times_s, float)
    kidx = np.searchsorted(t, ft - 1e-9)
    kidx = np.clip(kidx, 0, len(t) - 1)
    use_vio = config.use_vio and T_world_vio is not None
    if init is None:
        if T_world_vio is None:
            raise ValueError("an inertial-only run needs init=(R0, p0, v0)")
        T0 = T_world_vio[0] @ T_inv(T_imu_vio)
        T1 = T_world_vio[1] @ T_inv(T_imu_vio)
        init = (T0[:3, :3], T0[:3, 3], (T1[:3, 3] - T0[:3, 3]) / (ft[1] - ft[0]))
    f = ImuVioEkf(config, *init)
    use_net = config.use_network and network is not None
    m_frames = 0
    if use_net:
        period = float(np.median(np.diff(ft)))
        m_frames = int(round(network.config.window_s / period))
        n_win = network.config.n_samples
        stride = max(1, int(config.network_stride_frames or m_frames))
    R_hist = np.zeros((len(t), 3, 3))
    R_hist[kidx[0]] = f.R
    K = len(ft)
    T_wi = np.zeros((K, 4, 4))
    cov = np.zeros((K, 6, 6))
    scale = np.zeros(K)
    T_rel = np.zeros((max(K - 1, 0), 4, 4))
    T_rel_cov = np.zeros((max(K - 1, 0), 6, 6))
    n_net = 0
    T_ri = T_inv(T_imu_radar)
    for k in range(K):
        if k > 0:
            for j in range(kidx[k - 1], kidx[k]):
                f.propagate(t[j + 1] - t[j], gyro_radps[j], gyro_radps[j + 1], accel_mps2[j], accel_mps2[j + 1])
                R_hist[j + 1] = f.R
            dt = ft[k] - ft[k - 1]
            if use_vio:
                _vio_update(f, f.get_clone(k - 1), T_world_vio[k - 1], T_world_vio[k], T_imu_vio, dt, config)
            if use_net and k >= m_frames and kidx[k] - n_win >= 0 and (k - m_frames) % stride == 0:
                j1 = kidx[k]
                j0 = j1 - n_win
                start = f.get_clone(k - m_frames)
                x, _ = gravity_aligned_inputs(gyro_radps[j0:j1] - f.bg, accel_mps2[j0:j1] - f.ba, R_hist[j0:j1])
                d, s = network.predict(x[None])
                _network_update(f, start, d[0], s[0] * config.network_sigma_scale)
                n_net += 1
            # relative transform of the radar from k-1 to k, and its covariance
            prev = f.get_clone(k - 1)
            cols = np.array([*range(0, 3), *range(6, 9), *f.clone_cols(prev)])

            def rel() -> np.ndarray:
                return T_inv(make_T(f.R, f.p) @ T_imu_radar) @ make_T(prev.R, prev.p) @ T_imu_radar  # noqa: B023

            T_rel[k - 1] = rel()
            J = np.zeros((6, len(cols)))
            snap = f._snapshot()
            n = f.P.shape[0]
            for a, col in enumerate(cols):
                dx = np.zeros(n)
                dx[col] = 1e-6
                f._inject(dx)
                E = T_inv(T_rel[k - 1]) @ rel()
                f._restore(snap)
                J[:, a] = np.concatenate([so3_log(E[:3, :3]), E[:3, 3]]) / 1e-6
            T_rel_cov[k - 1] = J @ f.P[np.ix_(cols, cols)] @ J.T
        R_hist[kidx[k]] = f.R
        T_wi[k] = make_T(f.R, f.p)
        cov[k] = f.P[np.ix_([0, 1, 2, 6, 7, 8], [0, 1, 2, 6, 7, 8])]
        scale[k] = f.s
        f.clone(k)
        f.drop_clones_before(k - max(m_frames, 1))
    return FusedTrajectory(ft, T_wi, T_wi @ T_imu_radar[None], cov, T_rel, T_rel_cov, scale, n_net,
                           {"imu_rate_hz": float(1.0 / np.median(np.diff(t))), "window_frames": m_frames,
                            "T_radar_imu": T_ri.tolist()})
