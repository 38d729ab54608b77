"""Ego-moving variants of the shipped scene files: :func:`ego_variant` and :func:`dump_toml`.

They live in :mod:`mmemp.scenes`, a floor below both the refinement experiments and the frozen split
(:mod:`mmemp.split`) that write drives with them; this module keeps the names importable from here.
"""

from __future__ import annotations

from mmemp.scenes import dump_toml, ego_variant

__all__ = ["dump_toml", "ego_variant"]
