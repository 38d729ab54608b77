"""Chirp configurations of TI mmWave radars, read from the files their tools write, and the preset they make.

A raw capture (:mod:`mmemp.datasets.ti_raw`) is only readable with the chirp configuration it was
recorded with. Sources, each read positionally as TI documents it (``docs/datasets.md`` cites the
documents and sections):

- an mmWave Studio Lua script (``*.lua``): its ``NAME = value`` constants and the calls
  ``ar1.ProfileConfig`` (18 arguments), ``ar1.ChirpConfig`` (10), ``ar1.FrameConfig`` (8),
  ``ar1.ChanNAdcConfig`` (10), ``ar1.LVDSLaneConfig`` and ``ar1.DownloadBSSFw`` (the chip family);
- an mmWave Studio JSON (``*.mmwave.json``): ``mmWaveDevices[d].rfConfig`` (``rlChanCfg_t``,
  ``rlAdcOutCfg_t``, ``rlProfiles``, ``rlChirps``, ``rlFrameCfg_t``), ``rawDataCaptureConfig``
  (``rlDevDataFmtCfg_t.iqSwapSel``, ``rlDevLaneEnable_t.laneEn``); four devices make the cascade;
- an mmWave SDK ``.cfg``: ``channelCfg``, ``adcCfg``, ``adcbufCfg``, ``profileCfg``, ``chirpCfg``,
  ``frameCfg`` lines;
- a testbed radar preset (TOML): the preset is the configuration (TX slots in preset order).

:class:`ChirpConfig` holds what the capture format and the preset need; :meth:`ChirpConfig.preset`
derives the testbed preset, with the antenna geometry of the board family (TI's EVM layouts, or the
template preset given). Every contradiction (sampling past the ramp's end, chirps longer than the
frame period, a chirp that fires no or several transmitters) is one :class:`DatasetError` line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mmemp.datasets.base import DatasetError

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset

__all__ = ["CASCADE_RX_ID", "ChirpConfig", "config_from_preset", "find_config", "read_cfg", "read_config",
           "read_lua", "read_mmwave_json", "write_mmwave_json"]

#: TI's 4-chip cascade RX order (``TI_Cascade_RX_ID`` of mmWave Studio's 4chip_cascade_MIMO_example, 0-based):
#: channel k of the ordered array is recorded channel CASCADE_RX_ID[k] (master RX0-3 = 0-3, slave1 = 4-7, ...)
CASCADE_RX_ID = (12, 13, 14, 15, 0, 1, 2, 3, 8, 9, 10, 11, 4, 5, 6, 7)
CASCADE_TX_PER_CHIP = 3

#: EVM antenna layouts in half wavelengths (y, z) by TX / RX index of the chip: xWR16xx BOOST (two TX two
#: wavelengths apart), and the 3-TX boards (xWR14xx / xWR18xx / AWR2243 BOOST, IWR6843: TX2 in the middle,
#: half a wavelength up)
BOARDS = {
    "xwr16": ([[0, 0], [4, 0]], [[0, 0], [1, 0], [2, 0], [3, 0]]),
    "xwr18": ([[0, 0], [2, 1], [4, 0]], [[0, 0], [1, 0], [2, 0], [3, 0]]),
}
#: the preset whose power figures and geometry (cascade) a derived preset takes, by board family
TEMPLATES = {"xwr16": "xwr1642_openradar", "xwr18": "default", "cascade": "awr2243_cascade"}
_FAMILY = {"16": "xwr16", "14": "xwr18", "12": "xwr18", "18": "xwr18", "22": "xwr18", "68": "xwr18", "64": "xwr18"}
MAX_CFG_BYTES = 1 << 20


@dataclass(frozen=True)
class ChirpConfig:
    """What a raw capture's reader and the derived preset need from a chirp configuration (SI units).

    Attributes:
        source: the file it was read from.
        tx_slots: the transmitter fired by each chirp of a loop, in firing order (global index: chip
            ``d``'s TX ``t`` is ``3 d + t`` on the cascade).
        rx: enabled receivers (recorded order), e.g. ``(0, 1, 2, 3)``.
        loops: chirp loops per frame (chirps per TX).
        n_frames: frames configured (None: continuous streaming, ``0`` in TI's tools).
        frame_period_s: frame periodicity (None where the source has none).
        adc_bits: 12, 14 or 16.
        iq_swap: Q before I in the stream (TI's ``IQSwap`` / ``iqSwapSel`` = 1).
        lanes: LVDS lanes (2: xWR16xx/18xx interleave, 4: xWR14xx / AWR2243 lane-per-RX).
        family: board family (``xwr16``, ``xwr18`` or ``cascade``): the antenna geometry.
    """

    source: str
    start_freq_hz: float
    idle_time_s: float
    adc_start_time_s: float
    ramp_end_time_s: float
    slope_hz_per_s: float
    samples: int
    sample_rate_hz: float
    tx_slots: tuple[int, ...]
    rx: tuple[int, ...]
    loops: int
    n_frames: int | None = None
    frame_period_s: float | None = None
    adc_bits: int = 16
    iq_swap: bool = False
    lanes: int = 2
    family: str = "xwr16"

    @property
    def n_tx(self) -> int:
        return len(self.tx_slots)

    @property
    def n_rx(self) -> int:
        return len(self.rx)

    @property
    def n_virtual(self) -> int:
        return self.n_tx * self.n_rx

    @property
    def chirp_period_s(self) -> float:
        return self.idle_time_s + self.ramp_end_time_s

    @property
    def carrier_hz(self) -> float:
        """Frequency at the middle of the sampled part of the sweep (the preset's ``fc_hz``)."""
        mid = self.adc_start_time_s + self.samples / self.sample_rate_hz / 2
        return self.start_freq_hz + self.slope_hz_per_s * mid

    @property
    def frame_codes(self) -> int:
        """int16 values of one frame (I and Q of every sample of every RX of every chirp)."""
        return 2 * self.samples * self.n_rx * self.n_tx * self.loops

    def check(self) -> ChirpConfig:
        """This configuration, or DatasetError naming the source and the contradiction."""
        where = self.source

        def fail(msg: str):
            raise DatasetError(f"{where}: {msg}")

        for name in ("start_freq_hz", "slope_hz_per_s", "sample_rate_hz", "ramp_end_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                fail(f"{name} is {v!r}, expected a positive number")
        for name in ("idle_time_s", "adc_start_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                fail(f"{name} is {v!r}, expected a number >= 0")
        if not 8 <= self.samples <= 8192:
            fail(f"{self.samples} ADC samples per chirp; expected 8 to 8192")
        if not 2 <= self.loops <= 4096:
            fail(f"{self.loops} chirp loops per frame; expected 2 to 4096")
        if not self.tx_slots:
            fail("no chirp in the frame fires a transmitter")
        if not self.rx:
            fail("no receiver enabled")
        if self.adc_bits not in (12, 14, 16):
            fail(f"ADC of {self.adc_bits} bits; TI's devices give 12, 14 or 16")
        if self.lanes not in (2, 4):
            fail(f"{self.lanes} LVDS lanes; the DCA1000 layouts read here have 2 (xWR16xx/18xx) or 4 "
                 "(xWR14xx, AWR2243)")
        end = self.adc_start_time_s + self.samples / self.sample_rate_hz
        if end > self.ramp_end_time_s * (1 + 1e-9):
            fail(f"sampling ends {end * 1e6:.3f} us into the chirp (ADC start {self.adc_start_time_s * 1e6:g} us + "
                 f"{self.samples} samples at {self.sample_rate_hz / 1e3:g} ksps), after the ramp's end at "
                 f"{self.ramp_end_time_s * 1e6:g} us: fewer samples, a higher rate or a longer ramp")
        busy = self.loops * self.n_tx * self.chirp_period_s
        if self.frame_period_s is not None and busy > self.frame_period_s * (1 + 1e-9):
            fail(f"{self.loops} loops x {self.n_tx} chirps x {self.chirp_period_s * 1e6:g} us = {busy * 1e3:.3f} ms "
                 f"of chirps, longer than the frame period of {self.frame_period_s * 1e3:g} ms")
        return self

    def preset(self, template: RadarPreset | None = None) -> RadarPreset:
        """The testbed preset of this configuration.

        The waveform comes from the configuration: ``fc_hz`` the middle of the sampled sweep, the
        chirp period idle + ramp end time, chirps per TX the loops. Antenna positions: the board
        family's (TI's EVM layout; on the cascade the template's ``awr2243_cascade`` array, RX in TI's
        order) for the TX of each slot and the enabled RX; power figures from the template (by family,
        :data:`TEMPLATES`). Named as the template when every figure equals it.
        """
        import numpy as np
        from scipy.constants import speed_of_light

        from simtest.radar.presets import MAX_FRAME_SAMPLES, load_preset

        self.check()
        base = template if template is not None else load_preset(TEMPLATES[self.family])
        lam = speed_of_light / self.carrier_hz
        if self.family == "cascade":
            half = speed_of_light / base.fc_hz / 2
            board_tx = np.round(base.tx_positions_m[:, 1:] / half, 6).tolist()
            board_rx = np.round(base.rx_positions_m[:, 1:] / half, 6).tolist()
        else:
            board_tx, board_rx = BOARDS[self.family]
        for t in self.tx_slots:
            if not 0 <= t < len(board_tx):
                raise DatasetError(f"{self.source}: TX {t} fired, the {self.family} board has {len(board_tx)} TX")
        for r in self.rx:
            if not 0 <= r < len(board_rx):
                raise DatasetError(f"{self.source}: RX {r} enabled, the {self.family} board has {len(board_rx)} RX")

        def metres(yz):
            a = np.asarray(yz, dtype=float).reshape(-1, 2)
            return np.column_stack([np.zeros(len(a)), a * lam / 2])

        rx = [board_rx[r] for r in self.rx]
        p = dataclasses.replace(
            base, fc_hz=self.carrier_hz, slope_hz_per_s=self.slope_hz_per_s, sample_rate_hz=self.sample_rate_hz,
            samples_per_chirp=self.samples, chirps_per_tx=self.loops, chirp_period_s=self.chirp_period_s,
            tx_positions_m=metres([board_tx[t] for t in self.tx_slots]), rx_positions_m=metres(rx),
            hardware=None if template is None else base.hardware)
        if p.samples_per_chirp * p.chirps_per_tx * p.n_virtual > MAX_FRAME_SAMPLES:
            raise DatasetError(f"{self.source}: a frame of {p.samples_per_chirp} x {p.chirps_per_tx} x {p.n_virtual} "
                               f"samples is above the testbed's limit of {MAX_FRAME_SAMPLES}")
        if not same_preset(p, base):
            p = dataclasses.replace(p, name=Path(self.source).name.split(".")[0] or "ti-capture",
                                    description=f"derived from the chirp configuration {Path(self.source).name}")
        return p


def same_preset(a: RadarPreset, b: RadarPreset, rel: float = 1e-9) -> bool:
    """Every waveform figure and antenna position of ``a`` equals ``b``'s (relative ``rel``)."""
    import numpy as np

    keys = ("fc_hz", "slope_hz_per_s", "sample_rate_hz", "chirp_period_s")
    if any(not math.isclose(getattr(a, k), getattr(b, k), rel_tol=rel) for k in keys):
        return False
    if (a.samples_per_chirp, a.chirps_per_tx) != (b.samples_per_chirp, b.chirps_per_tx):
        return False
    for k in ("tx_positions_m", "rx_positions_m"):
        x, y = getattr(a, k), getattr(b, k)
        if x.shape != y.shape or not np.allclose(x, y, rtol=0, atol=1e-9):
            return False
    return True


def config_from_preset(preset: RadarPreset, source: str = "", lanes: int = 2) -> ChirpConfig:
    """The configuration a testbed preset stands for: TX slots in preset order, all RX, sampling from t = 0."""
    ramp = preset.samples_per_chirp / preset.sample_rate_hz
    family = "cascade" if preset.n_tx * preset.n_rx == 192 and preset.n_rx == 16 else (
        "xwr16" if preset.n_tx <= 2 else "xwr18")
    return ChirpConfig(
        source=source or f"preset {preset.name}",
        start_freq_hz=preset.fc_hz - preset.slope_hz_per_s * ramp / 2, idle_time_s=preset.chirp_period_s - ramp,
        adc_start_time_s=0.0, ramp_end_time_s=ramp, slope_hz_per_s=preset.slope_hz_per_s,
        samples=preset.samples_per_chirp,
        sample_rate_hz=preset.sample_rate_hz, tx_slots=tuple(range(preset.n_tx)), rx=tuple(range(preset.n_rx)),
        loops=preset.chirps_per_tx, lanes=lanes, family=family)


# -- common helpers -------------------------------------------------------------------------------


def _read_text(path: Path) -> str:
    try:
        if path.stat().st_size > MAX_CFG_BYTES:
            raise DatasetError(f"{path}: {path.stat().st_size} bytes, above the 1 MiB limit of a configuration file")
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read it ({exc.strerror})") from None


def _bits(mask: int) -> tuple[int, ...]:
    return tuple(i for i in range(32) if mask >> i & 1)


def _int(v: Any, where: str) -> int:
    """An integer from a number or a ``0x..`` / decimal string."""
    try:
        if isinstance(v, bool):
            raise ValueError
        if isinstance(v, str):
            return int(v.strip(), 0)
        if isinstance(v, float) and v.is_integer():
            return int(v)
        if isinstance(v, int):
            return v
    except ValueError:
        pass
    raise DatasetError(f"{where} is {v!r}, expected an integer")


def _num(v: Any, where: str) -> float:
    try:
        if isinstance(v, bool):
            raise ValueError
        x = float(v)
    except (TypeError, ValueError):
        raise DatasetError(f"{where} is {v!r}, expected a number") from None
    if not math.isfinite(x):
        raise DatasetError(f"{where} is {v!r}, expected a finite number")
    return x


def _slots(chirp_tx: dict[int, int], start: int, end: int, where: str) -> tuple[int, ...]:
    """TX of each chirp start..end from {chirp index: TX enable mask}; exactly one TX per chirp (TDM)."""
    if end < start:
        raise DatasetError(f"{where}: frame chirps {start}..{end}: the end index is below the start")
    slots = []
    for k in range(start, end + 1):
        if k not in chirp_tx:
            raise DatasetError(f"{where}: the frame uses chirp {k}, which no chirp configuration defines")
        tx = _bits(chirp_tx[k])
        if len(tx) != 1:
            raise DatasetError(f"{where}: chirp {k} enables {len(tx) or 'no'} transmitters (mask {chirp_tx[k]:#x}); "
                               "this reader takes TDM captures, one TX per chirp")
        slots.append(tx[0])
    return tuple(slots)


def _family_of(text: str | None, tx: tuple[int, ...]) -> str:
    """Board family from a chip or firmware name (``xwr16xx_radarss.bin``, ``AR1642``), else from the TX used."""
    if text:
        m = re.search(r"(?:[xai]wr|ar)(\d\d)", text.lower())
        if m and m.group(1) in _FAMILY:
            return _FAMILY[m.group(1)]
    return "xwr16" if set(tx) <= {0, 1} else "xwr18"


# -- mmWave Studio Lua ----------------------------------------------------------------------------

_CONST = re.compile(r"^\s*([A-Za-z_]\w*)\s*=\s*(.+?)\s*;?\s*$")
_CALL = re.compile(r"\bar1\.(\w+)\s*\((.*)\)")
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^0[xX][0-9a-fA-F]+$")


def _strip_lua_comment(line: str) -> str:
    out, quote = [], None
    i = 0
    while i < len(line):
        c = line[i]
        if quote:
            out.append(c)
            if c == "\\" and i + 1 < len(line):
                out.append(line[i + 1])
                i += 1
            elif c == quote:
                quote = None
        elif c in "\"'":
            quote = c
            out.append(c)
        elif line.startswith("--", i):
            break
        else:
            out.append(c)
        i += 1
    return "".join(out)


def _split_args(text: str) -> list[str]:
    args, cur, quote = [], [], None
    for c in text:
        if quote:
            cur.append(c)
            if c == quote:
                quote = None
        elif c in "\"'":
            quote = c
            cur.append(c)
        elif c == ",":
            args.append("".join(cur).strip())
            cur = []
        else:
            cur.append(c)
    if "".join(cur).strip() or args:
        args.append("".join(cur).strip())
    return args


def read_lua(path: str | Path) -> ChirpConfig:
    """The chirp configuration of an mmWave Studio Lua script (module notes; arguments as TI's API lists them).

    ``ar1.ProfileConfig(profileId, startFreq GHz, idleTime us, adcStartTime us, rampEndTime us, 3 x TX power
    backoff, 3 x TX phase shifter, freqSlope MHz/us, txStartTime us, numAdcSamples, digOutSampleRate ksps,
    hpfCorner1, hpfCorner2, rxGain dB)``; ``ar1.ChirpConfig(startIdx, endIdx, profileId, startFreqVar,
    freqSlopeVar, idleTimeVar, adcStartTimeVar, tx0En, tx1En, tx2En)``; ``ar1.FrameConfig(chirpStartIdx,
    chirpEndIdx, frameCount, loopCount, periodicity ms, triggerDelay us, 0, triggerSelect)``;
    ``ar1.ChanNAdcConfig(tx0En, tx1En, tx2En, rx0En .. rx3En, bits (0: 12, 1: 14, 2: 16), format (0: real,
    1: complex 1x, 2: complex 2x), IQSwap)``; ``ar1.LVDSLaneConfig(laneFormat, lane1En .. lane4En, ...)``.
    Arguments may name the script's ``NAME = number`` constants.
    """
    path = Path(path)
    consts: dict[str, Any] = {}
    calls: list[tuple[int, str, list[str]]] = []
    text = re.sub(r"--\[\[.*?\]\]", "", _read_text(path), flags=re.S)
    for n, raw in enumerate(text.splitlines(), 1):
        line = _strip_lua_comment(raw).strip()
        if not line:
            continue
        if m := _CALL.search(line):
            calls.append((n, m.group(1), _split_args(m.group(2))))
        elif m := _CONST.match(line):
            v = m.group(2)
            if _NUMBER.match(v):
                consts[m.group(1)] = float(int(v, 16)) if v.lower().startswith("0x") else float(v)
            elif len(v) >= 2 and v[0] == v[-1] and v[0] in "\"'":
                consts[m.group(1)] = v[1:-1]

    def value(arg: str, where: str) -> Any:
        if _NUMBER.match(arg):
            return float(int(arg, 16)) if arg.lower().startswith("0x") else float(arg)
        if len(arg) >= 2 and arg[0] == arg[-1] and arg[0] in "\"'":
            return arg[1:-1]
        if arg in consts:
            return consts[arg]
        raise DatasetError(f"{where}: argument {arg!r} is neither a number nor a NAME = number constant of the script")

    def last(name: str, n_args: int, required: bool = True):
        found = [(n, a) for n, c, a in calls if c == name]
        if not found:
            if required:
                raise DatasetError(f"{path}: no ar1.{name}(...) call; the script must configure the chirps")
            return None
        n, args = found[-1]
        where = f"{path}:{n}: ar1.{name}"
        if len(args) < n_args:
            raise DatasetError(f"{where} has {len(args)} arguments, TI's API takes {n_args}")
        return [value(a, where) for a in args], where

    prof, pw = last("ProfileConfig", 18)
    frame, fw = last("FrameConfig", 5)
    chirp_tx = {}
    for n, c, args in calls:
        if c != "ChirpConfig":
            continue
        where = f"{path}:{n}: ar1.ChirpConfig"
        if len(args) < 10:
            raise DatasetError(f"{where} has {len(args)} arguments, TI's API takes 10")
        v = [value(a, where) for a in args]
        if _int(v[2], f"{where} profileId") != _int(prof[0], f"{pw} profileId"):
            raise DatasetError(f"{where}: uses profile {v[2]:g}, the script's ProfileConfig sets profile {prof[0]:g}")
        mask = sum(_int(v[7 + t], f"{where} tx{t}Enable") << t for t in range(3))
        for k in range(_int(v[0], f"{where} chirpStartIdx"), _int(v[1], f"{where} chirpEndIdx") + 1):
            chirp_tx[k] = mask
    slots = _slots(chirp_tx, _int(frame[0], f"{fw} chirpStartIdx"), _int(frame[1], f"{fw} chirpEndIdx"), str(path))
    rx, bits, iq_swap = (0, 1, 2, 3), 16, False
    if ch := last("ChanNAdcConfig", 10, required=False):
        v, where = ch
        rx = tuple(r for r in range(4) if _int(v[3 + r], f"{where} rx{r}En"))
        bits = {0: 12, 1: 14, 2: 16}.get(_int(v[7], f"{where} bits"), -1)
        fmt = _int(v[8], f"{where} format")
        if fmt == 0:
            raise DatasetError(f"{where}: real-only ADC output (format 0); this reader takes complex (1x or 2x) "
                               "captures")
        iq_swap = bool(_int(v[9], f"{where} IQSwap"))
        enabled = {t for t in range(3) if _int(v[t], f"{where} tx{t}En")}
        if not set(slots) <= enabled:
            raise DatasetError(f"{where}: enables TX {sorted(enabled)}, but the chirps fire TX {sorted(set(slots))}")
    lanes = 2
    if ln := last("LVDSLaneConfig", 5, required=False):
        v, where = ln
        lanes = sum(bool(_int(x, f"{where} laneEn")) for x in v[1:5])
    fw_name = next((a for n, c, a in calls if c == "DownloadBSSFw"), None)
    chip = None
    if fw_name:
        chip = str(value(fw_name[0], f"{path}: ar1.DownloadBSSFw")) if fw_name else None
    if chip is None:
        chip = next((a[0] for n, c, a in reversed(calls) if c == "SelectChipVersion" and a), None)
    n_frames = _int(frame[2], f"{fw} frameCount")
    return ChirpConfig(
        source=str(path), start_freq_hz=_num(prof[1], pw) * 1e9, idle_time_s=_num(prof[2], pw) * 1e-6,
        adc_start_time_s=_num(prof[3], pw) * 1e-6, ramp_end_time_s=_num(prof[4], pw) * 1e-6,
        slope_hz_per_s=_num(prof[11], pw) * 1e12, samples=_int(prof[13], f"{pw} numAdcSamples"),
        sample_rate_hz=_num(prof[14], pw) * 1e3, tx_slots=slots, rx=rx, loops=_int(frame[3], f"{fw} loopCount"),
        n_frames=n_frames or None, frame_period_s=_num(frame[4], fw) * 1e-3, adc_bits=bits, iq_swap=iq_swap,
        lanes=lanes, family=_family_of(chip, slots)).check()


# -- mmWave SDK .cfg ------------------------------------------------------------------------------


def read_cfg(path: str | Path) -> ChirpConfig:
    """The chirp configuration of an mmWave SDK ``.cfg`` (CLI commands as the SDK user guide lists them).

    ``channelCfg rxMask txMask cascading``; ``adcCfg bits (0: 12, 1: 14, 2: 16) format (0: real, 1: complex
    1x, 2: complex 2x)``; ``adcbufCfg [subFrameIdx] outputFmt (0: complex, 1: real) sampleSwap (0: I in
    LSB, Q in MSB; 1: Q in LSB, I in MSB) chanInterleave chirpThreshold``; ``profileCfg profileId
    startFreq GHz idleTime us adcStartTime us rampEndTime us txOutPower txPhaseShifter freqSlope MHz/us
    txStartTime us numAdcSamples digOutSampleRate ksps hpfCorner1 hpfCorner2 rxGain``; ``chirpCfg
    startIdx endIdx profileId startFreqVar freqSlopeVar idleTimeVar adcStartTimeVar txMask``; ``frameCfg
    chirpStartIdx chirpEndIdx numLoops numFrames framePeriodicity ms triggerSelect triggerDelay``
    (loops before frames, unlike Studio's FrameConfig). ``adcbufCfg``'s sampleSwap orders I and Q in the
    device's ADC buffer, not in the LVDS stream the DCA1000 records, so it is not taken as an IQ swap.
    """
    path = Path(path)
    cmds: dict[str, list[tuple[int, list[str]]]] = {}
    for n, raw in enumerate(_read_text(path).splitlines(), 1):
        line = raw.split("%", 1)[0].strip()
        if line:
            word, *args = line.split()
            cmds.setdefault(word, []).append((n, args))

    def one(name: str, n_args: int, required: bool = True):
        if name not in cmds:
            if required:
                raise DatasetError(f"{path}: no {name} line; an SDK .cfg of a capture has one")
            return None
        n, args = cmds[name][-1]
        if len(args) < n_args:
            raise DatasetError(f"{path}:{n}: {name} has {len(args)} values, the SDK takes {n_args}")
        return args, f"{path}:{n}: {name}"

    prof, pw = one("profileCfg", 11)
    frame, fw = one("frameCfg", 5)
    chirp_tx = {}
    for n, args in cmds.get("chirpCfg", []):
        where = f"{path}:{n}: chirpCfg"
        if len(args) < 8:
            raise DatasetError(f"{where} has {len(args)} values, the SDK takes 8")
        if _int(args[2], where) != _int(prof[0], pw):
            raise DatasetError(f"{where}: uses profile {args[2]}, profileCfg sets profile {prof[0]}")
        for k in range(_int(args[0], where), _int(args[1], where) + 1):
            chirp_tx[k] = _int(args[7], f"{where} txMask")
    slots = _slots(chirp_tx, _int(frame[0], fw), _int(frame[1], fw), str(path))
    rx, bits, iq_swap = (0, 1, 2, 3), 16, False
    if ch := one("channelCfg", 2, required=False):
        args, where = ch
        rx = _bits(_int(args[0], f"{where} rxMask"))
        enabled = set(_bits(_int(args[1], f"{where} txMask")))
        if not set(slots) <= enabled:
            raise DatasetError(f"{where}: enables TX {sorted(enabled)}, but the chirps fire TX {sorted(set(slots))}")
    if ad := one("adcCfg", 2, required=False):
        args, where = ad
        bits = {0: 12, 1: 14, 2: 16}.get(_int(args[0], where), -1)
        if _int(args[1], where) == 0:
            raise DatasetError(f"{where}: real-only ADC output; this reader takes complex (1x or 2x) captures")
    if ab := one("adcbufCfg", 4, required=False):
        args, where = ab
        args = args[1:] if len(args) >= 5 else args
        if _int(args[0], where) == 1:
            raise DatasetError(f"{where}: real ADC buffer format; this reader takes complex captures")
    return ChirpConfig(
        source=str(path), start_freq_hz=_num(prof[1], pw) * 1e9, idle_time_s=_num(prof[2], pw) * 1e-6,
        adc_start_time_s=_num(prof[3], pw) * 1e-6, ramp_end_time_s=_num(prof[4], pw) * 1e-6,
        slope_hz_per_s=_num(prof[7], pw) * 1e12, samples=_int(prof[9], f"{pw} numAdcSamples"),
        sample_rate_hz=_num(prof[10], pw) * 1e3, tx_slots=slots, rx=rx, loops=_int(frame[2], f"{fw} numLoops"),
        n_frames=_int(frame[3], f"{fw} numFrames") or None, frame_period_s=_num(frame[4], fw) * 1e-3,
        adc_bits=bits, iq_swap=iq_swap, lanes=2, family=_family_of(None, slots)).check()


# -- mmWave Studio JSON ---------------------------------------------------------------------------


def _get(d: Any, keys: str, where: str, default: Any = dataclasses.MISSING) -> Any:
    cur = d
    for k in keys.split("."):
        if isinstance(cur, list) and len(cur) == 1:
            cur = cur[0]
        if not isinstance(cur, dict) or k not in cur:
            if default is not dataclasses.MISSING:
                return default
            raise DatasetError(f"{where}: [{keys}] missing; an mmWave Studio JSON has it")
        cur = cur[k]
    return cur


def _listed(v: Any) -> list:
    return v if isinstance(v, list) else [v]


def read_mmwave_json(path: str | Path) -> ChirpConfig:
    """The chirp configuration of an mmWave Studio JSON (``*.mmwave.json``; one device, or four for the cascade).

    Per device ``rfConfig``: ``rlChanCfg_t.rxChannelEn`` (mask), ``rlAdcOutCfg_t.fmt.b2AdcBits`` (2: 16 bit)
    and ``b2AdcOutFmt`` (0: real), ``rlProfiles[].rlProfileCfg_t`` (``startFreqConst_GHz``,
    ``idleTimeConst_usec``, ``adcStartTimeConst_usec``, ``rampEndTime_usec``, ``freqSlopeConst_MHz_usec``,
    ``numAdcSamples``, ``digOutSampleRate`` ksps), ``rlChirps[].rlChirpCfg_t`` (``chirpStartIdx``,
    ``chirpEndIdx``, ``profileId``, ``txEnable`` mask), ``rlFrameCfg_t`` (``chirpStartIdx``, ``chirpEndIdx``,
    ``numLoops``, ``numFrames``, ``framePeriodicity_msec``); ``rawDataCaptureConfig.rlDevDataFmtCfg_t.iqSwapSel``
    and ``rlDevLaneEnable_t.laneEn``. On four devices a chirp's TX is chip ``d``'s TX ``t`` = ``3 d + t``;
    the chips must agree on profile and frame.
    """
    path = Path(path)
    try:
        doc = json.loads(_read_text(path))
    except ValueError as exc:
        raise DatasetError(f"{path}: not JSON ({exc})") from None
    devices = _listed(_get(doc, "mmWaveDevices", str(path)))
    if len(devices) not in (1, 4):
        raise DatasetError(f"{path}: [mmWaveDevices] has {len(devices)} devices; one chip or the 4-chip cascade")
    prof0, frame0, rx_all, chirp_tx = None, None, [], {}
    bits, iq_swap, lanes = 16, False, 2
    for d, dev in enumerate(devices):
        w = f"{path}: [mmWaveDevices][{d}]"
        rf = _get(dev, "rfConfig", w)
        profs = _listed(_get(rf, "rlProfiles", w))
        prof = _get(profs[0], "rlProfileCfg_t", w)
        frame = _get(rf, "rlFrameCfg_t", w)
        if prof0 is None:
            prof0, frame0 = prof, frame
        elif any(prof.get(k) != prof0.get(k) for k in prof0) or any(
                frame.get(k) != frame0.get(k) for k in ("chirpStartIdx", "chirpEndIdx", "numLoops")):
            raise DatasetError(f"{w}: its profile or frame differs from device 0's; the cascade chips run one chirp")
        rx_all.append(_bits(_int(_get(rf, "rlChanCfg_t.rxChannelEn", w), f"{w} rxChannelEn")))
        if _int(_get(rf, "rlAdcOutCfg_t.fmt.b2AdcOutFmt", w, 1), f"{w} b2AdcOutFmt") == 0:
            raise DatasetError(f"{w}: real-only ADC output (b2AdcOutFmt 0); this reader takes complex captures")
        bits = {0: 12, 1: 14, 2: 16}.get(_int(_get(rf, "rlAdcOutCfg_t.fmt.b2AdcBits", w, 2), w), -1)
        cap = dev.get("rawDataCaptureConfig", {})
        iq_swap = bool(_int(_get(cap, "rlDevDataFmtCfg_t.iqSwapSel", w, 0), f"{w} iqSwapSel"))
        lanes = len(_bits(_int(_get(cap, "rlDevLaneEnable_t.laneEn", w, 3), f"{w} laneEn")))
        for c in _listed(_get(rf, "rlChirps", w)):
            cc = _get(c, "rlChirpCfg_t", w)
            mask = _int(cc.get("txEnable", 0), f"{w} txEnable")
            for k in range(_int(cc.get("chirpStartIdx"), f"{w} chirpStartIdx"),
                           _int(cc.get("chirpEndIdx"), f"{w} chirpEndIdx") + 1):
                chirp_tx[k] = chirp_tx.get(k, 0) | (mask << (CASCADE_TX_PER_CHIP * d))
    w = f"{path}: [rlFrameCfg_t]"
    slots = _slots(chirp_tx, _int(frame0.get("chirpStartIdx"), w), _int(frame0.get("chirpEndIdx"), w), str(path))
    if len(devices) == 4:
        if any(r != (0, 1, 2, 3) for r in rx_all):
            raise DatasetError(f"{path}: the cascade reader needs all 4 RX of every chip enabled (rxChannelEn 0xF)")
        rx, family = tuple(range(16)), "cascade"
    else:
        rx, family = rx_all[0], _family_of(str(_get(doc, "systemConfig.mmWaveDeviceVariant", str(path), "")), slots)
    period = _get(frame0, "framePeriodicity_msec", w, None)
    p = f"{path}: [rlProfileCfg_t]"
    return ChirpConfig(
        source=str(path), start_freq_hz=_num(prof0.get("startFreqConst_GHz"), p) * 1e9,
        idle_time_s=_num(prof0.get("idleTimeConst_usec"), p) * 1e-6,
        adc_start_time_s=_num(prof0.get("adcStartTimeConst_usec"), p) * 1e-6,
        ramp_end_time_s=_num(prof0.get("rampEndTime_usec"), p) * 1e-6,
        slope_hz_per_s=_num(prof0.get("freqSlopeConst_MHz_usec"), p) * 1e12,
        samples=_int(prof0.get("numAdcSamples"), f"{p} numAdcSamples"),
        sample_rate_hz=_num(prof0.get("digOutSampleRate"), p) * 1e3, tx_slots=slots, rx=rx,
        loops=_int(frame0.get("numLoops"), f"{w} numLoops"), n_frames=_int(frame0.get("numFrames", 0), w) or None,
        frame_period_s=None if period is None else _num(period, w) * 1e-3, adc_bits=bits, iq_swap=iq_swap,
        lanes=lanes, family=family).check()


def write_mmwave_json(path: str | Path, cfg: ChirpConfig) -> Path:
    """Write ``cfg`` as an mmWave Studio JSON with the keys :func:`read_mmwave_json` reads (4 devices: cascade)."""
    path = Path(path)
    n_dev = 4 if cfg.family == "cascade" else 1
    devices = []
    for d in range(n_dev):
        chirps = []
        for k, t in enumerate(cfg.tx_slots):
            dev, bit = (t // CASCADE_TX_PER_CHIP, t % CASCADE_TX_PER_CHIP) if n_dev == 4 else (0, t)
            chirps.append({"rlChirpCfg_t": {"chirpStartIdx": k, "chirpEndIdx": k, "profileId": 0,
                                            "txEnable": hex(1 << bit if dev == d else 0)}})
        rx_mask = 0xF if n_dev == 4 else sum(1 << r for r in cfg.rx)
        devices.append({
            "mmWaveDeviceId": d,
            "rfConfig": {
                "rlChanCfg_t": {"rxChannelEn": hex(rx_mask)},
                "rlAdcOutCfg_t": {"fmt": {"b2AdcBits": {12: 0, 14: 1, 16: 2}[cfg.adc_bits], "b2AdcOutFmt": 1}},
                "rlProfiles": [{"rlProfileCfg_t": {
                    "profileId": 0, "startFreqConst_GHz": cfg.start_freq_hz / 1e9,
                    "idleTimeConst_usec": cfg.idle_time_s * 1e6, "adcStartTimeConst_usec": cfg.adc_start_time_s * 1e6,
                    "rampEndTime_usec": cfg.ramp_end_time_s * 1e6, "freqSlopeConst_MHz_usec": cfg.slope_hz_per_s / 1e12,
                    "numAdcSamples": cfg.samples, "digOutSampleRate": cfg.sample_rate_hz / 1e3}}],
                "rlChirps": chirps,
                "rlFrameCfg_t": {"chirpStartIdx": 0, "chirpEndIdx": cfg.n_tx - 1, "numLoops": cfg.loops,
                                 "numFrames": cfg.n_frames or 0,
                                 "framePeriodicity_msec": None if cfg.frame_period_s is None
                                 else cfg.frame_period_s * 1e3}},
            "rawDataCaptureConfig": {"rlDevDataFmtCfg_t": {"iqSwapSel": int(cfg.iq_swap)},
                                     "rlDevLaneEnable_t": {"laneEn": hex((1 << cfg.lanes) - 1)}}})
    doc = {"mmWaveDevices": devices}
    if n_dev == 1:
        doc["systemConfig"] = {"mmWaveDeviceVariant": {"xwr16": "xWR1642", "xwr18": "xWR1843"}[cfg.family]}
    path.write_text(json.dumps(doc, indent=1))
    return path


# -- finding and reading a folder's configuration -------------------------------------------------


def _is_lua(p: Path) -> bool:
    return p.suffix == ".lua" and "ar1.ProfileConfig" in _read_text(p)


def _is_cfg(p: Path) -> bool:
    return p.suffix == ".cfg" and re.search(r"^\s*profileCfg\b", _read_text(p), re.M) is not None


def _is_toml_preset(p: Path) -> bool:
    return p.suffix == ".toml" and re.search(r"^\s*\[rf\]", _read_text(p), re.M) is not None


def find_config(folder: str | Path) -> Path | None:
    """The one configuration file of a capture folder (``*.mmwave.json``, ``*.cfg``, ``*.lua``, preset ``*.toml``).

    Raises:
        DatasetError: several of them (which one holds is not guessed).
    """
    folder = Path(folder)
    found = []
    for p in sorted(folder.iterdir()):
        if not p.is_file():
            continue
        if p.name.endswith(".mmwave.json") or _is_lua(p) or _is_cfg(p) or _is_toml_preset(p):
            found.append(p)
    if len(found) > 1:
        raise DatasetError(f"{folder}: several chirp configurations ({', '.join(p.name for p in found)}); "
                           "keep one beside the frames, or name the preset with --preset")
    return found[0] if found else None


def read_config(path: str | Path) -> tuple[ChirpConfig, RadarPreset]:
    """(configuration, derived preset) of one configuration file of any supported kind."""
    from simtest.errors import SimtestError
    from simtest.radar.presets import load_preset

    path = Path(path)
    if path.name.endswith(".mmwave.json"):
        cfg = read_mmwave_json(path)
    elif path.suffix == ".lua":
        cfg = read_lua(path)
    elif path.suffix == ".cfg":
        cfg = read_cfg(path)
    elif path.suffix == ".toml":
        try:
            preset = load_preset(path)
        except SimtestError as exc:
            raise DatasetError(" ".join(str(exc).split())) from None
        return config_from_preset(preset, str(path)), preset
    else:
        raise DatasetError(f"{path}: not a chirp configuration (.mmwave.json, .cfg, .lua or a preset .toml)")
    return cfg, cfg.preset()
