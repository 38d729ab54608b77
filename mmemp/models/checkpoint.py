"""Generator checkpoints: the inference file (``best.pt``, the shipped model) and the training state.

A generator checkpoint is a ``torch.save`` dict readable with ``weights_only=True``::

    format            "mmemp-generator"
    format_version    1
    hyperparameters   UNetGenerator constructor arguments
    state_dict        generator weights (float32)
    meta              JSON-ready: feature set, label source, RD grid, decision threshold,
                      validation figures, training config, the command that made it

The training state (``last.pt``) adds the critic, both optimisers, the epoch and the history,
so a run resumes where it stopped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from mmemp.errors import MmempError
from mmemp.models.networks import UNetGenerator
from mmemp.safeload import first_line, torch_load

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "GeneratorCheckpoint", "checkpoint_meta", "first_line",
           "load_generator", "save_generator", "torch_load"]

CHECKPOINT_FORMAT = "mmemp-generator"
FORMAT_VERSION = 1


class CheckpointError(MmempError):
    """A checkpoint is missing, damaged or of another format."""


@dataclass(frozen=True, eq=False)
class GeneratorCheckpoint:
    """A loaded generator with what is needed to use it.

    Attributes:
        net: the generator in eval mode.
        meta: ``features`` (FeatureSet value), ``labels``, ``grid`` [R, D], ``threshold`` (default
            decision threshold on the probability), ``validation`` figures, ``config``, ``command``.
    """

    net: UNetGenerator
    meta: dict[str, Any]

    @property
    def threshold(self) -> float:
        return float(self.meta.get("threshold", 0.5))

    @property
    def features(self) -> str:
        return str(self.meta["features"])

    @property
    def grid(self) -> tuple[int, int]:
        r, d = self.meta["grid"]
        return int(r), int(d)


def save_generator(path: str | Path, net: UNetGenerator, meta: dict[str, Any]) -> Path:
    """Write an inference checkpoint (atomically); ``meta`` must be JSON-ready."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    json.dumps(meta, allow_nan=False)  # refuse what would not round-trip
    state = {k: v.detach().to("cpu", torch.float32) if v.is_floating_point() else v.detach().cpu()
             for k, v in net.state_dict().items()}
    doc = {"format": CHECKPOINT_FORMAT, "format_version": FORMAT_VERSION,
           "hyperparameters": net.hyperparameters(), "state_dict": state, "meta_json": json.dumps(meta)}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(doc, tmp)
    tmp.replace(path)
    return path


def load_generator(path: str | Path, device: str | torch.device = "cpu") -> GeneratorCheckpoint:
    """Read an inference checkpoint written by :func:`save_generator` (or a training ``last.pt``)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        doc = torch_load(path, device)
    except Exception as exc:  # torch raises many types for damaged files
        raise CheckpointError(f"{path}: unreadable checkpoint ({first_line(exc)})") from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    if doc.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {doc.get('format_version')}, this code reads "
                              f"{FORMAT_VERSION}")
    meta = checkpoint_meta(path, doc)
    hp, state = doc.get("hyperparameters"), doc.get("state_dict")
    if not isinstance(hp, dict) or not isinstance(state, dict):
        raise CheckpointError(f"{path}: [hyperparameters] or [state_dict] missing or not a table; "
                              "re-save it with `mmemp train generator`")
    try:
        net = UNetGenerator(**hp)
        net.load_state_dict(state)
    except (TypeError, RuntimeError, KeyError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{path}: the weights do not fit this code's generator ({first_line(exc)})") from None
    net.to(device).eval()
    return GeneratorCheckpoint(net=net, meta=meta)


def checkpoint_meta(path: Path, doc: dict[str, Any]) -> dict[str, Any]:
    """The checked ``meta_json`` table of a loaded checkpoint dict (CheckpointError naming the key)."""
    fix = "re-save it with `mmemp train generator`"
    try:
        meta = json.loads(doc["meta_json"])
    except KeyError:
        raise CheckpointError(f"{path}: [meta_json] missing; {fix}") from None
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: [meta_json] is not JSON ({first_line(exc)}); {fix}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: [meta_json] is not a table; {fix}")
    if not isinstance(meta.get("features"), str):
        raise CheckpointError(f"{path}: [meta_json.features] missing or not a name; {fix}")
    grid = meta.get("grid")
    if not (isinstance(grid, list) and len(grid) == 2 and all(isinstance(g, int) and g > 0 for g in grid)):
        raise CheckpointError(f"{path}: [meta_json.grid] missing or not [range bins, Doppler bins]; {fix}")
    thr = meta.get("threshold", 0.5)
    if isinstance(thr, bool) or not isinstance(thr, (int, float)) or not 0 <= thr <= 1:
        raise CheckpointError(f"{path}: [meta_json.threshold] {thr!r} is not a probability; {fix}")
    return meta
