"""mmemp results in the recording: points directories, refinement marks, reconstructed features.

Imports ``mmemp`` inside the functions: this module is loaded only when ``simtest view`` is given
``--points``, ``--refine`` or ``--recon``. Every cloud is in the radar frame, under ``world/radar``
(whose transform is the store's T_world_radar), on the ``time`` and ``frame`` timelines of its
radar frame. Entities (``<name>`` is the directory's name; a repeated name gets ``_2``, ``_3``)::

    world/radar/truth_visible            Points3D: the radar-visible truth cloud that ``mmemp evaluate``
                                         scores against (:func:`mmemp.pipeline.visible_truth` at the
                                         default threshold :func:`mmemp.pipeline.visible_snr_db`)
    world/radar/points/<name>            Points3D by exact class (real / multipath ghost / noise)
    world/radar/points/<name>/marked     ... the points the directory marks ``spurious`` (if it has marks)
    world/radar/refine/<name>/kept       ``mmemp refine`` output: points kept, by exact class
    world/radar/refine/<name>/removed    ... points it removed (marked spurious), by exact class
    refine/<name>/removed                Scalars per checked frame: removed [real, ghost, noise] counts
    world/radar/recon/<source>/dynamic   ``mmemp reconstruct``: features reconstructed as moving
    world/radar/recon/<source>/static    ... the other features
    world/radar/recon/<source>/truth     for each dynamic feature on an object, the true surface point
    world/radar/recon/<source>/error     LineStrips3D from each dynamic feature to that truth point
    recon/<source>/dyn_error_m           Scalars per frame: median of those distances [m]

Exact classes are those of ``mmemp evaluate`` (:mod:`mmemp.pipeline.truth`): for points with RD
bins, from the store's cell truth at each point's cell and the expected noise power of a cell;
for points without bins, the labels the cloud carries; ``unlabelled`` when neither exists.

Reconstruction truth: ``mmemp reconstruct`` writes its features without the image tracks that
:class:`mmemp.recon.evaluate.FeatureTruth` needs, so the truth shown for a dynamic feature is the
nearest point of the true surface of the object the feature is assigned to (its mesh at the
object's true pose at the radar frame's time, placed in the true radar frame). Its distance is a
lower bound of the feature's error (a point slid along the surface counts zero); the features are
in the radar frame through the reconstruction's pose source, so drift is included.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from simtest.errors import UsageError
from simtest.view.streams import FEATURE, FEATURE_TRUTH, REAL, TRUTH, UNLABELLED, stamp

if TYPE_CHECKING:
    import rerun as rr

    from simtest.store import SequenceReader

__all__ = ["exact_classes", "log_results", "nearest_surface_points"]


def exact_classes(cloud, cells, noise_power_w: float) -> np.ndarray:
    """[N] uint16 class ids (0 real, 1 ghost, 2 noise, 3 unlabelled) as ``mmemp evaluate`` labels them."""
    from mmemp.pipeline.truth import label_points

    has_bins = len(cloud) == 0 or (cloud.range_bin.min() >= 0 and cloud.doppler_bin.min() >= 0)
    if has_bins:
        cloud = label_points(cloud, cells, noise_power_w)
    cls = cloud.point_class
    if cls is None:
        return np.full(len(cloud), UNLABELLED, np.uint16)
    return np.asarray(cls, np.uint16) + REAL


def _points(rec: rr.RecordingStream, entity: str, xyz: np.ndarray, class_ids: np.ndarray, size: float = 3.0) -> None:
    import rerun as rr

    rec.log(entity, rr.Points3D(np.asarray(xyz, np.float32).reshape(-1, 3), class_ids=class_ids,
                                radii=rr.Radius.ui_points(size), show_labels=False))


def _unique(name: str, taken: set[str]) -> str:
    import rerun as rr

    base = rr.escape_entity_path_part(name or "points")
    out, k = base, 2
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


def _open_points(directory: str, reader: SequenceReader):
    from mmemp.pipeline import PointsDirectory

    d = PointsDirectory.open(directory)
    d.check_store(reader)
    return d


def log_points(rec: rr.RecordingStream, reader: SequenceReader, directory: str, name: str, root: str) -> str:
    """One points directory under ``root/name`` (classes; ``marked`` child for spurious marks)."""
    from mmemp.pipeline.truth import truth_noise_power_w

    d = _open_points(directory, reader)
    n0 = truth_noise_power_w(reader.preset)
    ent = f"{root}/{name}"
    for i in d.frames:
        cloud, marks = d.load(i)
        cls = exact_classes(cloud, reader.cells(i), n0)
        stamp(rec, reader.time_s(i), i)
        if marks is None:
            _points(rec, ent, cloud.xyz_m, cls)
        else:
            _points(rec, ent, cloud.xyz_m[~marks], cls[~marks])
            _points(rec, f"{ent}/marked", cloud.xyz_m[marks], cls[marks], size=5.0)
    return ent


def log_refine(rec: rr.RecordingStream, reader: SequenceReader, directory: str, name: str) -> str:
    """An ``mmemp refine`` output directory: kept and removed points by class, removed counts per frame."""
    import rerun as rr

    from mmemp.pipeline.truth import truth_noise_power_w

    if not (Path(directory) / "refine.json").is_file():
        raise UsageError(f"--refine {directory}: no refine.json, not an `mmemp refine` output directory "
                         "(give the directory `mmemp refine` wrote, e.g. DATA/points/ca-cfar_refined)")
    d = _open_points(directory, reader)
    n0 = truth_noise_power_w(reader.preset)
    ent = f"world/radar/refine/{name}"
    rec.log(f"refine/{name}/removed", rr.SeriesLines(names=["real", "ghost", "noise"],
                                                     colors=[(40, 200, 80), (235, 50, 40), (150, 150, 150)]),
            static=True)
    for i in d.frames:
        cloud, marks = d.load(i)
        cls = exact_classes(cloud, reader.cells(i), n0)
        stamp(rec, reader.time_s(i), i)
        removed = np.zeros(len(cloud), bool) if marks is None else marks  # unchecked frames remove nothing
        _points(rec, f"{ent}/kept", cloud.xyz_m[~removed], cls[~removed])
        _points(rec, f"{ent}/removed", cloud.xyz_m[removed], cls[removed], size=5.0)
        if marks is not None:
            counts = [int(np.sum(cls[removed] == c)) for c in (0, 1, 2)]
            rec.log(f"refine/{name}/removed", rr.Scalars(counts))
    return ent


def nearest_surface_points(mesh_world, xyz_world: np.ndarray, spacing_m: float = 0.02) -> np.ndarray:
    """[N, 3] nearest points of ``mesh_world`` (trimesh, world) to ``xyz_world`` [N, 3] [m].

    The surface is sampled evenly (every ``spacing_m`` on average, at least 20 000 samples) and the
    nearest sample is taken, so the result is within about ``spacing_m`` of the exact closest point.
    """
    from scipy.spatial import cKDTree

    if len(xyz_world) == 0:
        return np.zeros((0, 3))
    import trimesh

    n = int(min(max(mesh_world.area / spacing_m**2, 20_000), 400_000))
    samples, _ = trimesh.sample.sample_surface(mesh_world, n, seed=0)
    samples = np.concatenate([samples, np.asarray(mesh_world.vertices)])
    _, k = cKDTree(samples).query(np.asarray(xyz_world, float))
    return samples[k]


def _recon_root(directory: str) -> Path:
    d = Path(directory)
    for root in (d / "recon", d):
        if (root / "manifest.json").is_file():
            try:
                doc = json.loads((root / "manifest.json").read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise UsageError(f"--recon {root / 'manifest.json'}: unreadable ({exc}); rerun `mmemp reconstruct`") \
                    from None
            if isinstance(doc, dict) and doc.get("format") == "mmemp-recon":
                return root
    raise UsageError(f"--recon {directory}: no recon/manifest.json of format mmemp-recon; give the output directory "
                     "of `mmemp reconstruct` (OUT, or OUT/recon)")


def log_recon(rec: rr.RecordingStream, reader: SequenceReader, world, directory: str) -> list[str]:
    """Reconstructed features of every source, with the true surface point of each dynamic one."""
    import rerun as rr

    root = _recon_root(directory)
    doc = json.loads((root / "manifest.json").read_text())
    sources = [s for s in doc.get("sources", []) if isinstance(s, str)]
    frames = [int(i) for i in doc.get("frames", []) if isinstance(i, int)]
    bad = sorted(set(frames) - set(reader.complete_frames("radar")))
    if bad:
        raise UsageError(f"--recon {root}: frames {bad[:5]} are not radar frames of {reader.root}; "
                         "give the reconstruction of this store")
    truth = reader.truth("radar")
    ents = []
    for source in sources:
        name = rr.escape_entity_path_part(source)
        ent = f"world/radar/recon/{name}"
        for i in frames:
            path = root / source / f"{i:06d}.npz"
            if not path.is_file():
                raise UsageError(f"--recon {path}: missing (listed in {root / 'manifest.json'}); rerun "
                                 "`mmemp reconstruct`")
            try:
                with np.load(path, allow_pickle=False) as z:
                    p = np.asarray(z["points_radar_m"], float).reshape(-1, 3)
                    dyn = np.asarray(z["dynamic"], bool)
                    oid = np.asarray(z["object_id"], np.int64)
            except (OSError, ValueError, KeyError) as exc:
                raise UsageError(f"--recon {path}: unreadable reconstruction ({exc}); rerun `mmemp reconstruct`") \
                    from None
            if not (len(dyn) == len(oid) == len(p)):
                raise UsageError(f"--recon {path}: arrays of different lengths; rerun `mmemp reconstruct`")
            stamp(rec, reader.time_s(i), i)
            _points(rec, f"{ent}/dynamic", p[dyn], np.full(int(dyn.sum()), FEATURE, np.uint16), size=4.0)
            _points(rec, f"{ent}/static", p[~dyn], np.full(int((~dyn).sum()), UNLABELLED, np.uint16), size=1.5)
            T_wr = reader.T_world_radar(i)
            on = dyn & (oid >= 0) & (oid < len(world.objects))
            est, tru = p[on], np.zeros((int(on.sum()), 3))
            for o in np.unique(oid[on]):
                sel = oid[on] == o
                mesh = world.objects[int(o)].visual_mesh_local.copy()
                mesh.apply_transform(truth.T_world_object[i, int(o)])
                x_world = est[sel] @ T_wr[:3, :3].T + T_wr[:3, 3]
                tru[sel] = (nearest_surface_points(mesh, x_world) - T_wr[:3, 3]) @ T_wr[:3, :3]
            _points(rec, f"{ent}/truth", tru, np.full(len(tru), FEATURE_TRUTH, np.uint16), size=4.0)
            rec.log(f"{ent}/error", rr.LineStrips3D(np.stack([est, tru], axis=1).astype(np.float32),
                                                    colors=[(255, 255, 255)], radii=rr.Radius.ui_points(1.0)))
            if len(est):
                rec.log(f"recon/{name}/dyn_error_m", rr.Scalars(float(np.median(np.linalg.norm(est - tru, axis=1)))))
        ents.append(ent)
    return ents


def log_results(rec: rr.RecordingStream, reader: SequenceReader, world, *, points: list[str], refine: list[str],
                recon: list[str]) -> list[str]:
    """Every asked-for mmemp result; returns the entity roots written. MmempError becomes UsageError."""
    from mmemp.errors import MmempError
    from mmemp.pipeline.evaluate import truth_threshold
    from mmemp.pipeline.truth import visible_truth

    try:
        taken: set[str] = set()
        layers = []
        if points or refine:
            snr_min = truth_threshold(reader, None)
            for i in reader.complete_frames("radar"):
                stamp(rec, reader.time_s(i), i)
                vis = visible_truth(reader, i, snr_min)
                _points(rec, "world/radar/truth_visible", vis["xyz_m"], np.full(len(vis["xyz_m"]), TRUTH, np.uint16),
                        size=2.0)
            layers.append("world/radar/truth_visible")
        for d in points:
            layers.append(log_points(rec, reader, d, _unique(Path(d).resolve().name, taken), "world/radar/points"))
        for d in refine:
            layers.append(log_refine(rec, reader, d, _unique(Path(d).resolve().name, taken)))
        for d in recon:
            layers += log_recon(rec, reader, world, d)
        return layers
    except MmempError as exc:
        raise UsageError(str(exc)) from None
