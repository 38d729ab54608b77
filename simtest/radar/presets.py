"""FMCW TDM-MIMO radar presets, loaded from TOML (``simtest/radar/presets/*.toml``).

Frames: the radar frame has x along boresight, y to the left, z up (right-handed).
Azimuth is measured from x towards y, elevation from the x-y plane towards z.
Antenna positions are stored in metres in the radar frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.constants import Boltzmann, speed_of_light

from simtest.config import Table, preset_names, preset_path, read_toml
from simtest.radar.hardware import (
    ADC,
    Antenna,
    Coupling,
    Hardware,
    IFFilter,
    Interference,
    IQImbalance,
    Mismatch,
    PhaseNoise,
    board_errors,
    hardware_from_dict,
)

PRESET_DIR = Path(__file__).with_name("presets")
MAX_ELEMENTS = 64             # TX or RX antennas of one preset
MAX_FRAME_SAMPLES = 1 << 26   # complex ADC samples of one frame (1 GiB as complex128)


@dataclass(frozen=True)
class RadarPreset:
    """An FMCW TDM-MIMO radar. All quantities SI; antenna positions [m], radar frame."""

    name: str
    description: str
    fc_hz: float
    slope_hz_per_s: float
    sample_rate_hz: float
    samples_per_chirp: int
    chirps_per_tx: int
    chirp_period_s: float
    tx_power_dbm: float
    tx_gain_dbi: float
    rx_gain_dbi: float
    beamwidth_deg: float
    noise_figure_db: float
    temperature_k: float
    tx_positions_m: np.ndarray  # [n_tx, 3]
    rx_positions_m: np.ndarray  # [n_rx, 3]
    hardware: Hardware | None = None  # receiver effects (simtest.radar.hardware); None = ideal

    def __post_init__(self):
        if isinstance(self.hardware, dict):   # read back from a store manifest
            object.__setattr__(self, "hardware", hardware_from_dict(self.hardware))

    # -- derived figures ---------------------------------------------------------
    @property
    def wavelength_m(self) -> float:
        return speed_of_light / self.fc_hz

    @property
    def n_tx(self) -> int:
        return len(self.tx_positions_m)

    @property
    def n_rx(self) -> int:
        return len(self.rx_positions_m)

    @property
    def n_virtual(self) -> int:
        return self.n_tx * self.n_rx

    @property
    def sampled_bandwidth_hz(self) -> float:
        return self.slope_hz_per_s * self.samples_per_chirp / self.sample_rate_hz

    @property
    def range_resolution_m(self) -> float:
        return speed_of_light / (2.0 * self.sampled_bandwidth_hz)

    @property
    def max_range_m(self) -> float:
        """Complex sampling: beat frequencies in [0, fs) map to ranges [0, R_max)."""
        return self.sample_rate_hz * speed_of_light / (2.0 * self.slope_hz_per_s)

    @property
    def chirp_repetition_s(self) -> float:
        """Time between two chirps of the same TX (TDM)."""
        return self.n_tx * self.chirp_period_s

    @property
    def max_velocity_mps(self) -> float:
        return self.wavelength_m / (4.0 * self.chirp_repetition_s)

    @property
    def velocity_resolution_mps(self) -> float:
        return self.wavelength_m / (2.0 * self.chirps_per_tx * self.chirp_repetition_s)

    @property
    def frame_duration_s(self) -> float:
        return self.chirps_per_tx * self.chirp_repetition_s

    @property
    def virtual_positions_m(self) -> np.ndarray:
        """[n_virtual, 3] positions tx + rx; channel c = tx_index * n_rx + rx_index."""
        return (self.tx_positions_m[:, None, :] + self.rx_positions_m[None, :, :]).reshape(-1, 3)

    def _resolution(self, axis: int) -> float:
        coords = np.unique(np.round(self.virtual_positions_m[:, axis] / (self.wavelength_m / 2)))
        if len(coords) < 2:
            return math.nan
        aperture = (coords.max() - coords.min() + 1) * self.wavelength_m / 2
        return self.wavelength_m / aperture

    @property
    def azimuth_resolution_rad(self) -> float:
        """Rayleigh resolution at boresight, lambda / aperture of the virtual array along y."""
        return self._resolution(1)

    @property
    def elevation_resolution_rad(self) -> float:
        """As azimuth, along z; NaN when the virtual array has a single row."""
        return self._resolution(2)

    @property
    def noise_power_w(self) -> float:
        """Thermal noise power per complex ADC sample, k T F fs [W]."""
        return Boltzmann * self.temperature_k * 10 ** (self.noise_figure_db / 10) * self.sample_rate_hz

    @property
    def tx_power_w(self) -> float:
        return 1e-3 * 10 ** (self.tx_power_dbm / 10)

    @property
    def pattern_exponent(self) -> float:
        """q in the power pattern G(psi) = G0 cos(psi)^q, from the 3 dB beamwidth."""
        half = math.radians(self.beamwidth_deg) / 2
        return math.log(0.5) / math.log(math.cos(half))

    def range_axis_m(self) -> np.ndarray:
        """[samples_per_chirp] range of each range bin [m]."""
        return np.arange(self.samples_per_chirp) * self.range_resolution_m

    def velocity_axis_mps(self) -> np.ndarray:
        """[chirps_per_tx] radial velocity of each Doppler bin [m/s], zero at the centre bin.

        Positive is approaching (positive Doppler), the convention of the simulator.
        """
        k = np.arange(self.chirps_per_tx) - self.chirps_per_tx // 2
        return k * self.velocity_resolution_mps

    def figures(self) -> dict[str, float]:
        """The derived figures, in display units, as printed by ``simtest radar-info``."""
        return {
            "carrier_ghz": self.fc_hz / 1e9,
            "wavelength_mm": self.wavelength_m * 1e3,
            "virtual_channels": self.n_virtual,
            "sampled_bandwidth_mhz": self.sampled_bandwidth_hz / 1e6,
            "range_resolution_m": self.range_resolution_m,
            "max_range_m": self.max_range_m,
            "velocity_resolution_mps": self.velocity_resolution_mps,
            "max_velocity_mps": self.max_velocity_mps,
            "azimuth_resolution_deg": math.degrees(self.azimuth_resolution_rad),
            "elevation_resolution_deg": math.degrees(self.elevation_resolution_rad),
            "frame_duration_ms": self.frame_duration_s * 1e3,
            "noise_power_dbm": 10 * math.log10(self.noise_power_w * 1e3),
        }


def hardware_lines(p: RadarPreset) -> list[str]:
    """What ``simtest radar-info`` prints of a preset's channel mismatch: the spreads and the board's draws."""
    m = p.hardware.mismatch if p.hardware is not None else None
    if m is None:
        return []
    e = board_errors(m, p.n_tx, p.n_rx)

    def rng(x, scale=1.0):
        return f"{np.min(x) * scale:+.1f} .. {np.max(x) * scale:+.1f}"

    out = [f"  mismatch (board_seed {m.board_seed}, {m.chips} chip{'s' if m.chips > 1 else ''}):",
           f"    tx gain   sd {m.tx_gain_db_sd:g} dB, drawn {rng(e.tx_gain_db)} dB; "
           f"phase sd {m.tx_phase_deg_sd:g} deg, drawn {rng(e.tx_phase_rad, 180 / math.pi)} deg",
           f"    rx gain   sd {m.rx_gain_db_sd:g} dB, drawn {rng(e.rx_gain_db)} dB; "
           f"phase sd {m.rx_phase_deg_sd:g} deg, drawn {rng(e.rx_phase_rad, 180 / math.pi)} deg",
           f"    chip LO   phase sd {m.chip_lo_phase_deg_sd:g} deg, drawn "
           + ", ".join(f"{math.degrees(x):+.1f}" for x in e.chip_lo_rad) + " deg"]
    if m.rx_coupling_db is not None:
        out.append(f"    rx coupling {m.rx_coupling_db:g} dB to each neighbour, phase "
                   f"{math.degrees(np.angle(e.rx_coupling)):+.1f} deg")
    return out


def available_presets() -> list[str]:
    return preset_names(PRESET_DIR)


def load_preset(name_or_path: str | Path) -> RadarPreset:
    """Load a preset by name (``default``, ``cascade``) or from a TOML file path."""
    path = preset_path(name_or_path, PRESET_DIR, "radar")
    top = Table(read_toml(path), path)
    rf = top.table("rf", required=True)
    pw = top.table("power", required=True)
    arr = top.table("array", required=True)

    def positions(key: str) -> np.ndarray:
        raw = arr.raw(key)
        if (not isinstance(raw, list) or not raw
                or any(not isinstance(p, list) or len(p) != 2 for p in raw)):
            arr.fail("must be a non-empty list of [y, z] pairs in half wavelengths", key)
        if len(raw) > MAX_ELEMENTS:
            arr.fail(f"has {len(raw)} elements, more than the limit of {MAX_ELEMENTS}", key)
        yz = np.asarray([[arr._number(v, f"{key}[{i}]", "a [y, z] pair of numbers") for v in p]
                         for i, p in enumerate(raw)], dtype=float)
        if np.any(np.abs(yz) > 1000):
            arr.fail("element positions must lie within +-1000 half wavelengths", key)
        return np.column_stack([np.zeros(len(yz)), yz * lam / 2])

    fc_hz = rf.float("fc_hz", min=1e9, max=300e9, unit="Hz")
    lam = speed_of_light / fc_hz
    preset = RadarPreset(
        name=top.name("name"), description=top.str("description", ""), fc_hz=fc_hz,
        slope_hz_per_s=rf.float("slope_hz_per_s", positive=True, max=1e16, unit="Hz/s"),
        sample_rate_hz=rf.float("sample_rate_hz", positive=True, max=1e10, unit="Hz"),
        samples_per_chirp=rf.int("samples_per_chirp", min=8, max=8192),
        chirps_per_tx=rf.int("chirps_per_tx", min=2, max=4096),
        chirp_period_s=rf.float("chirp_period_s", positive=True, max=0.01, unit="s"),
        tx_power_dbm=pw.float("tx_power_dbm", min=-50.0, max=50.0, unit="dBm"),
        tx_gain_dbi=pw.float("tx_gain_dbi", min=-30.0, max=50.0, unit="dBi"),
        rx_gain_dbi=pw.float("rx_gain_dbi", min=-30.0, max=50.0, unit="dBi"),
        beamwidth_deg=pw.float("beamwidth_deg", min=1.0, max=179.0, unit="deg"),
        noise_figure_db=pw.float("noise_figure_db", min=0.0, max=50.0, unit="dB"),
        temperature_k=pw.float("temperature_k", positive=True, max=1000.0, unit="K"),
        tx_positions_m=positions("tx"), rx_positions_m=positions("rx"),
        hardware=_hardware(top, rf),
    )
    for t in (top, rf, pw, arr):
        t.done()
    m = preset.hardware.mismatch if preset.hardware is not None else None
    if m is not None and (preset.n_tx % m.chips or preset.n_rx % m.chips):
        top.table("hardware").table("mismatch").fail(
            f"{m.chips} chips do not divide the array's {preset.n_tx} TX and {preset.n_rx} RX: give the number of "
            "chips of the cascade (its TX and RX lists in chip order)", "chips")
    ramp = preset.samples_per_chirp / preset.sample_rate_hz
    if ramp > preset.chirp_period_s:
        rf.fail(f"sampling takes {ramp * 1e6:.1f} us, longer than the chirp period "
                f"({preset.chirp_period_s * 1e6:.1f} us): raise chirp_period_s or sample_rate_hz",
                "chirp_period_s")
    n = preset.samples_per_chirp * preset.chirps_per_tx * preset.n_virtual
    if n > MAX_FRAME_SAMPLES:
        rf.fail(f"a frame of {preset.samples_per_chirp} samples x {preset.chirps_per_tx} chirps x "
                f"{preset.n_virtual} channels has {n} samples, above the limit of {MAX_FRAME_SAMPLES}; "
                "use fewer samples, chirps or antennas", "samples_per_chirp")
    return preset


def _hardware(top: Table, rf: Table) -> Hardware | None:
    """The optional ``[hardware]`` table: each sub-table present switches one effect on."""
    if not top.has("hardware"):
        return None
    hw = top.table("hardware")
    fs = rf.float("sample_rate_hz", positive=True, max=1e10, unit="Hz")
    parts = {}
    if hw.has("coupling"):
        t = hw.table("coupling")
        delays, levels = t.raw("delays_s"), t.raw("levels_dbm")
        for key, v in (("delays_s", delays), ("levels_dbm", levels)):
            if not isinstance(v, list) or not 1 <= len(v) <= 16:
                t.fail("must be a list of 1 to 16 numbers", key)
        if len(delays) != len(levels):
            t.fail(f"has {len(levels)} entries but delays_s has {len(delays)}: give one level per delay",
                   "levels_dbm")
        d = tuple(t._number(v, f"delays_s[{i}]") for i, v in enumerate(delays))
        lv = tuple(t._number(v, f"levels_dbm[{i}]") for i, v in enumerate(levels))
        for i, x in enumerate(d):
            t._bounds(x, f"delays_s[{i}]", 0.0, 1e-5, False, "s")
        for i, x in enumerate(lv):
            t._bounds(x, f"levels_dbm[{i}]", -200.0, 30.0, False, "dBm")
        parts["coupling"] = Coupling(
            delays_s=d, levels_dbm=lv,
            jitter_rad=t.float("jitter_rad", 0.0, min=0.0, max=math.pi, unit="rad"),
            jitter_hold_chirps=t.int("jitter_hold_chirps", 1, min=1, max=4096))
        t.done()
    if hw.has("interference"):
        t = hw.table("interference")
        parts["interference"] = Interference(t.float("level_db", min=-60.0, max=30.0, unit="dB"))
        t.done()
    if hw.has("phase_noise"):
        t = hw.table("phase_noise")
        parts["phase_noise"] = PhaseNoise(t.float("freq_jitter_hz", min=0.0, max=1e9, unit="Hz"))
        t.done()
    if hw.has("if_filter"):
        t = hw.table("if_filter")
        hp = t.float("highpass_hz", None, positive=True, max=fs, unit="Hz") if t.has("highpass_hz") else None
        lp = t.float("lowpass_hz", None, positive=True, max=10 * fs, unit="Hz") if t.has("lowpass_hz") else None
        ho = t.int("highpass_order", 1, min=1, max=12)
        lo = t.int("lowpass_order", 4, min=1, max=64)
        t.done()
        if hp is None and lp is None:
            t.fail("names neither highpass_hz nor lowpass_hz: give at least one corner or drop the table")
        if hp is not None and lp is not None and not hp < lp:
            t.fail(f"highpass_hz ({hp:g}) must lie below lowpass_hz ({lp:g})", "highpass_hz")
        parts["if_filter"] = IFFilter(highpass_hz=hp, highpass_order=ho, lowpass_hz=lp, lowpass_order=lo)
    if hw.has("iq"):
        t = hw.table("iq")
        parts["iq"] = IQImbalance(t.float("image_rejection_db", min=0.0, max=200.0, unit="dB"),
                                  mirror_hz=t.float("mirror_hz", 0.0, min=-fs / 2, max=fs / 2, unit="Hz"))
        t.done()
    if hw.has("antenna"):
        t = hw.table("antenna")
        parts["antenna"] = Antenna(t.float("pattern_floor_db", max=0.0, min=-100.0, unit="dB"))
        t.done()
    if hw.has("mismatch"):
        t = hw.table("mismatch")
        spread = {k: t.float(k, 0.0, min=0.0, max=mx, unit=u) for k, mx, u in (
            ("tx_gain_db_sd", 20.0, "dB"), ("tx_phase_deg_sd", 360.0, "deg"), ("rx_gain_db_sd", 20.0, "dB"),
            ("rx_phase_deg_sd", 360.0, "deg"), ("chip_lo_phase_deg_sd", 360.0, "deg"))}
        parts["mismatch"] = Mismatch(
            board_seed=t.int("board_seed", min=0, max=2**63 - 1), chips=t.int("chips", 1, min=1, max=MAX_ELEMENTS),
            rx_coupling_db=t.float("rx_coupling_db", None, min=-100.0, max=-3.0, unit="dB")
            if t.has("rx_coupling_db") else None, **spread)
        t.done()
    if hw.has("adc"):
        t = hw.table("adc")
        parts["adc"] = ADC(bits=t.int("bits", min=1, max=24),
                           full_scale_dbm=t.float("full_scale_dbm", min=-200.0, max=30.0, unit="dBm"))
        t.done()
    hw.done()
    return Hardware(**parts)
