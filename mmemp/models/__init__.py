"""mmEMP's networks: the RDM -> point-cloud generator (U-Net + PatchGAN critic, focal loss).

Layout:

- :mod:`mmemp.models.labels`: label matrices (truth, dvir, conventional) per radar frame
- :mod:`mmemp.data` (one level up): features and the in-memory torch dataset
- :mod:`mmemp.models.networks`: ``UNetGenerator``, ``Discriminator``
- :mod:`mmemp.models.losses`: focal loss, adversarial terms
- :mod:`mmemp.models.train`: ``TrainConfig``, ``train_generator`` (run directories, resume)
- :mod:`mmemp.models.checkpoint`: inference checkpoints
- :mod:`mmemp.models.infer`: ``Enhancer``, ``enhance_sequence``, ``sweep_sequence``
- :mod:`mmemp.models.cli`: ``mmemp train generator``, ``mmemp enhance``

The generator-vs-CFAR comparison is a study, :mod:`mmemp.studies.generator`.

Names are loaded on first use, so importing this package (as the CLI does) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "LabelSource": "labels", "label_matrix": "labels", "truth_label": "labels",
    "UNetGenerator": "networks", "Discriminator": "networks",
    "focal_loss": "losses",
    "TrainConfig": "train", "TrainResult": "train", "train_generator": "train",
    "GeneratorCheckpoint": "checkpoint", "load_generator": "checkpoint", "save_generator": "checkpoint",
    "DEFAULT_MODEL": "infer", "Enhancer": "infer", "enhance_sequence": "infer", "sweep_sequence": "infer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mmemp.models' has no attribute {name!r}")
    return getattr(importlib.import_module(f"mmemp.models.{module}"), name)


def __dir__() -> list[str]:
    return __all__
