"""Array calibration against a corner reflector: per-channel complex corrections of the virtual array.

What TI's cascade calibration does (its mmWave Studio cascade processing): a corner reflector stands at a
known range and direction; at the reflector's range-Doppler cell every virtual channel ``c`` should read
the ideal steering vector ``s_c = exp(-j 2 pi u . p_c / lambda)`` (``docs/store.md``) times one common
complex amplitude; what it reads instead is ``x_c = g_c s_c A``, with ``g_c`` the board's channel error
(``simtest.radar.hardware``'s ``[hardware.mismatch]``). The correction of channel c is

    k_c = (x_ref / s_ref) / (x_c / s_c) = g_ref / g_c

normalised to a reference channel (``k_ref = 1``, channel 0: TX 0, RX 0), so that ``k_c x_c`` of any later
target is the ideal array's channel vector times one common factor. The beamformer multiplies every
snapshot by ``k`` (:class:`mmemp.baselines.angle.FftBeamformer`'s ``array_cal``).

Steps (:func:`calibrate_store`): in every complete radar frame, the cell of largest channel-summed power
within :data:`SEARCH_M` of the given range (any Doppler bin) is the reflector's; its channel vector is
TDM-compensated with the cell's radial velocity (a static reflector: no change; folds are not tested, so
the reflector must move slower than ``v_max``), divided by the steering vector toward the given azimuth
(elevation 0: the reflector at the radar's height), normalised to the reference channel, and the
per-frame vectors are averaged (the frame's common phase, LO phase noise included, drops out with the
normalisation).

What a single reflector cannot take out: the coupling of neighbouring RX elements
(``rx_coupling_db``) is not a per-channel gain, its effect depends on the direction; calibrated at one
azimuth, the coupling's factor at that azimuth (one per RX) goes into the corrections and its change at
another azimuth is left (a few per cent of amplitude for -25 dB). The ``residual_db`` of a calibration
says how much of it is not a per-TX times per-RX product: the power of the corrections outside their best
rank-one (TX x RX) fit, relative to their total power [dB] (noise and clutter in the reflector's cell make
it; the board of ``awr2243_cascade_uncal`` at 6 m: -78 dB; none left at all is written as null).

File (JSON, ``mmemp calibrate-array -o FILE``; never a pickle): ``format`` ``mmemp-array-calibration``,
the preset's name, ``n_tx``, ``n_rx``, the reference channel, per channel (``c = tx n_rx + rx``) the
correction's gain in dB and phase in degrees, the reflector's range, azimuth, cell and SNR, the frames
used and the residual.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mmemp.errors import MmempError

if TYPE_CHECKING:
    import numpy as np

    from simtest.radar.presets import RadarPreset

__all__ = ["ARRAY_CAL_FORMAT", "SEARCH_M", "ArrayCalibration", "add_commands", "calibrate_cube", "calibrate_store",
           "corrections_for", "load_array_cal", "row_sidelobe_db"]

ARRAY_CAL_FORMAT = "mmemp-array-calibration"
#: the reflector's cell is searched within this distance of the given range [m]
SEARCH_M = 1.0


@dataclass(frozen=True, eq=False)
class ArrayCalibration:
    """Per-channel complex corrections of one board (module doc).

    Attributes:
        preset: the radar preset's name.
        n_tx, n_rx: the array's TX and RX counts (channel ``c = tx n_rx + rx``).
        corrections: [C] complex128, ``k_c``; the beamformer multiplies channel c by it.
        reference_channel: the channel with ``k = 1``.
        reflector: range_m (the cell's), azimuth_deg (given), elevation_deg, range_bin, doppler_bin, snr_db.
        frames: the radar frames averaged.
        residual_db: power outside the best per-TX x per-RX fit over the total [dB]; None if none is left.
    """

    preset: str
    n_tx: int
    n_rx: int
    corrections: np.ndarray
    reference_channel: int = 0
    reflector: dict[str, Any] = field(default_factory=dict)
    frames: list[int] = field(default_factory=list)
    residual_db: float | None = None

    @property
    def gain_db(self) -> np.ndarray:
        import numpy as np

        return 20 * np.log10(np.abs(self.corrections))

    @property
    def phase_deg(self) -> np.ndarray:
        import numpy as np

        return np.degrees(np.angle(self.corrections))

    def to_dict(self) -> dict[str, Any]:
        return {"format": ARRAY_CAL_FORMAT, "format_version": 1, "preset": self.preset, "n_tx": self.n_tx,
                "n_rx": self.n_rx, "reference_channel": self.reference_channel,
                "channel_order": "c = tx * n_rx + rx",
                "gain_db": [round(float(v), 6) for v in self.gain_db],
                "phase_deg": [round(float(v), 6) for v in self.phase_deg],
                "reflector": self.reflector, "frames": list(self.frames), "residual_db": self.residual_db,
                "applied_as": "channel c multiplied by 10^(gain_db/20) exp(j phase_deg) before beamforming"}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path


def load_array_cal(path: str | Path) -> ArrayCalibration:
    """Read a calibration file (JSON only); a damaged or foreign file is one :class:`MmempError`."""
    import numpy as np

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise MmempError(f"{path}: no such calibration file (make one with `mmemp calibrate-array`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MmempError(f"{path}: not a calibration file ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != ARRAY_CAL_FORMAT:
        raise MmempError(f"{path}: format: not an {ARRAY_CAL_FORMAT} file (make one with `mmemp calibrate-array`)")
    try:
        n_tx, n_rx, ref = int(doc["n_tx"]), int(doc["n_rx"]), int(doc["reference_channel"])
        gain = np.asarray(doc["gain_db"], dtype=np.float64)
        phase = np.asarray(doc["phase_deg"], dtype=np.float64)
        preset = str(doc["preset"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MmempError(f"{path}: {exc}: missing or malformed entry of a calibration file") from None
    if gain.shape != (n_tx * n_rx,) or phase.shape != gain.shape or not 0 <= ref < len(gain):
        raise MmempError(f"{path}: gain_db: needs n_tx * n_rx = {n_tx * n_rx} gains and phases, "
                         f"got {gain.shape[0] if gain.ndim == 1 else gain.shape} and {phase.shape}")
    if not (np.all(np.isfinite(gain)) and np.all(np.isfinite(phase))):
        raise MmempError(f"{path}: gain_db: every gain and phase must be a finite number")
    k = 10 ** (gain / 20) * np.exp(1j * np.radians(phase))
    return ArrayCalibration(preset=preset, n_tx=n_tx, n_rx=n_rx, corrections=k, reference_channel=ref,
                            reflector=dict(doc.get("reflector") or {}), frames=list(doc.get("frames") or []),
                            residual_db=doc.get("residual_db"))


def corrections_for(array_cal: ArrayCalibration | str | Path | np.ndarray, preset: RadarPreset) -> np.ndarray:
    """[C] complex64 corrections of ``array_cal`` (a calibration, its file, or a [C] vector) checked against
    ``preset``: a calibration of another preset or array is refused (:class:`MmempError`)."""
    import numpy as np

    if isinstance(array_cal, (str, Path)):
        array_cal = load_array_cal(array_cal)
    if isinstance(array_cal, ArrayCalibration):
        if array_cal.preset != preset.name:
            raise MmempError(f"array calibration: preset: made for {array_cal.preset!r}, the data is "
                             f"{preset.name!r}; calibrate this radar with `mmemp calibrate-array`")
        if (array_cal.n_tx, array_cal.n_rx) != (preset.n_tx, preset.n_rx):
            raise MmempError(f"array calibration: n_tx, n_rx: {array_cal.n_tx} x {array_cal.n_rx}, the preset "
                             f"has {preset.n_tx} x {preset.n_rx}")
        k = array_cal.corrections
    else:
        k = np.asarray(array_cal)
    k = np.asarray(k, dtype=np.complex128).reshape(-1)
    if k.shape != (preset.n_virtual,):
        raise MmempError(f"array calibration: needs {preset.n_virtual} channel corrections, got {k.shape[0]}")
    if not np.all(np.isfinite(k)) or np.any(k == 0):
        raise MmempError("array calibration: every correction must be finite and non-zero")
    return k.astype(np.complex64)


def steering_vector(preset: RadarPreset, azimuth_deg: float, elevation_deg: float = 0.0) -> np.ndarray:
    """[C] ideal channel vector ``exp(-j 2 pi u . p_c / lambda)`` of a target in direction (az, el)."""
    import numpy as np

    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    u = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return np.exp(-2j * np.pi * (preset.virtual_positions_m @ u) / preset.wavelength_m)


def _residual_db(k: np.ndarray, n_tx: int, n_rx: int) -> float | None:
    import numpy as np

    s = np.linalg.svd(k.reshape(n_tx, n_rx), compute_uv=False)
    rest = float(np.sum(s[1:] ** 2))
    return None if rest <= 0 else 10 * math.log10(rest / float(np.sum(s**2)))


def _reflector_cell(power: np.ndarray, preset: RadarPreset, range_m: float) -> tuple[int, int]:
    import numpy as np

    dr = preset.range_resolution_m
    lo = max(0, int(math.floor((range_m - SEARCH_M) / dr)))
    hi = min(power.shape[0], int(math.ceil((range_m + SEARCH_M) / dr)) + 1)
    if lo >= hi:
        raise MmempError(f"--reflector: {range_m:g} m lies outside the radar's range "
                         f"(0 .. {power.shape[0] * dr:.1f} m)")
    r, d = np.unravel_index(int(np.argmax(power[lo:hi])), power[lo:hi].shape)
    return int(r + lo), int(d)


def calibrate_cube(rd_cube: np.ndarray, preset: RadarPreset, range_m: float, azimuth_deg: float = 0.0,
                   reference_channel: int = 0) -> tuple[np.ndarray, dict[str, Any]]:
    """One frame's corrections [C] complex128 (normalised, ``k_ref = 1``) and the reflector's cell.

    ``rd_cube`` [C, R, D] (``docs/store.md``); the reflector's cell is the peak of the channel-summed power
    within :data:`SEARCH_M` of ``range_m``.
    """
    import numpy as np
    from scipy import stats

    from mmemp.baselines.dealias import tdm_compensation

    cube = np.asarray(rd_cube)
    power = (cube.real.astype(np.float64) ** 2 + cube.imag.astype(np.float64) ** 2).sum(axis=0)
    r, d = _reflector_cell(power, preset, range_m)
    v = (d - cube.shape[2] // 2) * preset.velocity_resolution_mps
    x = cube[:, r, d].astype(np.complex128)
    tx_index = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    x = x * tdm_compensation(np.array([v]), np.zeros(1, np.int64), tx_index, wavelength_m=preset.wavelength_m,
                             chirp_period_s=preset.chirp_period_s, n_tx=preset.n_tx)[0, 0]
    if np.any(x == 0):
        raise MmempError(f"--reflector: a channel reads exactly 0 at the reflector's cell ({r}, {d})")
    a = x / steering_vector(preset, azimuth_deg)
    # mean noise of a cell of the map from its median: a sum of C unit-mean exponentials is Gamma(C)
    noise = float(np.median(power)) / float(stats.gamma(preset.n_virtual).median()) * preset.n_virtual
    cell = {"range_m": r * preset.range_resolution_m, "azimuth_deg": float(azimuth_deg), "elevation_deg": 0.0,
            "range_bin": r, "doppler_bin": d, "radial_velocity_mps": float(v),
            "snr_db": float(10 * math.log10(max(power[r, d] / noise - 1.0, 1e-3)))}
    return a[reference_channel] / a, cell


def calibrate_store(data: str | Path, range_m: float, azimuth_deg: float = 0.0,
                    reference_channel: int = 0) -> ArrayCalibration:
    """Corrections from every complete radar frame of a store of a corner reflector (module doc)."""
    import numpy as np

    from simtest.store import open_sequence

    if not math.isfinite(range_m) or range_m <= 0:
        raise MmempError(f"--reflector: the range must be a positive number of metres, got {range_m:g}")
    if not math.isfinite(azimuth_deg) or abs(azimuth_deg) >= 90:
        raise MmempError(f"--reflector: the azimuth must lie within +-90 deg, got {azimuth_deg:g}")
    reader = open_sequence(data)
    preset = reader.preset
    frames = reader.complete_frames()
    if not frames:
        raise MmempError(f"{data}: the store has no complete radar frame")
    per_frame, cells = [], []
    for i in frames:
        k, cell = calibrate_cube(reader.rd_cube(i), preset, range_m, azimuth_deg, reference_channel)
        per_frame.append(k)
        cells.append(cell)
    k = np.mean(per_frame, axis=0)
    k /= k[reference_channel]
    first = dict(cells[0])
    first["snr_db"] = float(np.median([c["snr_db"] for c in cells]))
    moved = {(c["range_bin"], c["doppler_bin"]) for c in cells}
    if len(moved) > 1:
        first["cells"] = sorted(moved)
    return ArrayCalibration(preset=preset.name, n_tx=int(preset.n_tx), n_rx=int(preset.n_rx), corrections=k,
                            reference_channel=reference_channel, reflector=first, frames=[int(i) for i in frames],
                            residual_db=_residual_db(k, int(preset.n_tx), int(preset.n_rx)))


def row_sidelobe_db(v: np.ndarray, preset: RadarPreset, pad: int = 4096) -> float:
    """Peak side lobe [dB re the main lobe] of FFT beamforming (no taper) over the array's horizontal row.

    The row: the channels at elevation 0, one per distinct azimuth position on the lambda/2 grid (the first
    channel of each), zero-padded to ``pad`` points; the main lobe runs out to the first minimum each side.
    """
    import numpy as np

    pos = preset.virtual_positions_m / (preset.wavelength_m / 2)
    row = np.flatnonzero(np.abs(pos[:, 2]) < 1e-6)
    y = np.round(pos[row, 1]).astype(int)
    _, first = np.unique(y, return_index=True)
    x = np.zeros(y.max() - y.min() + 1, complex)
    x[y[first] - y.min()] = np.asarray(v)[row[first]]
    s = np.abs(np.fft.fft(x, pad)) ** 2
    k = int(np.argmax(s))
    lo = hi = k
    while s[(lo - 1) % pad] < s[lo % pad]:
        lo -= 1
    while s[(hi + 1) % pad] < s[hi % pad]:
        hi += 1
    side = np.delete(s, np.arange(lo, hi + 1) % pad)
    return float(10 * np.log10(side.max() / s[k]))


# -- command line -------------------------------------------------------------------------------------------


def _reflector(text: str) -> tuple[float, float]:
    import argparse

    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or len(parts) != len(values):
        raise argparse.ArgumentTypeError(f"expected RANGE_M[,AZ_DEG] (e.g. 5 or 5,10), got '{text}'")
    return values[0], values[1] if len(values) == 2 else 0.0


def _cmd_calibrate_array(args) -> int:
    from mmemp.command import refuse_existing

    out = Path(args.output)
    if out.is_dir():
        raise MmempError(f"-o {out}: is a directory; give the calibration file's name (e.g. board.json)")
    refuse_existing(out, args.force)
    range_m, az = args.reflector
    cal = calibrate_store(args.data, range_m, az)
    cal.save(out)
    r = cal.reflector
    res = "none" if cal.residual_db is None else f"{cal.residual_db:.1f} dB"
    print(f"wrote {out}: {cal.preset}, {len(cal.corrections)} channels from {len(cal.frames)} frames, reflector "
          f"at {r['range_m']:.2f} m, {r['azimuth_deg']:g} deg (SNR {r['snr_db']:.1f} dB), corrections "
          f"{cal.gain_db.min():+.2f} .. {cal.gain_db.max():+.2f} dB, residual {res}")
    return 0


def add_commands(subparsers) -> None:
    """Register ``calibrate-array`` on the ``mmemp`` sub-command parser."""
    from mmemp.command import add_force, add_quiet

    p = subparsers.add_parser(
        "calibrate-array", help="per-channel gain and phase corrections of the array from a corner reflector",
        description="Finds the corner reflector's cell near RANGE_M in every radar frame, divides its channel "
                    "vector by the ideal steering vector toward AZ_DEG (elevation 0), normalises to channel 0 "
                    "(TX 0, RX 0) and writes the corrections as JSON; `mmemp baseline --array-cal FILE` applies "
                    "them before beamforming.")
    p.add_argument("data", metavar="DATA", help="sequence store of the corner reflector")
    p.add_argument("--reflector", type=_reflector, required=True, metavar="RANGE_M[,AZ_DEG]",
                   help=f"the reflector's range [m] (its cell is searched within {SEARCH_M:g} m) and azimuth "
                        "[deg] (default 0, boresight)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output calibration file (JSON), required, no default")
    add_force(p, "calibration file")
    add_quiet(p)
    p.set_defaults(func=_cmd_calibrate_array)


if __name__ == "__main__":
    import sys

    from mmemp.command import command_line, run

    def _build():
        return command_line(add_commands)[0]

    sys.exit(run(_build))
