"""Detections with exact multipath labels in the Radar Ghost Dataset's convention (Kraus et al., IROS 2021).

The dataset (flkraus/ghosts, ``label_convention.md``) labels each radar detection with an integer
``label_id``: ``0`` background, ``-1`` ignore, ``-2`` noise, or four digits ``CMTO``:

- C class: 1 pedestrian, 2 cyclist, 3 car, 4 large vehicle, 5 motorcycle;
- M main object: 1 for the sequence's main object, 0 for any other;
- T bounce type: 1 type 1 (the last bounce is on the object: the ghost appears in the object's
  direction), 2 type 2 (the last bounce is on a reflecting surface: it appears behind the
  surface), 3 either, 0 undecided;
- O bounce order: 1 real (first order), 2 second, 4 third (only with the last bounce on a
  surface; a third order ending on the object is "undecided"), 0 undecided / higher.

For other objects than the main one, multipath is always ``C000`` (type and order undecided),
as the convention asks. A detection here is exact: from the store's path truth.

How a detection gets its label (a points directory made from the store):

1. Noise: a point whose cell holds less path energy than the noise power
   (``PointCloud.is_noise``) is ``-2``.
2. Its path: every path's energy in the detection's RD cell is ``power_w |W_r|^2 |W_d|^2``
   (the Hann responses of :mod:`simtest.truth.radar`); the candidates are paths carrying at
   least a tenth of the strongest one's. A second-order path A -> B and its reverse B -> A are
   equal in delay, Doppler and power (monostatic reciprocity) and differ only in the direction
   of arrival, so among the candidates the path whose apparent direction is nearest to the
   detection's direction is taken.
3. Its object: the last non-static object among the path's interactions (object kinds from the
   store's manifest). A path touching only static objects (road, walls) is background ``0``,
   real or not: the dataset annotates road users only. The main object is the one named, or by
   default the non-static object with the most real detections in the sequence.
4. Type: 1 when the path's last interaction is on its object, 2 when it is on a surface; 3 when
   candidates of both types lie within one azimuth resolution of the detection's direction. A
   MIMO array sees a path at the mean of its departure and arrival directions, so a second-order
   pair A -> B, B -> A appears at one angle: such detections are "type 1 or 2" (T = 3), as the
   convention has it for an object on the line between radar and mirror; a third-order path
   surface -> object -> surface departs and arrives via the surface (type 2).
   Order: the path's interaction count (1, 2, 3 -> 1, 2, 4), undecided above 3.

The output is an HDF5 file with a ``radar`` compound dataset of the dataset's field names
(``frame, frame_timestamp, timestamp, sensor, x_cc, y_cc, r_sc, phi_sc, vr_sc, amp, uuid,
label_id, instance_id, human_readable_label, group, mirror``) and, after them, the exact truth the
code condenses: ``z_sc``, ``theta_sc``, ``snr_db``, ``n_bounces``, ``bounce_type`` (1 / 2 / 0),
``object_id``, ``surface_id``. Differences, said in the file's attributes: ``amp`` holds the
detection's SNR [dB] (the dataset's amplitude unit is not published); ``vr_sc`` is positive for
approaching points (the testbed's sign); car coordinates are the store's ego frame; no lidar.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mmemp.datasets.base import DatasetError

__all__ = ["CLASS_CODES", "GhostLabels", "decode_label", "export_ghost", "ghost_labels", "path_cell_energy"]

#: the dataset's class digit of the testbed's object kinds (static objects have none)
CLASS_CODES = {"pedestrian": 1, "cyclist": 2, "car": 3, "truck": 4, "large_vehicle": 4, "motorcycle": 5}
_CLASS_NAMES = {1: "pedestrian", 2: "cyclist", 3: "car", 4: "large_vehicle", 5: "motorcycle"}
_ORDER_DIGIT = {1: 1, 2: 2, 3: 4}
CANDIDATE_FRACTION = 0.1


def decode_label(label_id: int) -> str:
    """Human-readable text of a ``label_id`` (the dataset's ``human_readable_label``)."""
    special = {0: "background", -1: "ignore", -2: "noise"}
    if label_id in special:
        return special[label_id]
    v = abs(int(label_id))
    c, m, t, o = v // 1000 % 10, v // 100 % 10, v // 10 % 10, v % 10
    kind = {1: "type1", 2: "type2", 3: "type1or2", 0: "undecided"}[t] if t in (0, 1, 2, 3) else f"t{t}"
    order = {1: "real", 2: "2nd", 4: "3rd", 3: "1st_or_2nd", 6: "2nd_or_3rd", 0: "undecided"}.get(o, f"o{o}")
    return f"{_CLASS_NAMES.get(c, f'class{c}')} {'main' if m else 'other'} " + \
        ("real" if (t, o) == (1, 1) else f"{kind} {order}")


class GhostLabels:
    """Per-detection exact labels of one frame (arrays [N]); see the module notes."""

    def __init__(self, n: int) -> None:
        self.label_id = np.zeros(n, np.int32)
        self.n_bounces = np.zeros(n, np.int8)
        self.bounce_type = np.zeros(n, np.int8)
        self.object_id = np.full(n, -1, np.int16)
        self.surface_id = np.full(n, -1, np.int16)


def path_cell_energy(paths, preset, range_bin: np.ndarray, doppler_bin: np.ndarray,
                     migrate: bool = False) -> np.ndarray:
    """[P, N] per-channel energy [W] of each path in each of N cells: ``power_w`` times its RD kernel there.

    Summed over single-bounce (multipath) paths and times the channel count, this is the cell
    truth's ``energy_real_w`` (``energy_multipath_w``) of :mod:`simtest.truth.radar`. ``migrate``:
    the store was made with ``[solver] intra_frame_motion`` (its manifest says so), so a path's
    range migrates across the chirps and its kernel is the truth's non-separable one.
    """
    from simtest.truth.radar import path_cell_kernel

    return np.asarray(paths.power_w, np.float64)[:, None] * path_cell_kernel(
        paths.range_m, paths.radial_velocity_mps, preset, range_bin, doppler_bin, migrate=migrate)


def _azimuth_resolution_rad(preset) -> float:
    y = np.asarray(preset.virtual_positions_m)[:, 1]
    aperture = float(y.max() - y.min()) + preset.wavelength_m / 2
    return preset.wavelength_m / aperture


def ghost_labels(cloud, paths, preset, T_world_radar: np.ndarray, kinds: list[str], main_id: int | None,
                 migrate: bool = False) -> GhostLabels:
    """Exact Radar-Ghost-Dataset labels of one frame's detections (module notes, steps 1-4).

    Args:
        cloud: labelled PointCloud of the frame (radar frame; ``is_noise`` used where present).
        paths: the frame's PathTruth.
        preset: radar preset.
        T_world_radar: [4, 4] radar pose (for the paths' apparent positions).
        kinds: object kind per object id (``static``, ``car``, ``pedestrian``, ...).
        main_id: the main object's id (None: no main object).
        migrate: the store was made with ``[solver] intra_frame_motion`` (:func:`path_cell_energy`).
    """
    n = len(cloud)
    out = GhostLabels(n)
    if n == 0:
        return out
    static = np.array([k not in CLASS_CODES for k in kinds] + [True])  # index -1 -> True
    e = path_cell_energy(paths, preset, cloud.range_bin, cloud.doppler_bin, migrate=migrate)
    T = np.asarray(T_world_radar, np.float64)
    app = (np.asarray(paths.apparent_position_world_m, np.float64) - T[:3, 3]) @ T[:3, :3]
    u_path = app / np.maximum(np.linalg.norm(app, axis=1, keepdims=True), 1e-9)
    xyz = np.asarray(cloud.xyz_m, np.float64)
    u_det = xyz / np.maximum(np.linalg.norm(xyz, axis=1, keepdims=True), 1e-9)
    res = _azimuth_resolution_rad(preset)
    objects = np.asarray(paths.objects, np.int64)
    n_int = np.asarray(paths.n_interactions, np.int64)
    noise = cloud.is_noise if cloud.is_noise is not None else np.zeros(n, bool)
    for k in range(n):
        col = e[:, k]
        if noise[k] or col.size == 0 or col.max() <= 0:
            out.label_id[k] = -2
            continue
        cand = np.flatnonzero(col >= CANDIDATE_FRACTION * col.max())
        ang = np.arccos(np.clip(u_path[cand] @ u_det[k], -1.0, 1.0))
        best = cand[int(np.argmin(ang))]
        order = int(n_int[best])
        seq = objects[best, :order]
        owner = next((int(o) for o in seq[::-1] if o >= 0 and not static[o]), -1)
        out.n_bounces[k] = order
        out.object_id[k] = owner
        surfaces = [int(o) for o in seq if o >= 0 and o != owner]
        if order >= 2:
            out.bounce_type[k] = 1 if seq[-1] == owner else 2
            out.surface_id[k] = surfaces[-1] if surfaces else -1
        if owner < 0:
            continue  # static environment only: background
        c = CLASS_CODES[kinds[owner]]
        main = main_id is not None and owner == main_id
        if order == 1:
            t_digit, o_digit = 1, 1
        elif not main:
            t_digit, o_digit = 0, 0
        else:
            t_digit = int(out.bounce_type[k])
            # the other type within one resolution cell of the detection's direction: "type 1 or 2"
            near = cand[ang <= res]
            types = {1 if objects[p, n_int[p] - 1] == owner else 2 for p in near
                     if n_int[p] == order and owner in objects[p, :n_int[p]]}
            if types == {1, 2}:
                t_digit = 3
            o_digit = _ORDER_DIGIT.get(order, 0)
            if order == 3 and t_digit == 1:
                o_digit = 0  # third order ending on the object: undecided by the convention
        out.label_id[k] = c * 1000 + int(main) * 100 + t_digit * 10 + o_digit
    return out


def _main_object(pdir, reader, kinds: list[str]) -> int | None:
    counts: dict[int, int] = {}
    for i in pdir.frames:
        cloud, _ = pdir.load(i)
        if not cloud.labelled:
            continue
        real = cloud.is_real if cloud.is_real is not None else ~cloud.is_multipath
        for o in np.asarray(cloud.object_id)[real]:
            if o >= 0 and kinds[o] in CLASS_CODES:
                counts[int(o)] = counts.get(int(o), 0) + 1
    return max(counts, key=counts.get) if counts else None


def export_ghost(data: str | Path, points: str | Path, out: str | Path, main_object: str | None = None,
                 progress: bool = False) -> Path:
    """Write a points directory's detections with exact labels as a Radar-Ghost-Dataset HDF5 file.

    Args:
        data: the sequence store the points come from.
        points: points directory (``mmemp baseline`` / ``enhance`` / ``refine``), labelled.
        out: output ``.h5`` file.
        main_object: name of the main object (default: the road user with the most real detections).
        progress: progress bar.

    Returns:
        The written file.
    """
    import h5py

    from mmemp.pipeline import PointsDirectory
    from mmemp.pipeline.points import progress_bar
    from mmemp.pipeline.truth import label_points, truth_noise_power_w
    from simtest.store import open_sequence

    reader = open_sequence(data)
    pdir = PointsDirectory.open(points)
    pdir.check_store(reader)
    kinds = list(reader.manifest.get("object_kinds", []))
    names = list(reader.object_names)
    if len(kinds) != len(names):
        raise DatasetError(f"{data}: manifest [object_kinds] does not list every object; regenerate the store")
    if main_object is not None:
        if main_object not in names:
            raise DatasetError(f"{data}: no object '{main_object}' (objects: {', '.join(names)})")
        main_id: int | None = names.index(main_object)
        if kinds[main_id] not in CLASS_CODES:
            raise DatasetError(f"'{main_object}' is {kinds[main_id]}; the main object must be a road user "
                               f"({', '.join(sorted(CLASS_CODES))})")
    else:
        main_id = _main_object(pdir, reader, kinds)
    preset = reader.preset
    T_ego_radar = np.asarray(reader.manifest["T_ego_radar"], np.float64)
    noise_w = truth_noise_power_w(preset)
    migrate = bool(reader.manifest.get("solver", {}).get("intra_frame_motion", False))
    rows = []
    for i in progress_bar(pdir.frames, len(pdir.frames), "export ghost", progress):
        cloud, _ = pdir.load(i)
        cloud = label_points(cloud, reader.cells(i), noise_w)
        lab = ghost_labels(cloud, reader.paths(i), preset, reader.T_world_radar(i), kinds, main_id, migrate)
        xyz = np.asarray(cloud.xyz_m, np.float64)
        xyz_cc = xyz @ T_ego_radar[:3, :3].T + T_ego_radar[:3, 3]
        t = reader.time_s(i)
        for k in range(len(cloud)):
            lid = int(lab.label_id[k])
            surf = int(lab.surface_id[k])
            rows.append((i, t, t, b"radar", xyz_cc[k, 0], xyz_cc[k, 1], cloud.range_m[k], cloud.azimuth_rad[k],
                         cloud.radial_velocity_mps[k], cloud.snr_db[k], f"{i:06d}-{k:05d}".encode(), lid,
                         int(lab.object_id[k]) if lid not in (0, -1, -2) else -1, decode_label(lid).encode(), False,
                         names[surf].encode() if surf >= 0 else b"", xyz[k, 2], cloud.elevation_rad[k],
                         cloud.snr_db[k], lab.n_bounces[k], lab.bounce_type[k], lab.object_id[k], surf))
    dtype = np.dtype([("frame", "<i8"), ("frame_timestamp", "<f8"), ("timestamp", "<f8"), ("sensor", "S8"),
                      ("x_cc", "<f8"), ("y_cc", "<f8"), ("r_sc", "<f8"), ("phi_sc", "<f8"), ("vr_sc", "<f8"),
                      ("amp", "<f8"), ("uuid", "S16"), ("label_id", "<i4"), ("instance_id", "<i4"),
                      ("human_readable_label", "S40"), ("group", "?"), ("mirror", "S40"), ("z_sc", "<f8"),
                      ("theta_sc", "<f8"), ("snr_db", "<f8"), ("n_bounces", "i1"), ("bounce_type", "i1"),
                      ("object_id", "<i2"), ("surface_id", "<i2")])
    table = np.array(rows, dtype=dtype)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        ds = f.create_dataset("radar", data=table, compression="gzip")
        ds.attrs["label_convention"] = "Radar Ghost Dataset CMTO (flkraus/ghosts label_convention.md), exact truth"
        ds.attrs["amp"] = "detection SNR [dB] (not the dataset's amplitude unit)"
        ds.attrs["vr_sc"] = "radial velocity [m/s], positive approaching"
        ds.attrs["cc"] = "car coordinates: the store's ego frame (x forward, y left, z up)"
        f.attrs["store"] = str(Path(data).resolve())
        f.attrs["points"] = str(Path(points).resolve())
        f.attrs["main_object"] = "" if main_id is None else names[main_id]
        f.attrs["objects"] = json.dumps(dict(zip(names, kinds)))
    tmp.replace(out)
    return out
