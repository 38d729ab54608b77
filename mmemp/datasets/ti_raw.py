"""Raw ADC captures of TI radars in and out: DCA1000 ``adc_data.bin``, the MMWCAS cascade's chip files, ``.npy``.

A *capture folder* holds the frames and the chirp configuration they were recorded with
(:mod:`mmemp.datasets.ti_config`: an mmWave Studio Lua script or ``*.mmwave.json``, an SDK ``.cfg``, a
preset ``.toml``; or a preset named with ``--preset``). The reader turns each frame into the
testbed's ADC cube ``[C, chirps per TX, samples]`` (channel ``c = slot * n_rx + rx``, slot the TDM
chirp of the loop), range-Doppler processes it with the testbed's own processing
(:func:`simtest.radar.processing.range_doppler`) into ``rd_cube`` / ``rdm_db`` (dB of ADC codes
squared: an arbitrary reference), and gives the preset derived from the configuration.

Sample orderings (int16 little-endian throughout; ``docs/datasets.md`` cites TI's documents):

- **DCA1000, 2 LVDS lanes** (xWR16xx / xWR18xx / IWR6843): frame -> loop -> chirp of the loop ->
  RX -> samples, each pair of samples as ``I(n) I(n+1) Q(n) Q(n+1)``.
- **DCA1000, 4 LVDS lanes** (xWR14xx / xWR12xx, AWR2243 on four lanes): frame -> loop -> chirp ->
  sample -> ``I`` of lanes 1-4 then ``Q`` of lanes 1-4, RX r on lane r+1 (a disabled RX's lane is 0).
- **MMWCAS cascade** (``master_NNNN_data.bin``, ``slave1`` .. ``slave3``): per chip and frame, loop ->
  chirp -> sample -> RX 0-3 -> ``I Q``. The 16 recorded RX (master 0-3, slave1 4-7, ...) are put in
  TI's cascade order (:data:`~mmemp.datasets.ti_config.CASCADE_RX_ID`): channel k of the cube is
  recorded RX ``CASCADE_RX_ID[k]``, the order of ``awr2243_cascade``'s ``rx`` positions.
- **.npy frames** (the OpenRadar assets): one file per frame, complex ``[loops, C virtual, samples]``
  (or ``[loops x n_tx, n_rx, samples]``, chirps in TDM order), whose real and imaginary parts hold
  the 16-bit two's-complement codes, stored signed or as unsigned 0..65535; each part is converted
  with ``((v + 32768) mod 65536) - 32768``. A one-channel ``[chirps, samples]`` file is listed as
  skipped (it is not a cube of the configuration's channels).

``iq_swap`` in the configuration swaps I and Q back; 12- and 14-bit codes are sign-extended as TI's
MATLAB reader does. A file that is not a whole number of frames of the configuration, holds other
frames than configured, or has a shape that fits no layout is one :class:`DatasetError` line.
Writers of the same formats take int16 codes ``[frames, C, chirps, samples, 2]`` (last axis I, Q)
and round-trip bit-exactly through the reader. Files are read with ``allow_pickle=False``.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from contextvars import ContextVar
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.datasets.base import DatasetError, RealFrame, rdm_db_of_cube
from mmemp.datasets.ti_config import CASCADE_RX_ID, ChirpConfig, config_from_preset, find_config, read_config

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset

__all__ = ["CHIPS", "TiCapture", "decode_cascade", "decode_dca1000", "encode_cascade", "encode_dca1000",
           "export_ti_raw", "is_ti_capture", "npy_codes", "use_preset", "write_capture", "write_cascade",
           "write_dca1000", "write_npy_frames"]

CHIPS = ("master", "slave1", "slave2", "slave3")
_CHIP_FILE = re.compile(r"^(master|slave1|slave2|slave3)_(\d{4})_data\.bin$")
_PRESET: ContextVar[str | None] = ContextVar("ti_raw_preset", default=None)


@contextlib.contextmanager
def use_preset(preset: str | None) -> Iterator[None]:
    """Within the block, capture folders are read with this preset as their configuration (``--preset``)."""
    token = _PRESET.set(preset)
    try:
        yield
    finally:
        _PRESET.reset(token)


def _data_files(root: Path) -> tuple[str, list]:
    """(format, files) of a capture folder: cascade chip-file sets, one DCA1000 .bin, or the .npy frames."""
    names = sorted(p.name for p in root.iterdir() if p.is_file())
    sets: dict[str, dict[str, Path]] = {}
    for n in names:
        if m := _CHIP_FILE.match(n):
            sets.setdefault(m.group(2), {})[m.group(1)] = root / n
    if sets:
        for idx, s in sorted(sets.items()):
            missing = [c for c in CHIPS if c not in s]
            if missing:
                raise DatasetError(f"{root}: cascade capture {idx} lacks {missing[0]}_{idx}_data.bin (it needs "
                                   f"{', '.join(c + '_' + idx + '_data.bin' for c in CHIPS)})")
        return "cascade", [tuple(s[c] for c in CHIPS) for _, s in sorted(sets.items())]
    bins = [n for n in names if n.endswith(".bin") and not n.endswith("_idx.bin")]
    if "adc_data.bin" in bins:
        return "dca1000", [root / "adc_data.bin"]
    if len(bins) == 1:
        return "dca1000", [root / bins[0]]
    if len(bins) > 1:
        raise DatasetError(f"{root}: several .bin files ({', '.join(bins[:4])}); keep the DCA1000 capture to read "
                           "(adc_data.bin) or the four cascade files")
    npys = [root / n for n in names if n.endswith(".npy")]
    return ("npy", npys) if npys else ("", [])


def is_ti_capture(path: str | Path) -> bool:
    """A folder of raw TI frames with a chirp configuration beside them (or a preset named by :func:`use_preset`)."""
    root = Path(path)
    try:
        fmt, _ = _data_files(root)
    except DatasetError:
        return True  # the reader says what is wrong
    if not fmt:
        return False
    if _PRESET.get() is not None:
        return True
    try:
        return find_config(root) is not None
    except DatasetError:
        return True


# -- sample orderings -------------------------------------------------------------------------------


def _sign_extend(raw: np.ndarray, bits: int) -> np.ndarray:
    if bits == 16:
        return raw
    v = raw.astype(np.int32) & ((1 << bits) - 1)
    return np.where(v >= 1 << (bits - 1), v - (1 << bits), v).astype(np.int16)


def _unsign(codes: np.ndarray, bits: int) -> np.ndarray:
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if codes.size and (codes.min() < lo or codes.max() > hi):
        raise DatasetError(f"codes span {codes.min()} .. {codes.max()}, outside a {bits}-bit ADC's {lo} .. {hi}")
    if bits == 16:
        return codes.astype(np.int16)
    return (codes.astype(np.int32) & ((1 << bits) - 1)).astype(np.int16)


def frame_values(cfg: ChirpConfig, fmt: str) -> int:
    """int16 values of one frame in a format (per chip file on the cascade; 4 lane slots on 4 lanes)."""
    per_chirp = 2 * cfg.samples * (4 if fmt == "cascade" or cfg.lanes == 4 else cfg.n_rx)
    return per_chirp * cfg.n_tx * cfg.loops


def decode_dca1000(raw: np.ndarray, cfg: ChirpConfig) -> np.ndarray:
    """One frame of DCA1000 int16 values -> codes [C, loops, samples, 2] (I, Q), C = slot * n_rx + rx."""
    M, R, K, S = cfg.n_tx, cfg.n_rx, cfg.loops, cfg.samples
    raw = _sign_extend(np.asarray(raw, dtype="<i2"), cfg.adc_bits)
    if cfg.lanes == 4:
        x = raw.reshape(K, M, S, 2, 4)[..., list(cfg.rx)]             # [K, M, S, iq, rx]
        codes = x.transpose(1, 4, 0, 2, 3)                           # [M, R, K, S, iq]
    else:
        if S % 2:
            raise DatasetError(f"{cfg.source}: {S} samples per chirp; the 2-lane layout carries samples in pairs")
        x = raw.reshape(K, M, R, S // 2, 2, 2)                       # [K, M, R, pair, iq, sample of pair]
        codes = x.transpose(1, 2, 0, 3, 5, 4)                        # [M, R, K, pair, sample, iq]
    codes = np.ascontiguousarray(codes).reshape(M * R, K, S, 2)
    return codes[..., ::-1].copy() if cfg.iq_swap else codes


def encode_dca1000(codes: np.ndarray, cfg: ChirpConfig) -> np.ndarray:
    """Inverse of :func:`decode_dca1000`: codes [C, loops, samples, 2] -> the frame's int16 values."""
    M, R, K, S = cfg.n_tx, cfg.n_rx, cfg.loops, cfg.samples
    c = _unsign(np.asarray(codes), cfg.adc_bits)
    if cfg.iq_swap:
        c = c[..., ::-1]
    c = c.reshape(M, R, K, S, 2)
    if cfg.lanes == 4:
        out = np.zeros((K, M, S, 2, 4), np.int16)
        out[..., list(cfg.rx)] = c.transpose(2, 0, 3, 4, 1)
    else:
        out = c.reshape(M, R, K, S // 2, 2, 2).transpose(2, 0, 1, 3, 5, 4)
    return np.ascontiguousarray(out, dtype="<i2").reshape(-1)


def decode_cascade(chips: list[np.ndarray], cfg: ChirpConfig) -> np.ndarray:
    """One frame of the four chip files' int16 values -> codes [slot * 16 + k, loops, samples, 2], RX in TI's order."""
    M, K, S = cfg.n_tx, cfg.loops, cfg.samples
    rec = np.stack([_sign_extend(np.asarray(c, "<i2"), cfg.adc_bits).reshape(K, M, S, 4, 2) for c in chips], axis=3)
    rec = rec.reshape(K, M, S, 16, 2)[:, :, :, list(CASCADE_RX_ID)]    # recorded RX -> TI's order
    codes = np.ascontiguousarray(rec.transpose(1, 3, 0, 2, 4)).reshape(M * 16, K, S, 2)
    return codes[..., ::-1].copy() if cfg.iq_swap else codes


def encode_cascade(codes: np.ndarray, cfg: ChirpConfig) -> list[np.ndarray]:
    """Inverse of :func:`decode_cascade`: the four chips' int16 values of one frame."""
    M, K, S = cfg.n_tx, cfg.loops, cfg.samples
    c = _unsign(np.asarray(codes), cfg.adc_bits)
    if cfg.iq_swap:
        c = c[..., ::-1]
    ordered = c.reshape(M, 16, K, S, 2).transpose(2, 0, 3, 1, 4)        # [K, M, S, TI order, iq]
    rec = np.empty_like(ordered)
    rec[:, :, :, list(CASCADE_RX_ID)] = ordered
    return [np.ascontiguousarray(rec[:, :, :, 4 * d:4 * d + 4], dtype="<i2").reshape(-1) for d in range(4)]


def _npy_is_frame(shape: tuple[int, ...], cfg: ChirpConfig, path: Path) -> bool:
    """True for a frame's shape, False for a one-channel [chirps, samples] array, else DatasetError."""
    M, R, K, S = cfg.n_tx, cfg.n_rx, cfg.loops, cfg.samples
    if len(shape) == 2 and shape[1] == S and shape[0] in (K, K * M):
        return False
    if shape not in ((K, M * R, S), (K * M, R, S)):
        raise DatasetError(f"{path}: array {list(shape)}; the configuration ({cfg.source}) makes frames of "
                           f"[{K}, {M * R}, {S}] (loops, virtual channels, samples) or [{K * M}, {R}, {S}] "
                           "(chirps, RX, samples)")
    return True


def npy_codes(a: np.ndarray, cfg: ChirpConfig, path: Path) -> np.ndarray:
    """codes [C, loops, samples, 2] of one .npy frame (module notes)."""
    M, R, K, S = cfg.n_tx, cfg.n_rx, cfg.loops, cfg.samples
    shape = tuple(a.shape)
    if not _npy_is_frame(shape, cfg, path):
        raise DatasetError(f"{path}: one channel {list(shape)}; the configuration has {M * R} virtual channels")
    if not (np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a)):
        raise DatasetError(f"{path}: dtype {a.dtype}; expected numbers")
    parts = np.stack([np.real(a), np.imag(a)], axis=-1) if np.iscomplexobj(a) else None
    if parts is None:
        raise DatasetError(f"{path}: real {a.dtype} array; expected complex I + jQ codes")
    bad = not np.all(np.isfinite(parts)) or np.any(parts != np.round(parts))
    if bad or parts.min() < -32768 or parts.max() > 65535:
        raise DatasetError(f"{path}: parts span {parts.min():g} .. {parts.max():g} or are not whole numbers; expected "
                           "16-bit ADC codes (signed, or unsigned 0..65535)")
    v = ((parts.astype(np.int64) + 32768) % 65536 - 32768).astype(np.int16)
    if shape == (K * M, R, S):
        v = v.reshape(K, M * R, S, 2)
    codes = v.transpose(1, 0, 2, 3)
    codes = np.ascontiguousarray(codes)
    return codes[..., ::-1].copy() if cfg.iq_swap else codes


# -- the reader -------------------------------------------------------------------------------------


class TiCapture:
    """Reader of a capture folder (see the module notes).

    Attributes:
        config: the chirp configuration (:class:`~mmemp.datasets.ti_config.ChirpConfig`).
        preset: the testbed preset derived from it.
        format: ``dca1000``, ``cascade`` or ``npy``.
        skipped: {file name: why it is not a frame} (one-channel .npy files).
    """

    layout = "ti-raw"

    def __init__(self, root: str | Path, preset: str | RadarPreset | None = None) -> None:
        from simtest.errors import SimtestError
        from simtest.radar.presets import RadarPreset, load_preset

        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such directory")
        self.format, files = _data_files(self.root)
        if not self.format:
            raise DatasetError(f"{self.root}: no raw frames (adc_data.bin, master/slave1-3_NNNN_data.bin or *.npy)")
        preset = _PRESET.get() if preset is None else preset
        if preset is not None:
            if not isinstance(preset, RadarPreset):
                try:
                    preset = load_preset(preset)
                except SimtestError as exc:
                    raise DatasetError(f"--preset: {' '.join(str(exc).split())}") from None
            self.config, self.preset = config_from_preset(preset, f"preset {preset.name}"), preset
        else:
            path = find_config(self.root)
            if path is None:
                raise DatasetError(f"{self.root}: no chirp configuration beside the frames; add the mmWave Studio "
                                   "script (.lua) or .mmwave.json, the SDK .cfg or a preset .toml, or name the "
                                   "preset (--preset NAME)")
            self.config, self.preset = read_config(path)
        cfg = self.config
        if self.format == "cascade" and cfg.n_rx != 16:
            raise DatasetError(f"{self.root}: cascade chip files, but the configuration ({cfg.source}) has {cfg.n_rx} "
                               "RX; the cascade has 16 (4 chips x 4)")
        if self.format == "dca1000" and cfg.n_rx > 4:
            raise DatasetError(f"{self.root}: a single-chip DCA1000 capture, but the configuration ({cfg.source}) has "
                               f"{cfg.n_rx} RX; a cascade capture is four master/slave chip files")
        self.frame_period_s = cfg.frame_period_s
        self.skipped: dict[str, str] = {}
        self._index: list[tuple] = []
        if self.format == "npy":
            for p in files:
                a = self._load_npy(p)
                if not _npy_is_frame(tuple(a.shape), cfg, p):
                    self.skipped[p.name] = (f"one channel {list(a.shape)}; the configuration has {cfg.n_virtual} "
                                            "virtual channels")
                    continue
                self._index.append((p,))
        else:
            n_vals = frame_values(cfg, self.format)
            for group in files:
                group = group if isinstance(group, tuple) else (group,)
                sizes = [p.stat().st_size for p in group]
                if len(set(sizes)) > 1:
                    raise DatasetError(f"{group[int(np.argmin(sizes))]}: {min(sizes)} bytes, the other chip files "
                                       f"{max(sizes)}: a chip's capture is truncated")
                size, frame_bytes = sizes[0], 2 * n_vals
                n, rest = divmod(size, frame_bytes)
                what = (f"frames of {cfg.samples} samples x {cfg.n_tx * cfg.loops} chirps x "
                        f"{4 if self.format == 'cascade' else cfg.n_rx} RX x I/Q int16 = {frame_bytes} bytes "
                        f"({cfg.source})")
                if n == 0:
                    raise DatasetError(f"{group[0]}: {size} bytes, less than one frame: {what}")
                if rest:
                    raise DatasetError(f"{group[0]}: {size} bytes = {n} whole frames + {rest} bytes: truncated, or not "
                                       f"recorded with this configuration ({what})")
                if cfg.n_frames is not None and len(files) == 1 and n != cfg.n_frames:
                    raise DatasetError(f"{group[0]}: holds {n} frames, the configuration ({cfg.source}) records "
                                       f"{cfg.n_frames}: truncated, or another configuration")
                self._index.extend((group, k * n_vals, n_vals) for k in range(n))
        if not self._index:
            raise DatasetError(f"{self.root}: no frame fits the configuration ({cfg.source}); skipped: "
                               f"{'; '.join(f'{k}: {v}' for k, v in self.skipped.items())}")

    @staticmethod
    def _load_npy(path: Path) -> np.ndarray:
        try:
            return np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise DatasetError(f"{path}: unreadable .npy ({type(exc).__name__}); object arrays are refused") from None

    def frames(self) -> list[int]:
        return list(range(len(self._index)))

    def name(self, index: int) -> str:
        entry = self._index[index]
        if self.format == "npy":
            return entry[0].stem
        return f"{entry[0][0].stem}:{entry[1] // entry[2]}"

    def codes(self, index: int) -> np.ndarray:
        """int16 ADC codes [C, loops, samples, 2] (I, Q) of frame ``index``."""
        if not 0 <= int(index) < len(self._index):
            raise DatasetError(f"{self.root}: no frame {index} ({len(self._index)} frames)")
        entry = self._index[int(index)]
        if self.format == "npy":
            a = np.asarray(self._load_npy(entry[0]))
            return npy_codes(a, self.config, entry[0])
        group, offset, n_vals = entry
        raw = []
        for p in group:
            v = np.fromfile(p, dtype="<i2", count=n_vals, offset=2 * offset)
            if v.size != n_vals:
                raise DatasetError(f"{p}: ends inside frame {index}; the file changed while being read")
            raw.append(v)
        return decode_cascade(raw, self.config) if self.format == "cascade" else decode_dca1000(raw[0], self.config)

    def adc_cube(self, index: int) -> np.ndarray:
        """[C, chirps per TX, samples] complex64 ADC cube in ADC codes (I + jQ)."""
        c = self.codes(index).astype(np.float32)
        return (c[..., 0] + 1j * c[..., 1]).astype(np.complex64)

    def frame(self, index: int) -> RealFrame:
        from simtest.radar.processing import range_doppler

        cube = range_doppler(self.adc_cube(index))
        t = None if self.frame_period_s is None else int(index) * self.frame_period_s
        return RealFrame(index=int(index), name=self.name(int(index)), rdm_db=rdm_db_of_cube(cube), rd_cube=cube,
                         time_s=t)


# -- writers ----------------------------------------------------------------------------------------


def _check_codes(codes: np.ndarray, cfg: ChirpConfig, n_rx: int | None = None) -> np.ndarray:
    a = np.asarray(codes)
    want = (cfg.n_tx * (n_rx or cfg.n_rx), cfg.loops, cfg.samples, 2)
    if a.ndim != 5 or tuple(a.shape[1:]) != want or not np.issubdtype(a.dtype, np.integer):
        raise DatasetError(f"codes are {a.dtype} {list(a.shape)}; the configuration needs integer "
                           f"[frames, {want[0]}, {want[1]}, {want[2]}, 2] (I, Q)")
    return a


def write_dca1000(path: str | Path, codes: np.ndarray, cfg: ChirpConfig) -> Path:
    """Write codes [frames, C, loops, samples, 2] as a DCA1000 ``adc_data.bin`` in the configuration's lane layout."""
    path = Path(path)
    a = _check_codes(codes, cfg)
    with open(path, "wb") as f:
        for fr in a:
            encode_dca1000(fr, cfg).tofile(f)
    return path


def write_cascade(folder: str | Path, codes: np.ndarray, cfg: ChirpConfig, capture: int = 0) -> list[Path]:
    """Write codes [frames, n_tx * 16, loops, samples, 2] as the four chip files ``<chip>_NNNN_data.bin``."""
    folder = Path(folder)
    a = _check_codes(codes, cfg, 16)
    paths = [folder / f"{c}_{capture:04d}_data.bin" for c in CHIPS]
    files = [open(p, "wb") for p in paths]
    try:
        for fr in a:
            for f, chip in zip(files, encode_cascade(fr, cfg)):
                chip.tofile(f)
    finally:
        for f in files:
            f.close()
    return paths


def write_npy_frames(folder: str | Path, codes: np.ndarray, cfg: ChirpConfig) -> list[Path]:
    """Write codes as OpenRadar-style frames ``frame_NNNNNN.npy``: complex128 [loops, C, samples], parts 0..65535."""
    folder = Path(folder)
    a = _check_codes(codes, cfg)
    out = []
    for i, fr in enumerate(a):
        c = _unsign(fr, 16)
        if cfg.iq_swap:
            c = c[..., ::-1]
        u = (c.astype(np.int64) % 65536).astype(np.float64)       # the assets' unsigned form
        x = (u[..., 0] + 1j * u[..., 1]).transpose(1, 0, 2)         # [loops, C, samples]
        p = folder / f"frame_{i:06d}.npy"
        np.save(p, np.ascontiguousarray(x))
        out.append(p)
    return out


def write_capture(folder: str | Path, codes: np.ndarray, cfg: ChirpConfig, fmt: str) -> Path:
    """A capture folder: the frames in ``fmt`` (``dca1000``, ``cascade``, ``npy``) and ``capture.mmwave.json``."""
    import dataclasses

    from mmemp.datasets.ti_config import write_mmwave_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if fmt == "dca1000":
        write_dca1000(folder / "adc_data.bin", codes, cfg)
    elif fmt == "cascade":
        write_cascade(folder, codes, cfg)
    elif fmt == "npy":
        write_npy_frames(folder, codes, cfg)
    else:
        raise DatasetError(f"unknown capture format {fmt!r} (dca1000, cascade, npy)")
    n = len(np.asarray(codes))
    write_mmwave_json(folder / "capture.mmwave.json", dataclasses.replace(cfg, n_frames=n if fmt != "npy" else None))
    return folder


def export_ti_raw(store: str | Path, folder: str | Path, fmt: str) -> tuple[Path, int]:
    """A store's ADC codes as a TI capture folder (:func:`write_capture`): (folder, frames written).

    The store must be made with ``[store] adc = true`` (``radar/adc_codes``); the configuration is the store
    preset's (:func:`~mmemp.datasets.ti_config.config_from_preset`) with its ADC's bits and the frame period,
    so :class:`TiCapture` reads the stored codes back bit for bit and its ``adc_cube`` is the store's ADC
    cube in codes (the store's cube is ``(code + 0.5) * step`` sqrt(W):
    :func:`simtest.store.zarr_store.adc_from_codes`).
    """
    import dataclasses

    from mmemp.datasets.ti_config import config_from_preset
    from simtest.store import open_sequence

    reader = open_sequence(store)
    frames = reader.complete_frames()
    if frames != list(range(reader.n_frames)):
        raise DatasetError(f"{store}: {reader.n_frames - len(frames)} of {reader.n_frames} radar frames are incomplete "
                           "(a capture holds consecutive frames); rerun the generating command with --resume")
    p = reader.preset
    adc = p.hardware.adc if p.hardware is not None else None
    if adc is None or not (reader.manifest.get("store") or {}).get("adc"):
        raise DatasetError(f"{store}: the store holds no ADC codes; generate it with [store] adc = true in the scene "
                           "(a preset with [hardware.adc])")
    period = float(reader.time_s(1) - reader.time_s(0)) if len(frames) > 1 else None
    cfg = dataclasses.replace(config_from_preset(p, f"store {Path(store).name} (preset {p.name})"),
                              adc_bits=adc.bits, frame_period_s=period)
    codes = np.stack([reader.adc_codes(i) for i in frames])
    return write_capture(folder, codes, cfg, fmt), len(frames)
