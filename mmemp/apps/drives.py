"""The clouds of one method on one drive, as the applications read them: a points directory or the truth cloud.

A method is a points directory of the store (``STORE/points/NAME``); :func:`ensure_points` makes the ones this
package knows how to make when they are missing (``ca-cfar`` and ``os-cfar`` with the baseline's defaults,
``generator`` with the shipped generator at its checkpoint's threshold) and leaves any other name to whoever
made it (a generator trained on LiDAR labels, a refined cloud). The reference row :data:`TRUTH` is the
radar-visible truth cloud of each frame (:meth:`mmemp.odometry.sequence.SequenceData.truth_cloud`).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["TRUTH", "ensure_points", "method_clouds"]

#: the name of the reference row: the radar-visible truth cloud
TRUTH = "truth"


def ensure_points(store: Path, name: str) -> Path | None:
    """``STORE/points/NAME``, made first when it is a method this package can make; None when it is absent and
    cannot be made here."""
    from mmemp.baselines.cfar import CfarKind
    from mmemp.pipeline import BaselineConfig, run_baseline

    d = Path(store) / "points" / name
    if (d / "points.json").is_file():
        return d
    if name in ("ca-cfar", "os-cfar"):
        run_baseline(store, BaselineConfig(CfarKind(name)), d, progress=False)
        return d
    if name == "generator":
        from mmemp.models.infer import enhance_sequence

        enhance_sequence(store, out_dir=d, progress=False)
        return d
    return None


def method_clouds(store: Path, points: str) -> tuple[object, list]:
    """(the drive's :class:`~mmemp.odometry.sequence.SequenceData` over the points directory ``points`` of the
    store, or over its OS-CFAR points for :data:`TRUTH`; the method's K clouds, radar frame)."""
    from mmemp.odometry.sequence import load_sequence

    if points == TRUTH:
        seq = load_sequence(store, Path(store) / "points" / "os-cfar")
        return seq, [seq.truth_cloud(k) for k in range(len(seq.frames))]
    seq = load_sequence(store, Path(store) / "points" / points)
    return seq, list(seq.clouds)
