"""Radar scene flow and ego-motion from two consecutive point clouds (in the spirit of CMFlow).

Given the previous cloud ``P`` (frame p) and the current cloud ``C`` (frame c), the network
predicts for every point of P a scene flow ``f_i`` (so that ``p_i + f_i`` is where the point is
in frame-c coordinates) and a moving probability ``m_i``. The ego-motion ``T_p^c`` follows from
weighted Kabsch between ``p_i`` and ``p_i + f_i`` with weights ``1 - m_i``
(:func:`~mmemp.odometry.kabsch.kabsch_torch`, reflection fixed), so the transform is
differentiable and trained end to end.

Network (CPU-sized: a few hundred points, ~60 k parameters)
------------------------------------------------------------
* per-point input: position / 20 m, radial velocity / 10 m/s, SNR / 30 dB, and the Doppler
  residual of the point against a least-squares ego velocity fitted to the cloud's radial
  velocities (a static point obeys ``v_r = u . v_radar``; this is the cross-modal cue CMFlow
  takes from odometry, here from the radar itself);
* a shared encoder (point MLP + k-nearest-neighbour edge convolution) for both clouds;
* a cost volume: for each point of P, its k nearest points of C, their features and offsets;
* a head on [own features, cost features, global max feature] -> flow (3) and a moving logit.

Doppler prior. The flow is predicted as a residual on the rigid translation that the previous
cloud's own Doppler ego velocity implies over the pair's time step: ``f_i = -v_radar dt + df_i``,
and the cost volume looks for each point's neighbours around ``p_i - v_radar dt``. Without it the
network has to infer a translation from geometry alone and cannot know the time step (pairs 0.1 s
and 0.2 s apart look alike): the first model, trained that way, was off by 25-60 cm per frame at
5-12 m/s, worse than ICP. The time step is an input of :meth:`FlowModel.estimate`.

Losses (:func:`flow_losses`)
----------------------------
* the paper's transformation loss ``L_trans = mean_i ||(R^T R_hat - I) p_i + t - t_hat||``
  against the pseudo-ground-truth ``T`` (from the EKF, :mod:`mmemp.odometry.ekf`);
* a static-flow loss: ``p_i + f_i`` should be ``T p_i`` for points the pseudo labels call
  static (robust, Huber);
* binary cross-entropy of ``m_i`` against moving pseudo labels: a point whose radial velocity
  departs from the one ``T``'s ego velocity predicts for a static point by more than a margin is
  moving (CMFlow's odometry-derived moving labels). No truth object labels are used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmemp.baselines.ego_velocity import doppler_ego_velocity
from mmemp.odometry.kabsch import kabsch_torch

__all__ = ["DEFAULT_WEIGHTS", "FlowConfig", "FlowModel", "FlowResult", "doppler_ego_velocity", "flow_losses",
           "moving_labels", "train_flow"]

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "sceneflow.pt"


@dataclass(frozen=True)
class FlowConfig:
    """Network size and input handling.

    Attributes:
        max_points: clouds are subsampled (highest SNR first) to at most this many points.
        k: neighbours in the edge convolution and the cost volume.
        width: feature width.
        moving_margin_mps: radial-velocity residual above which a point is labelled moving [m/s].
    """

    max_points: int = 256
    k: int = 8
    width: int = 32
    moving_margin_mps: float = 0.5
    doppler_prior: bool = True


@dataclass(frozen=True)
class FlowResult:
    """Network output for one pair of clouds.

    Attributes:
        flow_m: [N, 3] scene flow of each previous-frame point, so ``p + flow`` is in frame c [m].
        moving_prob: [N] probability that the point moves.
        T_pc: [4, 4] ego-motion ``T_p^c`` (maps frame-p points into frame c).
        index: [N] indices of the used points in the previous cloud (after subsampling).
    """

    flow_m: np.ndarray
    moving_prob: np.ndarray
    T_pc: np.ndarray
    index: np.ndarray


def moving_labels(xyz_m: np.ndarray, radial_velocity_mps: np.ndarray, v_radar_mps: np.ndarray,
                  margin_mps: float = 0.5) -> np.ndarray:
    """Pseudo labels [N] bool: radial velocity off the static prediction ``u . v_radar`` by > margin."""
    x = np.asarray(xyz_m, float)
    u = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-6)
    return np.abs(np.asarray(radial_velocity_mps, float) - u @ np.asarray(v_radar_mps, float)) > margin_mps


def _features(xyz: np.ndarray, vr: np.ndarray, snr: np.ndarray) -> np.ndarray:
    _, res = doppler_ego_velocity(xyz, vr)
    return np.column_stack([xyz / 20.0, vr / 10.0, snr / 30.0, np.clip(res, -10, 10) / 2.0]).astype(np.float32)


def _subsample(n: int, snr: np.ndarray, max_points: int, rng: np.random.Generator | None) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    if rng is None:
        return np.sort(np.argsort(-np.asarray(snr))[:max_points])
    return np.sort(rng.choice(n, max_points, replace=False))


def _build_net(cfg: FlowConfig):
    import torch
    from torch import nn

    w, k = cfg.width, cfg.k

    def mlp(*dims):
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        return nn.Sequential(*layers)

    def knn(q, r, kk):  # q [B, N, 3], r [B, M, 3], r padded rows masked by large coordinates
        d = torch.cdist(q, r)
        return d.topk(min(kk, r.shape[1]), dim=-1, largest=False).indices  # [B, N, k]

    def gather(x, idx):  # x [B, M, C], idx [B, N, k] -> [B, N, k, C]
        B, N, K = idx.shape
        return torch.gather(x, 1, idx.reshape(B, N * K, 1).expand(-1, -1, x.shape[-1])).reshape(B, N, K, -1)

    class FlowNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.point = mlp(6, w, w)
            self.edge = mlp(2 * w + 3, 2 * w, 2 * w)
            self.cost = mlp(4 * w + 3 + 1, 2 * w, 2 * w)
            self.head = nn.Sequential(mlp(8 * w, 2 * w, w), nn.Linear(w, 4))
            # zero flow residual at the start: an untrained network reproduces the Doppler prior
            nn.init.zeros_(self.head[-1].weight)
            nn.init.zeros_(self.head[-1].bias)

        def encode(self, x, feat):
            h = self.point(feat)
            idx = knn(x, x, k)
            e = torch.cat([h[:, :, None].expand(-1, -1, idx.shape[-1], -1), gather(h, idx),
                           gather(x, idx) - x[:, :, None]], -1)
            return self.edge(e).max(2).values

        def forward(self, xp, fp, xc, fc, mp=None, mc=None, base=None):
            """xp [B, N, 3] (m), fp [B, N, 6]; xc [B, M, 3], fc [B, M, 6]; masks [B, N], [B, M] (1 valid);
            base [B, 3]: the prior translation added to every point's flow (m)."""
            big = 1e4
            if base is None:
                base = torch.zeros(xp.shape[0], 3)
            xp = xp + base[:, None]  # neighbours are looked for where the prior puts each point
            if mc is not None:
                xc = xc + (1 - mc)[..., None] * big
            if mp is not None:
                xp_k = xp + (1 - mp)[..., None] * big
            else:
                xp_k = xp
            gp = self.encode(xp_k, fp)
            gc = self.encode(xc, fc)
            idx = knn(xp_k, xc, k)
            off = gather(xc, idx) - xp[:, :, None]
            off = off.clamp(-20, 20)
            dv = gather(fc[..., 3:4], idx) - fp[:, :, None, 3:4]
            c = self.cost(torch.cat([gp[:, :, None].expand(-1, -1, idx.shape[-1], -1), gather(gc, idx), off / 5.0,
                                     dv], -1)).max(2).values
            g = torch.cat([gp, c], -1)
            if mp is not None:
                g_glob = (g - (1 - mp)[..., None] * big).max(1).values
            else:
                g_glob = g.max(1).values
            out = self.head(torch.cat([g, g_glob[:, None].expand(-1, g.shape[1], -1)], -1))
            return out[..., :3] * 2.0 + base[:, None], out[..., 3]

    return FlowNet()


def _batch(pairs: list[dict], device=None):
    import torch

    B = len(pairs)
    N = max(len(p["xp"]) for p in pairs)
    M = max(len(p["xc"]) for p in pairs)
    out = {"xp": torch.zeros(B, N, 3), "fp": torch.zeros(B, N, 6), "mp": torch.zeros(B, N),
           "xc": torch.zeros(B, M, 3), "fc": torch.zeros(B, M, 6), "mc": torch.zeros(B, M),
           "mov": torch.zeros(B, N), "base": torch.zeros(B, 3)}
    for b, p in enumerate(pairs):
        n, m = len(p["xp"]), len(p["xc"])
        out["xp"][b, :n] = torch.as_tensor(p["xp"], dtype=torch.float32)
        out["fp"][b, :n] = torch.as_tensor(p["fp"])
        out["mp"][b, :n] = 1
        out["xc"][b, :m] = torch.as_tensor(p["xc"], dtype=torch.float32)
        out["fc"][b, :m] = torch.as_tensor(p["fc"])
        out["mc"][b, :m] = 1
        if "base" in p:
            out["base"][b] = torch.as_tensor(p["base"], dtype=torch.float32)
        if "mov" in p:
            out["mov"][b, :n] = torch.as_tensor(p["mov"], dtype=torch.float32)
    if "T" in pairs[0]:
        T = torch.as_tensor(np.stack([p["T"] for p in pairs]), dtype=torch.float32)
        out["R"], out["t"] = T[:, :3, :3], T[:, :3, 3]
    return out


def _rigid(net, b):
    import torch

    flow, logit = net(b["xp"], b["fp"], b["xc"], b["fc"], b["mp"], b["mc"], b["base"])
    prob = torch.sigmoid(logit)
    w = (1 - prob) * b["mp"]
    R, t = kabsch_torch(b["xp"], b["xp"] + flow, w)
    return flow, logit, prob, R, t


def flow_losses(b: dict, flow, logit, R_hat, t_hat) -> dict:
    """The training losses (see the module doc) of a batch; each a scalar tensor."""
    import torch

    mp, R, t, xp = b["mp"], b["R"], b["t"], b["xp"]
    nvalid = mp.sum(1).clamp(min=1)
    A = R.transpose(-1, -2) @ R_hat - torch.eye(3)
    e = torch.einsum("bij,bnj->bni", A, xp) + (t - t_hat)[:, None]
    l_trans = ((e.norm(dim=-1) * mp).sum(1) / nvalid).mean()
    target = torch.einsum("bij,bnj->bni", R, xp) + t[:, None] - xp
    static = mp * (1 - b["mov"])
    hub = torch.nn.functional.huber_loss(flow, target, reduction="none", delta=0.5).sum(-1)
    l_flow = ((hub * static).sum(1) / static.sum(1).clamp(min=1)).mean()
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logit, b["mov"], reduction="none")
    l_mov = ((bce * mp).sum(1) / nvalid).mean()
    return {"trans": l_trans, "flow": l_flow, "moving": l_mov, "total": l_trans + l_flow + 0.2 * l_mov}


class FlowModel:
    """The trained network: :meth:`estimate` one pair, :meth:`save` / :meth:`load`."""

    def __init__(self, config: FlowConfig | None = None, net=None):
        self.config = config = config or FlowConfig()
        self.net = _build_net(config) if net is None else net
        self.info: dict = {}

    def prepare(self, xyz_m: np.ndarray, radial_velocity_mps: np.ndarray, snr_db: np.ndarray,
                rng: np.random.Generator | None = None) -> dict:
        """One cloud's network input (subsampled): {'x' [n, 3], 'f' [n, 6], 'index' [n], 'v' [3]} with
        'v' the radar velocity fitted to the cloud's radial velocities (radar frame) [m/s]."""
        idx = _subsample(len(xyz_m), snr_db, self.config.max_points, rng)
        x = np.asarray(xyz_m, float)[idx]
        vr = np.asarray(radial_velocity_mps, float)[idx]
        v = doppler_ego_velocity(x, vr)[0] if self.config.doppler_prior else np.zeros(3)
        return {"x": x, "f": _features(x, vr, np.asarray(snr_db)[idx]), "index": idx, "v": v}

    def prior(self, prev: dict, dt_s: float) -> np.ndarray:
        """[3] the prior translation of the flow: the previous cloud's Doppler velocity over dt [m]."""
        if not dt_s > 0:
            raise ValueError(f"the time step between the clouds must be > 0 s, got {dt_s}")
        return -np.asarray(prev["v"], float) * float(dt_s)

    def estimate(self, prev: dict, cur: dict, dt_s: float) -> FlowResult:
        """Flow, moving probability and ``T_p^c`` for two prepared clouds (:meth:`prepare`) ``dt_s`` apart."""
        import torch

        base = self.prior(prev, dt_s)
        if len(prev["x"]) < 3 or len(cur["x"]) < 3:
            T = np.eye(4)
            T[:3, 3] = base
            return FlowResult(np.tile(base, (len(prev["x"]), 1)), np.zeros(len(prev["x"])), T, prev["index"])
        b = _batch([{"xp": prev["x"], "fp": prev["f"], "xc": cur["x"], "fc": cur["f"], "base": base}])
        self.net.eval()
        # A net this small runs fastest on one thread: intra-op threads only add synchronisation
        # (8.5 ms on one thread against 400 ms on two on a loaded 2-core machine).
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.no_grad():
                flow, _, prob, R, t = _rigid(self.net, b)
        finally:
            torch.set_num_threads(threads)
        T = np.eye(4)
        T[:3, :3] = R[0].double().numpy()
        T[:3, 3] = t[0].double().numpy()
        return FlowResult(flow[0].double().numpy(), prob[0].double().numpy(), T, prev["index"])

    def save(self, path: str | Path) -> Path:
        from mmemp.odometry.weights_io import save_model

        return save_model(path, self.config, self.net, self.info)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_WEIGHTS) -> FlowModel:
        from mmemp.odometry.weights_io import load_model

        return load_model(cls, FlowConfig, path,
                          "no scene-flow weights (train them with `python -m mmemp.odometry.train flow`)")


def _pair_sample(model: FlowModel, prev: dict, cur: dict, T_pc: np.ndarray, dt_s: float,
                 rng: np.random.Generator) -> dict:
    """A training sample: subsampled clouds, a random yaw rotation applied to both frames, labels."""
    a = model.prepare(prev["xyz"], prev["vr"], prev["snr"], rng)
    c = model.prepare(cur["xyz"], cur["vr"], cur["snr"], rng)
    # radar velocity in frame p from T_p^c: the radar moves by -R^T t over dt (frame-p coordinates)
    v_p = -(T_pc[:3, :3].T @ T_pc[:3, 3]) / dt_s
    mov = moving_labels(a["x"], prev["vr"][a["index"]], v_p, model.config.moving_margin_mps)
    psi = rng.uniform(-0.3, 0.3)
    Rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ T_pc[:3, :3] @ Rz.T
    T[:3, 3] = Rz @ T_pc[:3, 3]
    xp, xc = a["x"] @ Rz.T, c["x"] @ Rz.T
    fp, fc = a["f"].copy(), c["f"].copy()
    fp[:, :3], fc[:, :3] = xp / 20.0, xc / 20.0
    return {"xp": xp, "fp": fp, "xc": xc, "fc": fc, "mov": mov, "T": T, "base": Rz @ model.prior(a, dt_s)}


def train_flow(data: list[str | Path], *, epochs: int = 40, seed: int = 0, pseudo_gt: str = "ekf",
               config: FlowConfig | None = None, batch: int = 8, lr: float = 2e-3, skips: tuple[int, ...] = (1, 2),
               progress: bool = True) -> FlowModel:
    """Train on consecutive (and skip-one) frame pairs of the given sequences.

    Args:
        data: sequence stores (radar + IMU; clouds from ``DATA/points/ca-cfar`` or made on the fly).
        epochs: passes over all pairs (each with fresh subsampling and rotation).
        seed: randomness.
        pseudo_gt: ``ekf`` (the fused VI + learned-inertial transforms, as the paper trains),
            ``ekf-vio`` (the same EKF without the inertial network: VI poses + IMU) or ``truth``
            (the exact transforms, an upper bound).
        config: network configuration.
        batch: pairs per step.
        lr: learning rate.
        skips: frame gaps of the training pairs (1: consecutive).
    """
    import torch
    from tqdm import tqdm

    from mmemp.odometry.sequence import load_sequence

    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    model = FlowModel(config)
    pairs = []
    for d in data:
        seq = load_sequence(d)
        if pseudo_gt == "truth":
            T_world = seq.T_world_radar
        else:
            T_world = seq.pseudo_gt_T_world_radar(use_network=pseudo_gt == "ekf")
        frames = [{"xyz": c.xyz_m, "vr": c.radial_velocity_mps, "snr": c.snr_db} for c in seq.clouds]
        for s in skips:
            for k in range(s, len(frames)):
                T_pc = np.linalg.inv(T_world[k]) @ T_world[k - s]
                pairs.append((frames[k - s], frames[k], T_pc, seq.time_s[k] - seq.time_s[k - s]))
    opt = torch.optim.AdamW(model.net.parameters(), lr=lr, weight_decay=1e-4)
    steps = epochs * math.ceil(len(pairs) / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps)
    hist = []
    for _ in tqdm(range(epochs), desc="flow", disable=not progress, leave=False):
        model.net.train()
        order = rng.permutation(len(pairs))
        tot = 0.0
        for i in range(0, len(order), batch):
            b = _batch([_pair_sample(model, *pairs[j], rng) for j in order[i:i + batch]])
            flow, logit, _, R, t = _rigid(model.net, b)
            losses = flow_losses(b, flow, logit, R, t)
            opt.zero_grad()
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.net.parameters(), 2.0)
            opt.step()
            sched.step()
            tot += float(losses["total"].detach())
        hist.append(tot / math.ceil(len(order) / batch))
    model.info = {"sequences": [str(Path(d).name) for d in data], "pairs": len(pairs), "epochs": epochs,
                  "pseudo_gt": pseudo_gt, "seed": seed, "loss_history": hist}
    return model
