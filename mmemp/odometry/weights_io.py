"""Save and load the small odometry networks: config, weights and training info in one file.

A file is a ``torch.save`` dict ``{config, state, info}`` read with ``weights_only=True`` (no code
runs from it); a damaged or foreign file, or missing and malformed entries, raise one-line
:class:`~mmemp.errors.MmempError` naming the file.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path


def save_model(path: str | Path, config, net, info: dict) -> Path:
    """Write ``{config, state, info}`` for a model whose config is a dataclass."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"config": asdict(config), "state": net.state_dict(), "info": info}, path)
    return path


def load_model(cls, config_cls, path: str | Path, missing: str):
    """Build ``cls(config_cls(**config))`` from ``path`` and load its weights; ``missing`` is the error text."""
    from mmemp.errors import MmempError
    from mmemp.safeload import first_line, torch_load

    path = Path(path)
    if not path.is_file():
        raise MmempError(f"{path}: {missing}")
    fix = f"retrain it, or use the shipped weights ({missing})"
    try:
        blob = torch_load(path, "cpu")
    except Exception as exc:  # torch raises many types for damaged or unsafe files
        raise MmempError(f"{path}: unreadable weights ({first_line(exc)}); {fix}") from None
    if not isinstance(blob, dict):
        raise MmempError(f"{path}: not a weights file of this code (no table); {fix}")
    for key in ("config", "state"):
        if not isinstance(blob.get(key), dict):
            raise MmempError(f"{path}: [{key}] missing or not a table; {fix}")
    info = blob.get("info", {})
    if not isinstance(info, dict):
        raise MmempError(f"{path}: [info] is not a table; {fix}")
    try:
        model = cls(config_cls(**blob["config"]))
    except (TypeError, ValueError) as exc:
        raise MmempError(f"{path}: [config] does not fit {config_cls.__name__} ({str(exc).splitlines()[0]}); "
                         f"{fix}") from None
    try:
        model.net.load_state_dict(blob["state"])
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        raise MmempError(f"{path}: [state] does not fit the network ({first_line(exc)}); {fix}") from None
    model.info = dict(info)
    return model
