"""Whether a sequence's speeds stay inside its radar's unambiguous Doppler.

A TDM MIMO radar sees radial speeds in +-``max_velocity_mps`` (``lambda / (4 n_tx T_chirp)``, 5.79 m/s for the
AWR2243 cascade's 12 slots of 14 us); a faster scatterer folds to the other end of the Doppler axis. The bound
used here is the worst case over a drive, the radial speed of a head-on meeting: the ego's largest speed plus the
largest speed of any scatterer that moves, where a walker's feet reach ``1.25 / (1 - duty)`` times its speed
(:class:`simtest.motion.articulated.WalkingModel`: 3.1 x). A static world point is seen at the ego's speed at
most. Read from the scene document as written (a campaign's speed scale already applied); a traffic-driven ego
or a traffic table has no speed known before highway-env runs and gives ``None``.
"""

from __future__ import annotations

import math
from typing import Any


def _peak(t: dict[str, Any]) -> float:
    """The largest speed of a motion table: ``speeds_mps`` (a number or a list) or ``velocity_mps``."""
    sp = t.get("speeds_mps")
    if sp is not None:
        return max(abs(float(v)) for v in (sp if isinstance(sp, list) else [sp]))
    v = t.get("velocity_mps")
    return math.hypot(*(float(x) for x in v)) if v is not None else 0.0


def foot_factor() -> float:
    """Peak foot speed over body speed of the walking model (3.125 with its duty 0.6)."""
    from simtest.motion.articulated import WalkingModel

    return 1.25 / (1.0 - WalkingModel().duty)


def speed_bound(doc: dict[str, Any]) -> dict[str, Any] | None:
    """``{"ego_mps", "scatterer_mps", "closing_mps"}`` of a scene document (see the module doc); None when a
    traffic simulation sets the speeds."""
    if "traffic" in doc:
        return None
    ego_t = doc.get("ego", doc.get("radar", {}))
    if "source" in ego_t:
        return None
    ego = _peak(ego_t)
    feet = foot_factor()
    movers = [0.0]
    for a in doc.get("actors", []):
        movers.append(_peak(a) * (feet if a.get("kind") == "pedestrian" else 1.0))
    for o in doc.get("objects", []):
        movers.append(_peak(o))
    return {"ego_mps": round(ego, 6), "scatterer_mps": round(max(movers), 6),
            "closing_mps": round(ego + max(movers), 6)}
