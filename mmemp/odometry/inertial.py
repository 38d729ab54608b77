"""Learned inertial odometry in the spirit of TLIO (Liu et al., RA-L 2020).

A small 1-D convolutional network reads a window of IMU samples expressed in a *gravity-aligned*
frame and regresses the displacement of the IMU over the window together with a per-axis
standard deviation; the EKF (:mod:`mmemp.odometry.ekf`) uses both as a measurement.

Frames and quantities
---------------------
* Window: ``N = window_s * rate_hz`` IMU samples at times ``t_0 .. t_0 + (N-1) h``; the
  displacement is that of the IMU point from ``t_0`` to ``t_0 + window_s`` (world frame).
* Gravity-aligned frame ``G``: world axes rotated about z by the heading (yaw) of the IMU at the
  window's first sample, ``R_world_G = Rz(yaw(R_world_imu(t_0)))``. Roll and pitch come from the
  orientation estimate (observable through gravity), the heading from nothing the window can
  know, so removing it makes the input independent of the unobservable yaw.
* Inputs ``[6, N]``: angular rate ``G^T R_world_imu omega_imu`` [rad/s] and acceleration
  ``G^T R_world_imu f_imu + g_world`` [m/s^2] (specific force with gravity removed), both with the
  filter's bias estimates subtracted first.
* Target ``[3]``: ``G^T (p(t_0 + window_s) - p(t_0))`` [m]; output log-sigma ``[3]`` per axis of G.

What a vehicle's IMU can and cannot tell
----------------------------------------
TLIO works on people because gait carries speed. A car driving straight at constant speed
reads gravity alone whatever its speed, so the forward displacement over a window is not
observable from the window (only its change through longitudinal acceleration, and in a turn the
speed through ``a_lat = v omega``); the vertical and lateral displacements mostly are. The
network learns exactly that through its heteroscedastic (Gaussian negative log-likelihood)
loss: a large forward sigma on straight windows, small sigmas elsewhere. No speed is given to
it; the EKF gets speed from the VI poses.

Training data
-------------
Simulated IMU streams from random smooth drives (:func:`random_trajectory`): waypoint paths
with random turns at indoor-cart, urban and highway speeds, sampled with the simulator's IMU
model (``simtest.imu.simulate_imu``, bias random walks and white noise of a preset). Inputs get
the errors the filter will have: residual biases after estimation and a small roll/pitch error
in the gravity alignment; windows are also rotated about z at random (yaw augmentation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.odometry.lie import rot_z, so3_exp, yaw_of

if TYPE_CHECKING:
    import torch

    from simtest.motion.trajectory import Trajectory

__all__ = [
    "DEFAULT_WEIGHTS",
    "InertialConfig",
    "InertialModel",
    "gravity_aligned_inputs",
    "make_windows",
    "random_trajectory",
    "train_inertial",
]

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "inertial.pt"
_G = np.array([0.0, 0.0, -9.80665])
_GYRO_SCALE = 0.5  # rad/s; inputs are divided by these so they are of order one
_ACC_SCALE = 3.0  # m/s^2


@dataclass(frozen=True)
class InertialConfig:
    """Window geometry and network width.

    Attributes:
        window_s: window length [s].
        rate_hz: IMU rate [Hz]; ``window_s * rate_hz`` samples per window.
        width: channels of the first convolution (doubles twice).
    """

    window_s: float = 1.0
    rate_hz: float = 200.0
    width: int = 16

    @property
    def n_samples(self) -> int:
        return int(round(self.window_s * self.rate_hz))


def gravity_aligned_inputs(gyro_radps: np.ndarray, accel_mps2: np.ndarray, R_world_imu: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs of one or many windows.

    Args:
        gyro_radps: [..., N, 3] bias-corrected angular rate, IMU frame [rad/s].
        accel_mps2: [..., N, 3] bias-corrected specific force, IMU frame [m/s^2].
        R_world_imu: [..., N, 3, 3] orientation estimate at each sample.

    Returns:
        (inputs [..., 6, N] float32: rate then acceleration in G, scaled; ``R_world_G`` [..., 3, 3]).
    """
    R = np.asarray(R_world_imu, dtype=float)
    G = rot_z(yaw_of(R[..., 0, :, :]))
    RG = np.einsum("...ji,...njk->...nik", G, R)  # G^T R per sample
    w = np.einsum("...nij,...nj->...ni", RG, gyro_radps)
    a = np.einsum("...nij,...nj->...ni", RG, accel_mps2) + _G
    x = np.concatenate([w / _GYRO_SCALE, a / _ACC_SCALE], axis=-1)
    return np.swapaxes(x, -1, -2).astype(np.float32), G


# -- training data --------------------------------------------------------------------------------


def random_trajectory(rng: np.random.Generator, duration_s: float = 40.0) -> Trajectory:
    """A random smooth drive: a waypoint path with random turns and speeds.

    Speed regimes (picked at random): indoor cart 0.3-1.5 m/s, urban 1-14 m/s, highway 12-30 m/s;
    turns of up to ~35 deg between waypoints, with occasional near-stops in the urban regime.
    Planar (z constant, no pitch or roll), as the simulator's scripted egos are.
    """
    from simtest.motion.trajectory import Trajectory, TrajectoryError

    lo, hi = [(0.3, 1.5), (1.0, 14.0), (12.0, 30.0)][rng.choice(3, p=[0.2, 0.55, 0.25])]
    for _ in range(20):
        k = 8
        speeds = rng.uniform(lo, hi, k)
        if hi < 20 and rng.random() < 0.3:
            speeds[rng.integers(1, k - 1)] = rng.uniform(0.0, 0.3)
        mean_v = float(np.mean(speeds))
        seg = rng.uniform(0.6, 1.4, k - 1) * mean_v * duration_s / (k - 1)
        heading = rng.uniform(-math.pi, math.pi) + np.cumsum(rng.normal(0.0, 0.35, k - 1))
        steps = np.stack([np.cos(heading), np.sin(heading)], axis=1) * seg[:, None]
        wp = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)]) + rng.uniform(-50, 50, 2)
        try:
            return Trajectory.from_waypoints(wp, speeds, z_m=0.0)
        except TrajectoryError:
            continue
    raise RuntimeError("could not draw a valid random trajectory")


def make_windows(trajectory: Trajectory, rng: np.random.Generator, config: InertialConfig | None = None,
                 *, stride_s: float = 0.25, preset: str = "consumer", T_body_imu: np.ndarray | None = None,
                 bias_residual: tuple[float, float] = (3e-4, 0.02), tilt_sigma_rad: float = 0.005
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Training windows from one trajectory, with the errors the filter will feed the network.

    Args:
        trajectory: body motion (world frame).
        rng: randomness (IMU noise, residual biases, tilt errors, yaw augmentation).
        config: window geometry.
        stride_s: spacing of window starts [s].
        preset: IMU noise preset.
        T_body_imu: [4, 4] IMU mount (default a 0.5 m high, 0.2 m forward lever arm).
        bias_residual: std of the residual gyro [rad/s] and accel [m/s^2] bias after estimation.
        tilt_sigma_rad: std of the roll/pitch error of the gravity alignment [rad].

    Returns:
        (inputs [W, 6, N] float32, targets [W, 3] float32: displacement in G [m]).
    """
    from simtest.imu import imu_state, load_preset, simulate_imu

    config = config or InertialConfig()
    T_bi = np.eye(4) if T_body_imu is None else np.asarray(T_body_imu, float)
    if T_body_imu is None:
        T_bi[:3, 3] = (0.2, 0.0, 0.5)
    h = 1.0 / config.rate_hz
    n = config.n_samples
    t = np.arange(trajectory.t_start_s, trajectory.t_end_s - 1e-9, h)
    if len(t) < n + 2:
        return np.zeros((0, 6, n), np.float32), np.zeros((0, 3), np.float32)
    imu = simulate_imu(trajectory, T_bi, t, load_preset(preset), rng)
    T_wi, _ = imu_state(trajectory, T_bi, t)
    R, p = T_wi[:, :3, :3], T_wi[:, :3, 3]
    starts = np.arange(0, len(t) - n - 1, max(int(round(stride_s / h)), 1))
    idx = starts[:, None] + np.arange(n)[None, :]
    b_g = imu.gyro_bias_radps[starts] + rng.normal(0, bias_residual[0], (len(starts), 3))
    b_a = imu.accel_bias_mps2[starts] + rng.normal(0, bias_residual[1], (len(starts), 3))
    gyro = imu.gyro_radps[idx] - b_g[:, None]
    acc = imu.accel_mps2[idx] - b_a[:, None]
    tilt = np.zeros((len(starts), 3))
    tilt[:, :2] = rng.normal(0, tilt_sigma_rad, (len(starts), 2))
    Rw = so3_exp(tilt)[:, None] @ R[idx]  # world-side tilt error, one per window
    x, G = gravity_aligned_inputs(gyro, acc, Rw)
    d = np.einsum("wji,wj->wi", G, p[starts + n] - p[starts])
    # yaw augmentation: rotate inputs and target together about z
    psi = rng.uniform(-math.pi, math.pi, len(starts))
    Rz = rot_z(psi)
    x = x.reshape(len(starts), 2, 3, n)
    x = np.einsum("wij,wcjn->wcin", Rz, x).reshape(len(starts), 6, n)
    d = np.einsum("wij,wj->wi", Rz, d)
    return x.astype(np.float32), d.astype(np.float32)


# -- the network ----------------------------------------------------------------------------------


def _build_net(config: InertialConfig):
    import torch
    from torch import nn

    class Block(nn.Module):
        def __init__(self, cin: int, cout: int, stride: int):
            super().__init__()
            self.c1 = nn.Conv1d(cin, cout, 5, stride, 2)
            self.c2 = nn.Conv1d(cout, cout, 5, 1, 2)
            self.n1, self.n2 = nn.GroupNorm(4, cout), nn.GroupNorm(4, cout)
            self.skip = nn.Conv1d(cin, cout, 1, stride)

        def forward(self, x):
            y = torch.relu(self.n1(self.c1(x)))
            return torch.relu(self.n2(self.c2(y)) + self.skip(x))

    class InertialNet(nn.Module):
        """[B, 6, N] gravity-aligned IMU window -> ([B, 3] displacement [m], [B, 3] log sigma)."""

        def __init__(self):
            super().__init__()
            w = config.width
            # 200 Hz -> 50 Hz by averaging (keeps the integral of the signal), then convolutions
            self.stem = nn.Sequential(nn.AvgPool1d(4, 4), nn.Conv1d(6, w, 5, 1, 2), nn.ReLU())
            self.blocks = nn.Sequential(Block(w, w, 2), Block(w, 2 * w, 2), Block(2 * w, 2 * w, 2))
            length = config.n_samples // 4
            for _ in range(3):
                length = (length + 1) // 2
            self.head = nn.Sequential(nn.Flatten(), nn.Linear(2 * w * length, 64), nn.ReLU(), nn.Linear(64, 6))
            # the displacement is mostly a double integral of the acceleration: give the head that
            # integral as a feature too, so the convolutions learn corrections to it
            self.integral = nn.Linear(3, 3, bias=False)

        def forward(self, x):
            out = self.head(self.blocks(self.stem(x)))
            n = x.shape[-1]
            tau = (n - torch.arange(n, dtype=x.dtype) - 0.5) / n  # weight of sample k in a double integral
            dint = (x[:, 3:] * tau).sum(-1) * (_ACC_SCALE * config.window_s**2 / n)
            disp = out[:, :3] + self.integral(dint)
            return disp, out[:, 3:].clamp(-6.0, 3.0)

    return InertialNet()


class InertialModel:
    """A trained inertial network with its configuration: ``predict`` windows, ``save``/``load``.

    Args:
        config: window geometry and width.
        net: a network made by this class (default: freshly initialised).
    """

    def __init__(self, config: InertialConfig | None = None, net=None):
        self.config = config = config or InertialConfig()
        self.net = _build_net(config) if net is None else net
        self.info: dict = {}

    def predict(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """inputs [B, 6, N] (from :func:`gravity_aligned_inputs`) -> (displacement [B, 3] m, sigma [B, 3] m), in G."""
        import torch

        self.net.eval()
        with torch.no_grad():
            d, ls = self.net(torch.as_tensor(np.asarray(inputs, np.float32)))
        return d.numpy().astype(float), np.exp(ls.numpy().astype(float)) * self.sigma_scale

    @property
    def sigma_scale(self) -> np.ndarray:
        """[3] per-axis factor on the network's sigma, from :func:`calibrate_sigma` (ones if never calibrated)."""
        return np.asarray(self.info.get("sigma_scale", [1.0, 1.0, 1.0]), float)

    def save(self, path: str | Path) -> Path:
        from mmemp.odometry.weights_io import save_model

        return save_model(path, self.config, self.net, self.info)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_WEIGHTS) -> InertialModel:
        from mmemp.odometry.weights_io import load_model

        return load_model(cls, InertialConfig, path,
                          "no inertial-odometry weights (train them with `python -m mmemp.odometry.train inertial`)")


def gaussian_nll(d: torch.Tensor, log_sigma: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean per-window negative log-likelihood of a diagonal Gaussian (constant dropped)."""
    return (0.5 * ((target - d) / log_sigma.exp()) ** 2 + log_sigma).sum(-1).mean()


def simulated_windows(n_trajectories: int, rng: np.random.Generator, config: InertialConfig, *,
                      stride_s: float = 0.4, desc: str = "imu windows", progress: bool = True
                      ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(inputs, displacements) of the windows of ``n_trajectories`` random drives, one in four with
    the ``industrial`` IMU preset and the others ``consumer``."""
    from tqdm import tqdm

    return [make_windows(random_trajectory(rng), rng, config, stride_s=stride_s,
                         preset="consumer" if k % 4 else "industrial")
            for k in tqdm(range(n_trajectories), desc=desc, disable=not progress, leave=False)]


def calibrate_sigma(model: InertialModel, n_trajectories: int = 24, *, seed: int = 1000, stride_s: float = 0.4,
                    progress: bool = True) -> InertialModel:
    """Scale the network's sigmas so that its normalised errors have unit variance on fresh drives.

    A Gaussian NLL fit is not calibrated out of the box (the first model's horizontal errors were
    1.2-1.5 sigma on average, and the EKF that trusts it was overconfident: ANEES 10.4 against a
    95 % band of [4.0, 8.3]). The factor per axis is ``sqrt(mean(z^2))`` over windows of
    ``n_trajectories`` random drives drawn with ``seed`` (not the training drives), stored in
    ``model.info['sigma_scale']`` and applied by :meth:`InertialModel.predict`.
    """
    windows = simulated_windows(n_trajectories, np.random.default_rng(seed), model.config, stride_s=stride_s,
                                desc="calibration windows", progress=progress)
    model.info.pop("sigma_scale", None)
    d, s = model.predict(np.concatenate([x for x, _ in windows]))
    z = (d - np.concatenate([y for _, y in windows])) / s
    scale = np.sqrt((z**2).mean(0))
    model.info["sigma_scale"] = scale.tolist()
    model.info["calibration"] = {"windows": int(len(z)), "seed": seed, "raw_mean_sq_normalised_error": (z**2).mean(0)
                                 .tolist(), "within_1sigma_after": (np.abs(z / scale) < 1).mean(0).tolist()}
    return model


def train_inertial(n_trajectories: int = 120, *, seed: int = 0, config: InertialConfig | None = None,
                   epochs: int = 16, mse_epochs: int = 4, batch: int = 256, lr: float = 3e-3, stride_s: float = 0.4,
                   progress: bool = True) -> InertialModel:
    """Train the inertial network on simulated IMU streams.

    The first ``mse_epochs`` use the squared error (the displacement first, as TLIO does), the rest
    the Gaussian negative log-likelihood (displacement and uncertainty together). One trajectory in
    eight is held out for validation; ``model.info`` records its per-axis RMSE, the fraction of
    errors within 1 and 2 sigma, and the mean squared normalised error (1 when calibrated).
    """
    import torch
    from tqdm import tqdm

    config = config or InertialConfig()
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    windows = simulated_windows(n_trajectories, rng, config, stride_s=stride_s, progress=progress)
    xs = [w for k, w in enumerate(windows) if k % 8 != 7]
    val = [w for k, w in enumerate(windows) if k % 8 == 7]
    X = torch.as_tensor(np.concatenate([a for a, _ in xs]))
    Y = torch.as_tensor(np.concatenate([b for _, b in xs]))
    Xv = torch.as_tensor(np.concatenate([a for a, _ in val]))
    Yv = torch.as_tensor(np.concatenate([b for _, b in val]))
    model = InertialModel(config)
    net = model.net
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * math.ceil(len(X) / batch))
    for ep in tqdm(range(epochs), desc="train", disable=not progress, leave=False):
        net.train()
        perm = torch.randperm(len(X))
        for i in range(0, len(X), batch):
            j = perm[i:i + batch]
            d, ls = net(X[j])
            loss = ((d - Y[j]) ** 2).sum(-1).mean() if ep < mse_epochs else gaussian_nll(d, ls, Y[j])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            sched.step()
    d, s = model.predict(Xv.numpy())
    e = d - Yv.numpy()
    z = e / s
    model.info = {"n_train_windows": len(X), "n_val_windows": len(Xv), "seed": seed,
                  "val_rmse_m": np.sqrt((e**2).mean(0)).tolist(), "val_median_sigma_m": np.median(s, 0).tolist(),
                  "val_within_1sigma": (np.abs(z) < 1).mean(0).tolist(),
                  "val_within_2sigma": (np.abs(z) < 2).mean(0).tolist(),
                  "val_mean_sq_normalised_error": (z**2).mean(0).tolist()}
    return calibrate_sigma(model, seed=seed + 1000, stride_s=stride_s, progress=progress)
