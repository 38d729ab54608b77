"""Loading torch files without running code: one place for every loader of the package.

``torch.load(weights_only=True)`` reads tensors and plain data only; a file holding other Python
objects is refused (``tests/test_security.py``). Kept apart from the model packages so that any of
them can use it without importing another.
"""

from __future__ import annotations

from pathlib import Path


def first_line(exc: BaseException) -> str:
    """``Type: first line of the message`` (torch's messages run over many lines).

    A file that ``weights_only`` loading refuses gets a plain reason instead of torch's advice to
    load it unsafely.
    """
    import pickle

    if isinstance(exc, pickle.UnpicklingError):
        return ("UnpicklingError: it holds Python objects besides tensors and plain data; refused, since "
                "loading them could run code")
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


def torch_load(path: Path, map_location="cpu"):
    """``torch.load(weights_only=True)``: tensors and plain data only, no code runs from the file.

    torch's warning about a crafted file's pickle protocol is silenced: the refusal that follows
    says it in one line.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
        import torch

        return torch.load(path, map_location=map_location, weights_only=True)
