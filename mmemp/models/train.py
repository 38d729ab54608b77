"""Training the generator: focal loss alone (``plain``) or with the adversarial critic (``gan``).

A run directory holds::

    config.json        the TrainConfig and the train / validation stores
    last.pt            training state after the last finished epoch (generator, critic, optimisers,
                       history); ``resume=True`` continues from it
    best.pt            inference checkpoint of the epoch with the best validation F1
                       (:mod:`mmemp.models.checkpoint`); its threshold is that F1's
    history.json       per-epoch losses and validation figures
    loss_curve.png     the same, drawn

Randomness: the weights are drawn from ``torch.manual_seed(seed)`` and every epoch's batch order
and crops from a generator seeded with ``(seed, epoch)``, so a resumed run repeats an
uninterrupted one exactly (on one device and thread count), and two runs with one seed agree.

Validation is by sequence: whole stores are held out (``val_stores``, or a seeded share of the
training stores), since neighbouring frames of one sequence are near copies of each other.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmemp.data import FeatureSet, RdmDataset
from mmemp.errors import MmempError
from mmemp.models.checkpoint import (
    CHECKPOINT_FORMAT,
    FORMAT_VERSION,
    CheckpointError,
    first_line,
    save_generator,
    torch_load,
)
from mmemp.models.labels import LabelSource
from mmemp.models.losses import critic_loss, focal_loss, generator_adversarial_loss, scaled_labels
from mmemp.models.networks import Discriminator, UNetGenerator

__all__ = ["TrainConfig", "TrainResult", "evaluate_cells", "split_by_sequence", "train_generator"]

#: the loss curve is redrawn after an epoch when this long has passed since the last drawing [s], and at the end
DRAW_EVERY_S = 30.0
#: training frames whose whole maps set the batch-norm statistics after each epoch
BN_FRAMES = 64
#: decision thresholds tried on the validation set
THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.05, 0.96, 0.05))


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run (saved in ``config.json`` and the checkpoints).

    Attributes:
        labels: label source (``truth``, ``dvir``, ``conventional``).
        features: input feature set (``rdm``, ``cube``; :mod:`mmemp.data`).
        adversarial: add the critic's term (the paper's GAN); False is the plain focal-loss ablation.
        base_channels: generator width of the first U-Net level.
        depth: U-Net poolings.
        critic_channels: critic width of its first layer.
        adv_weight: weight of the adversarial term in the generator loss.
        tau: confidence level of the scaled labels the critic sees.
        focal_alpha: focal-loss weight of the positive class.
        focal_gamma: focal-loss focusing exponent.
        moving_weight: focal-loss weight of target cells dominated by a moving object (truth labels
            only: the moving objects are read from the truth). Moving targets are a small share of
            the target cells, and a model trained with weight 1 dropped them first at strict
            thresholds.
        multipath_weight: focal-loss weight of unlabelled cells where multipath energy dominates above
            the noise margin (truth labels only): the generator's false alarms there are ghosts.
        epochs: training epochs.
        batch_size: frames per step.
        lr: Adam learning rate of the generator (cosine decay to ``lr / 20`` over the epochs).
        critic_lr: Adam learning rate of the critic.
        crop_range: train on random range crops of this many bins (None: whole maps); a multiple
            of ``2**depth``. Inference always sees the whole map.
        doppler_roll: roll each batch by a random number of Doppler bins (circularly, maps and
            labels alike), so that a target is judged by its own shape and context rather than
            by where on the Doppler axis it sits; the generator then gets no Doppler coordinate.
        val_fraction: share of the stores held out when no validation stores are given.
        seed: seed of the weights, the batch order, the crops and the split.
        device: torch device (``cpu``, ``cuda``, ``cuda:1``).
        threads: CPU threads (None: all cores).
    """

    labels: str = LabelSource.TRUTH.value
    features: str = FeatureSet.CUBE.value
    adversarial: bool = True
    base_channels: int = 16
    depth: int = 3
    critic_channels: int = 16
    adv_weight: float = 0.005
    tau: float = 0.9
    focal_alpha: float = 0.75
    focal_gamma: float = 2.0
    moving_weight: float = 1.0
    multipath_weight: float = 1.0
    epochs: int = 12
    batch_size: int = 8
    lr: float = 2e-3
    critic_lr: float = 1e-3
    crop_range: int | None = 128
    doppler_roll: bool = True
    val_fraction: float = 0.2
    seed: int = 0
    device: str = "cpu"
    threads: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", LabelSource.parse(self.labels).value)
        object.__setattr__(self, "features", FeatureSet.parse(self.features).value)
        checks = [
            (self.base_channels >= 1 and self.critic_channels >= 1, "channel counts must be positive"),
            (1 <= self.depth <= 6, "depth must lie in 1..6"),
            (self.adv_weight >= 0, "adv_weight must be >= 0"),
            (0.5 < self.tau <= 1.0, "tau must lie in (0.5, 1]"),
            (0.0 <= self.focal_alpha <= 1.0, "focal_alpha must lie in [0, 1]"),
            (self.focal_gamma >= 0, "focal_gamma must be >= 0"),
            (self.moving_weight > 0, "moving_weight must be > 0"),
            (self.multipath_weight > 0, "multipath_weight must be > 0"),
            ((self.moving_weight == 1.0 and self.multipath_weight == 1.0) or self.labels == LabelSource.TRUTH.value,
             "moving_weight and multipath_weight need truth labels (those cells are read from the truth)"),
            (self.epochs >= 1 and self.batch_size >= 1, "epochs and batch_size must be positive"),
            (self.lr > 0 and self.critic_lr > 0, "learning rates must be positive"),
            (0.0 <= self.val_fraction < 1.0, "val_fraction must lie in [0, 1)"),
            (self.threads is None or self.threads >= 1, "threads must be positive"),
        ]
        if self.crop_range is not None:
            checks.append((self.crop_range >= 2**self.depth and self.crop_range % 2**self.depth == 0,
                           f"crop_range must be a positive multiple of 2**depth = {2**self.depth}"))
        for ok, message in checks:
            if not ok:
                raise MmempError(f"training config: {message}")

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise MmempError(f"training config: unknown key(s) {', '.join(unknown)}")
        return cls(**doc)

    #: keys that may change when a run is resumed
    RESUMABLE_CHANGES = ("epochs", "device", "threads")


@dataclass
class TrainResult:
    """What a run produced.

    Attributes:
        run_dir: the run directory.
        best: path of ``best.pt``.
        history: per-epoch rows (losses, validation figures, seconds).
        best_epoch: epoch of ``best.pt`` (0-based).
    """

    run_dir: Path
    best: Path
    history: list[dict[str, Any]] = field(default_factory=list)
    best_epoch: int = -1


def split_by_sequence(stores: Sequence[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """(train, validation) stores: a seeded ``val_fraction`` of whole sequences, at least one if any.

    With a single store, or ``val_fraction == 0``, nothing is held out.
    """
    stores = list(stores)
    if len(stores) < 2 or val_fraction <= 0:
        return stores, []
    n_val = min(len(stores) - 1, max(1, round(val_fraction * len(stores))))
    order = np.random.default_rng(seed).permutation(len(stores))
    val = sorted(order[:n_val])
    return [s for k, s in enumerate(stores) if k not in val], [stores[k] for k in val]


@torch.no_grad()
def evaluate_cells(net: UNetGenerator, data: RdmDataset, config: TrainConfig, device: torch.device,
                   batch_size: int = 8) -> dict[str, Any]:
    """Validation figures of a generator on whole maps.

    Returns:
        dict: ``focal`` (mean focal loss), ``ap`` (average precision over cells), and at the
        threshold of best F1 among :data:`THRESHOLDS`: ``threshold``, ``f1``, ``precision``,
        ``recall``; ``positives_per_frame`` (labelled cells) and ``predicted_per_frame``.
    """
    net.eval()
    focal, probs = 0.0, []
    for s in range(0, len(data), batch_size):
        x, y = data.x[s:s + batch_size].to(device), data.y[s:s + batch_size].to(device)
        logits = net(x)
        focal += float(focal_loss(logits, y, config.focal_alpha, config.focal_gamma)) * len(x)
        probs.append(torch.sigmoid(logits).cpu())
    p = torch.cat(probs).flatten().numpy()
    y = data.y.flatten().numpy() > 0.5
    n_pos = int(y.sum())
    best = {"threshold": 0.5, "f1": 0.0, "precision": None, "recall": 0.0, "predicted_per_frame": 0.0}
    for t in THRESHOLDS:
        pred = p >= t
        tp = int((pred & y).sum())
        n_pred = int(pred.sum())
        prec = tp / n_pred if n_pred else None
        rec = tp / n_pos if n_pos else 0.0
        f1 = 2 * tp / (n_pred + n_pos) if n_pred + n_pos else 0.0
        if f1 > best["f1"]:
            best = {"threshold": t, "f1": f1, "precision": prec, "recall": rec,
                    "predicted_per_frame": n_pred / len(data)}
    # average precision: precision at each true positive of the ranked cells, averaged
    order = np.argsort(-p, kind="stable")
    hits = y[order]
    ap = float(np.sum(np.cumsum(hits)[hits] / (np.flatnonzero(hits) + 1)) / n_pos) if n_pos else 0.0
    return {"focal": focal / len(data), "ap": ap, **best, "positives_per_frame": n_pos / len(data)}


@torch.no_grad()
def recompute_batch_norm(net: torch.nn.Module, data: RdmDataset, device: torch.device, generator: torch.Generator,
                         n_frames: int = BN_FRAMES, batch_size: int = 8) -> None:
    """Replace every batch norm's running statistics by their average over whole training maps.

    The running averages kept during training follow the last few batches (of range crops, from
    whichever scenes they drew) and lag the weights; validation and inference see whole maps. A
    pass over up to ``n_frames`` random training frames in train mode, with cumulative averaging,
    gives statistics of the final weights on whole maps ("precise BN"). Leaves ``net`` in eval mode.
    """
    norms = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    if not norms:
        return
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative moving average
    net.train()
    pick = torch.randperm(len(data), generator=generator)[:n_frames]
    for s in range(0, len(pick), batch_size):
        net(data.x[pick[s:s + batch_size]].to(device))
    for m, mom in zip(norms, saved):
        m.momentum = mom
    net.eval()


def _lr_at(base: float, epoch: int, epochs: int) -> float:
    """Cosine decay from ``base`` to ``base / 20`` over the run."""
    floor = base / 20
    return floor + 0.5 * (base - floor) * (1 + math.cos(math.pi * epoch / max(1, epochs)))


def _draw_history(history: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    ep = [h["epoch"] + 1 for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.semilogy(ep, [h["train_focal"] for h in history], "o-", label="train focal")
    if history and history[0].get("val") is not None:
        a.semilogy(ep, [h["val"]["focal"] for h in history], "s-", label="validation focal")
    if history and history[0].get("train_adv") is not None:
        a2 = a.twinx()
        a2.plot(ep, [h["train_adv"] for h in history], "^--", color="tab:red", alpha=0.6, label="generator adv.")
        a2.plot(ep, [h["train_critic"] for h in history], "v--", color="tab:purple", alpha=0.6, label="critic")
        a2.set_ylabel("BCE (adversarial)")
        a2.legend(loc="upper right", fontsize=8)
    a.set_xlabel("epoch")
    a.set_ylabel("focal loss")
    a.legend(loc="upper center", fontsize=8)
    a.grid(alpha=0.3)
    if history and history[0].get("val") is not None:
        b.plot(ep, [h["val"]["f1"] for h in history], "o-", label="F1 (best threshold)")
        b.plot(ep, [h["val"]["ap"] for h in history], "s-", label="average precision")
        b.set_ylim(0, 1)
        b.legend(fontsize=8)
    b.set_xlabel("epoch")
    b.set_title("validation cells")
    b.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _load_state(path: Path, device: torch.device) -> dict[str, Any]:
    try:
        doc = torch_load(path, device)
    except Exception as exc:
        raise CheckpointError(f"{path}: unreadable training state ({first_line(exc)})") from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT or "training" not in doc:
        raise CheckpointError(f"{path}: not a training state of this code")
    fix = "start a new run (another RUN_DIR)"
    tr = doc["training"]
    kinds = {"config": dict, "opt_g": dict, "history_json": str, "epoch": int, "best_f1": (int, float),
             "best_epoch": int, "train_stores": list, "val_stores": list}
    if not isinstance(tr, dict) or not isinstance(doc.get("state_dict"), dict):
        raise CheckpointError(f"{path}: [training] or [state_dict] missing or not a table; {fix}")
    for key, kind in kinds.items():
        if not isinstance(tr.get(key), kind) or isinstance(tr.get(key), bool):
            raise CheckpointError(f"{path}: [training.{key}] missing or malformed; {fix}")
    try:
        history = json.loads(tr["history_json"])
    except ValueError as exc:
        raise CheckpointError(f"{path}: [training.history_json] is not JSON ({first_line(exc)}); {fix}") from None
    if not isinstance(history, list):
        raise CheckpointError(f"{path}: [training.history_json] is not a list; {fix}")
    return doc


def train_generator(
    stores: Sequence[str | Path],
    run_dir: str | Path,
    config: TrainConfig | None = None,
    *,
    val_stores: Sequence[str | Path] | None = None,
    resume: bool = False,
    progress: bool = True,
    command: str | None = None,
    datasets: tuple[RdmDataset, RdmDataset | None] | None = None,
) -> TrainResult:
    """Train a generator on the radar frames of ``stores``.

    Args:
        stores: training sequence stores (directories of stores are expanded).
        run_dir: run directory (created; an existing run is refused unless ``resume``).
        config: training settings (defaults: :class:`TrainConfig`).
        val_stores: validation stores; None holds out ``config.val_fraction`` of ``stores``.
        resume: continue the run in ``run_dir`` from its ``last.pt``.
        progress: progress bars (on a terminal).
        command: the command line, recorded in the checkpoints.
        datasets: already loaded (train, validation) datasets (tests; skips loading ``stores``).

    Returns:
        TrainResult.
    """
    from tqdm import tqdm

    from mmemp.data import expand_stores

    config = config or TrainConfig()
    run_dir = Path(run_dir)
    last_path, best_path = run_dir / "last.pt", run_dir / "best.pt"
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        device = torch.device(config.device)
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as exc:
        raise MmempError(f"device '{config.device}' is not usable here ({exc})") from None

    state = None
    if resume:
        if not last_path.exists():
            raise MmempError(f"{run_dir}: nothing to resume (no last.pt)")
        state = _load_state(last_path, device)
        try:
            saved = TrainConfig.from_dict(state["training"]["config"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{last_path}: [training.config] malformed ({first_line(exc)}); "
                                  "start a new run (another RUN_DIR)") from None
        differs = [f.name for f in fields(TrainConfig) if f.name not in TrainConfig.RESUMABLE_CHANGES
                   and getattr(saved, f.name) != getattr(config, f.name)]
        if differs:
            raise MmempError(f"{run_dir}: the run was made with other settings ({', '.join(differs)}); "
                             "resume with the same ones")
    elif last_path.exists() or best_path.exists():
        raise MmempError(f"{run_dir}: holds a run already; resume it (--resume) or choose another directory")

    if datasets is not None:
        train_data, val_data = datasets
        train_names = [str(s) for s in train_data.stores]
        val_names = [str(s) for s in val_data.stores] if val_data is not None else []
    else:
        all_train = expand_stores(stores)
        if val_stores:
            train_list, val_list = all_train, expand_stores(val_stores)
        else:
            train_list, val_list = split_by_sequence(all_train, config.val_fraction, config.seed)
        overlap = {p.resolve() for p in train_list} & {p.resolve() for p in val_list}
        if overlap:
            raise MmempError(f"stores in both training and validation: {', '.join(map(str, sorted(overlap)))}")
        train_names, val_names = [str(s) for s in train_list], [str(s) for s in val_list]
        if state is not None and (state["training"]["train_stores"] != train_names
                                  or state["training"]["val_stores"] != val_names):
            raise MmempError(f"{run_dir}: the run was made with other stores; resume with the same ones")
        train_data = RdmDataset(train_list, config.labels, config.features, progress=progress)
        val_data = RdmDataset(val_list, config.labels, config.features, progress=progress) if val_list else None

    n_range, n_doppler = train_data.grid
    step = 2**config.depth
    if n_range % step or n_doppler % step:
        raise MmempError(f"RD grid {n_range} x {n_doppler} is not divisible by 2**depth = {step}")
    crop = config.crop_range if config.crop_range is not None and config.crop_range < n_range else None

    torch.manual_seed(config.seed)
    in_ch = FeatureSet.parse(config.features).n_channels
    gen = UNetGenerator(in_ch, config.base_channels, config.depth, coords=True, n_range=n_range,
                        doppler_coord=not config.doppler_roll).to(device)
    critic = (Discriminator(in_ch, config.critic_channels, n_layers=min(4, config.depth + 1), n_range=n_range)
              .to(device) if config.adversarial else None)
    opt_g = torch.optim.Adam(gen.parameters(), lr=config.lr)
    opt_d = torch.optim.Adam(critic.parameters(), lr=config.critic_lr, betas=(0.5, 0.999)) if critic else None

    history: list[dict[str, Any]] = []
    start_epoch, best_f1, best_epoch = 0, -1.0, -1
    if state is not None:
        try:
            gen.load_state_dict(state["state_dict"])
            opt_g.load_state_dict(state["training"]["opt_g"])
            if critic is not None:
                critic.load_state_dict(state["training"]["critic"])
                opt_d.load_state_dict(state["training"]["opt_d"])
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            raise CheckpointError(f"{last_path}: the saved weights do not fit this run ({first_line(exc)}); "
                                  "start a new run (another RUN_DIR)") from None
        history = json.loads(state["training"]["history_json"])
        start_epoch = int(state["training"]["epoch"]) + 1
        best_f1, best_epoch = float(state["training"]["best_f1"]), int(state["training"]["best_epoch"])

    run_dir.mkdir(parents=True, exist_ok=True)
    _write_json(run_dir / "config.json", {"config": asdict(config), "train_stores": train_names,
                                          "val_stores": val_names, "command": command,
                                          "train_frames": len(train_data),
                                          "val_frames": 0 if val_data is None else len(val_data),
                                          "positive_fraction": train_data.positive_fraction})
    mode = "gan" if config.adversarial else "plain"
    title = (f"generator ({mode}, labels {config.labels}, features {config.features}, seed {config.seed}); "
             f"{len(train_data)} train / {0 if val_data is None else len(val_data)} validation frames")

    def meta(epoch: int, val: dict[str, Any] | None) -> dict[str, Any]:
        return {"features": config.features, "labels": config.labels, "mode": mode, "grid": [n_range, n_doppler],
                "threshold": 0.5 if val is None else val["threshold"], "epoch": epoch, "validation": val,
                "config": asdict(config), "train_stores": train_names, "val_stores": val_names,
                "command": command}

    n = len(train_data)
    last_drawn = time.perf_counter()
    epochs = tqdm(range(start_epoch, config.epochs), desc=f"train {mode}", unit="epoch",
                  initial=start_epoch, total=config.epochs, disable=None if progress else True)
    for epoch in epochs:
        t0 = time.perf_counter()
        rng = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
        order = torch.randperm(n, generator=rng)
        for group in opt_g.param_groups:
            group["lr"] = _lr_at(config.lr, epoch, config.epochs)
        gen.train()
        if critic is not None:
            critic.train()
        sums = {"focal": 0.0, "adv": 0.0, "critic": 0.0}
        batches = range(0, n, config.batch_size)
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", leave=False,
                   disable=None if progress else True)
        for s in bar:
            idx = order[s:s + config.batch_size]
            x, y = train_data.x[idx], train_data.y[idx]
            w = None
            if config.moving_weight != 1.0 or config.multipath_weight != 1.0:
                w = (1.0 + (config.moving_weight - 1.0) * train_data.moving[idx].float()
                     + (config.multipath_weight - 1.0) * train_data.ghost[idx].float())
            r0 = 0
            if crop is not None:
                r0 = int(torch.randint(0, (n_range - crop) // step + 1, (1,), generator=rng)) * step
                x, y = x[:, :, r0:r0 + crop], y[:, r0:r0 + crop]
                w = None if w is None else w[:, r0:r0 + crop]
            if config.doppler_roll:
                shift = int(torch.randint(0, n_doppler, (1,), generator=rng))
                x, y = torch.roll(x, shift, dims=-1), torch.roll(y, shift, dims=-1)
                w = None if w is None else torch.roll(w, shift, dims=-1)
            x, y = x.to(device), y.to(device)
            w = None if w is None else w.to(device)
            logits = gen(x, range_start=r0)
            loss_f = focal_loss(logits, y, config.focal_alpha, config.focal_gamma, w)
            loss = loss_f
            if critic is not None:
                prob = torch.sigmoid(logits)
                real = scaled_labels(y, prob.detach(), config.tau)
                loss_d = critic_loss(critic(x, real, r0), critic(x, prob.detach(), r0))
                opt_d.zero_grad(set_to_none=True)
                loss_d.backward()
                opt_d.step()
                loss_a = generator_adversarial_loss(critic(x, prob, r0))
                loss = loss_f + config.adv_weight * loss_a
                sums["adv"] += loss_a.item() * len(idx)
                sums["critic"] += loss_d.item() * len(idx)
            opt_g.zero_grad(set_to_none=True)
            loss.backward()
            opt_g.step()
            sums["focal"] += loss_f.item() * len(idx)
            bar.set_postfix(focal=f"{loss_f.item():.2e}")
        bar.close()
        recompute_batch_norm(gen, train_data, device, rng)
        val = evaluate_cells(gen, val_data, config, device) if val_data is not None else None
        row = {"epoch": epoch, "lr": _lr_at(config.lr, epoch, config.epochs), "train_focal": sums["focal"] / n,
               "train_adv": sums["adv"] / n if critic else None, "train_critic": sums["critic"] / n if critic else None,
               "val": val, "seconds": time.perf_counter() - t0}
        history.append(row)
        score = val["f1"] if val is not None else -row["train_focal"]
        if score > best_f1:
            best_f1, best_epoch = score, epoch
            save_generator(best_path, gen, meta(epoch, val))
        training = {"config": asdict(config), "epoch": epoch, "opt_g": opt_g.state_dict(),
                    "history_json": json.dumps(history), "best_f1": best_f1, "best_epoch": best_epoch,
                    "train_stores": train_names, "val_stores": val_names}
        if critic is not None:
            training.update(critic=critic.state_dict(), opt_d=opt_d.state_dict())
        doc = {"format": CHECKPOINT_FORMAT, "format_version": FORMAT_VERSION,
               "hyperparameters": gen.hyperparameters(), "state_dict": gen.state_dict(),
               "meta_json": json.dumps(meta(epoch, val)), "training": training}
        tmp = last_path.with_name("last.pt.tmp")
        torch.save(doc, tmp)
        tmp.replace(last_path)
        _write_json(run_dir / "history.json", {"mode": mode, "history": history, "best_epoch": best_epoch})
        if epoch == config.epochs - 1 or time.perf_counter() - last_drawn > DRAW_EVERY_S:
            _draw_history(history, run_dir / "loss_curve.png", title)
            last_drawn = time.perf_counter()
        post = {"focal": f"{row['train_focal']:.2e}"}
        if val is not None:
            post.update(val_f1=f"{val['f1']:.3f}", val_ap=f"{val['ap']:.3f}")
        epochs.set_postfix(post)
    epochs.close()
    if not best_path.exists():  # resumed a finished run with nothing left to do
        raise MmempError(f"{run_dir}: no best.pt although the run is finished; the run directory is damaged")
    return TrainResult(run_dir=run_dir, best=best_path, history=history, best_epoch=best_epoch)


def with_overrides(config: TrainConfig, **changes: Any) -> TrainConfig:
    """A copy of ``config`` with the non-None ``changes`` applied."""
    return replace(config, **{k: v for k, v in changes.items() if v is not None})
