"""Read a recording back with the Rerun SDK (``rerun.chunk.RrdReader``): what each entity holds.

Used by the tests and by anyone checking an ``.rrd`` without the viewer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["EntityContents", "read_recording"]


@dataclass
class EntityContents:
    """The rows of one entity: static components, and the temporal rows with their times."""

    static: set[str] = field(default_factory=set)          # component columns logged static, "Archetype:field"
    static_values: dict[str, list] = field(default_factory=dict)  # static column -> its (last) value
    components: set[str] = field(default_factory=set)      # component columns of temporal rows
    time_s: list[float] = field(default_factory=list)      # one per temporal row, timeline "time"
    frame: list[int | None] = field(default_factory=list)  # one per temporal row, timeline "frame" (None: absent)
    columns: dict[str, list] = field(default_factory=dict)  # component column -> values, in row order

    @property
    def rows(self) -> int:
        return len(self.time_s)

    def values(self, component: str) -> list:
        """The values of ``component`` (e.g. ``Points3D:positions``) per temporal row, sorted by time."""
        order = np.argsort(self.time_s, kind="stable")
        col = self.columns.get(component, [])
        return [col[k] for k in order]


def read_recording(path: str | Path) -> dict[str, EntityContents]:
    """Entity path (without the leading ``/``) -> its :class:`EntityContents`, from an ``.rrd`` file."""
    import rerun as rr

    out: dict[str, EntityContents] = {}
    for chunk in rr.chunk.RrdReader(Path(path)).stream():
        ent = out.setdefault(chunk.entity_path.lstrip("/"), EntityContents())
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n and not n.startswith("rerun.")]
        if chunk.is_static:
            ent.static.update(names)
            ent.static_values.update({c: batch.column(c).to_pylist()[-1] for c in names})
            continue
        n = chunk.num_rows
        times = batch.column("time").to_pylist() if "time" in batch.schema.names else [None] * n
        frames = batch.column("frame").to_pylist() if "frame" in batch.schema.names else [None] * n
        ent.time_s += [t.total_seconds() if t is not None else float("nan") for t in times]
        ent.frame += frames
        cols = {c: batch.column(c).to_pylist() for c in names}
        for c in set(ent.columns) | set(cols):
            ent.columns.setdefault(c, [None] * (len(ent.time_s) - n))
            ent.columns[c] += cols.get(c, [None] * n)
        ent.components.update(names)
    return out
