"""Propagation paths as plain arrays, independent of the ray tracer that made them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.constants import speed_of_light


@dataclass(frozen=True)
class RadarPaths:
    """Monostatic paths radar -> scene -> radar for one frame, P paths, depth D.

    ``a`` is the complex channel coefficient between isotropic unit-gain antennas at the
    radar's phase centre (so |a|^2 is the power ratio received/transmitted, free-space
    loss, reflections and RCS included, antenna gains not). Directions are unit vectors in
    the radar frame pointing from the radar towards the first (``u_tx_radar``) and the
    last (``u_rx_radar``) interaction. Doppler is positive for a shrinking path.

    ``delay_rate`` is d tau / dt [s/s] of each path during the frame (``tau_s`` holds at the
    frame start, t = 0 of the slow time); None freezes every delay for the frame. With the
    Doppler from the same geometry it is -lambda f_D / c (:func:`vertex_path_rate`).
    """

    a: np.ndarray                 # [P] complex128
    tau_s: np.ndarray             # [P] two-way delay
    doppler_hz: np.ndarray        # [P]
    u_tx_radar: np.ndarray        # [P, 3]
    u_rx_radar: np.ndarray        # [P, 3]
    interaction_types: np.ndarray  # [P, D] uint8, sionna InteractionType bits, 0 = none
    objects: np.ndarray           # [P, D] int32 scene object ids, -1 = none
    vertices_world_m: np.ndarray  # [P, D, 3] interaction points
    carrier_phase_rad: np.ndarray | None = None  # [P] replaces 2 pi fc tau where finite
    delay_rate: np.ndarray | None = None         # [P] d tau / dt, None: delays frozen in the frame

    def __len__(self) -> int:
        return len(self.tau_s)

    @property
    def n_interactions(self) -> np.ndarray:
        """[P] number of interactions (1 = single bounce, a real return)."""
        return (self.interaction_types > 0).sum(axis=1)

    @property
    def is_multipath(self) -> np.ndarray:
        """[P] True for paths with two or more interactions."""
        return self.n_interactions >= 2

    @property
    def range_m(self) -> np.ndarray:
        """[P] apparent range c tau / 2."""
        return speed_of_light * self.tau_s / 2

    def radial_velocity(self, fc_hz: float) -> np.ndarray:
        """[P] apparent radial velocity [m/s], positive approaching."""
        return self.doppler_hz * speed_of_light / fc_hz / 2

    def apparent_direction_radar(self) -> np.ndarray:
        """[P, 3] direction a MIMO beamformer sees: the mean of departure and arrival."""
        u = self.u_tx_radar + self.u_rx_radar
        n = np.linalg.norm(u, axis=1, keepdims=True)
        return np.where(n > 1e-9, u / np.maximum(n, 1e-12), self.u_rx_radar)

    def carrier_phase(self, fc_hz: float) -> np.ndarray:
        """[P] carrier phase [rad]: 2 pi fc tau, or the scatterer phase where one is set."""
        geometric = 2 * np.pi * np.mod(fc_hz * self.tau_s, 1.0)  # mod in float64 before scaling
        if self.carrier_phase_rad is None:
            return geometric
        return np.where(np.isfinite(self.carrier_phase_rad), self.carrier_phase_rad, geometric)

    def select(self, mask: np.ndarray) -> RadarPaths:
        return RadarPaths(*(None if getattr(self, f) is None else getattr(self, f)[mask]
                            for f in self.__dataclass_fields__))

    @staticmethod
    def empty(depth: int = 1) -> RadarPaths:
        """No paths (a frame of noise only), with interaction arrays of depth ``depth``."""
        return RadarPaths(a=np.zeros(0, np.complex128), tau_s=np.zeros(0), doppler_hz=np.zeros(0),
                          u_tx_radar=np.zeros((0, 3)), u_rx_radar=np.zeros((0, 3)),
                          interaction_types=np.zeros((0, depth), np.uint8), objects=np.zeros((0, depth), np.int32),
                          vertices_world_m=np.zeros((0, depth, 3)))

    @staticmethod
    def concat(parts: list[RadarPaths]) -> RadarPaths:
        if not parts:
            return RadarPaths.empty()
        depth = max(p.interaction_types.shape[1] for p in parts)

        def pad(x: np.ndarray, fill) -> np.ndarray:
            if x.shape[1] == depth:
                return x
            widths = [(0, 0), (0, depth - x.shape[1])] + [(0, 0)] * (x.ndim - 2)
            return np.pad(x, widths, constant_values=fill)

        return RadarPaths(
            a=np.concatenate([p.a for p in parts]), tau_s=np.concatenate([p.tau_s for p in parts]),
            doppler_hz=np.concatenate([p.doppler_hz for p in parts]),
            u_tx_radar=np.concatenate([p.u_tx_radar for p in parts]),
            u_rx_radar=np.concatenate([p.u_rx_radar for p in parts]),
            interaction_types=np.concatenate([pad(p.interaction_types, 0) for p in parts]),
            objects=np.concatenate([pad(p.objects, -1) for p in parts]),
            vertices_world_m=np.concatenate([pad(p.vertices_world_m, 0.0) for p in parts]),
            carrier_phase_rad=np.concatenate([
                np.full(len(p), np.nan) if p.carrier_phase_rad is None else p.carrier_phase_rad for p in parts]),
            delay_rate=None if all(p.delay_rate is None for p in parts) else np.concatenate([
                np.zeros(len(p)) if p.delay_rate is None else p.delay_rate for p in parts]),
        )


def vertex_path_rate(vertices_world_m: np.ndarray, n_interactions: np.ndarray, radar_world_m: np.ndarray,
                     v_radar_world: np.ndarray, v_vertices_world: np.ndarray) -> np.ndarray:
    """[P] d(path length)/dt [m/s] of monostatic paths radar -> x_1 -> ... -> x_n -> radar.

    ``vertices_world_m`` and ``v_vertices_world`` [P, D, 3]: each interaction point and the
    velocity of the material point of its object there; ``n_interactions`` [P]; the radar at
    ``radar_world_m`` [3] moving at ``v_radar_world`` [3]. Each segment a -> b changes at
    u_ab . (v_b - v_a). A specular point slides on its surface as things move, but by Fermat's
    principle the length is stationary in that slide, so the material-point velocity is exact
    to first order. The Doppler is f_D = -(1/lambda) of this; d tau / dt = this / c.
    """
    x = np.asarray(vertices_world_m, dtype=np.float64)
    v = np.asarray(v_vertices_world, dtype=np.float64)
    P, D = x.shape[:2]
    n = np.asarray(n_interactions)
    r = np.broadcast_to(np.asarray(radar_world_m, dtype=np.float64), (P, 3))
    vr = np.broadcast_to(np.asarray(v_radar_world, dtype=np.float64), (P, 3))
    rate = np.zeros(P)
    prev_x, prev_v = r, vr
    for i in range(D + 1):
        live = n >= i + 1 if i < D else np.zeros(P, bool)
        end = n == i  # the path returns to the radar after i interactions
        nx = np.where(live[:, None], x[:, min(i, D - 1)], r)
        nv = np.where(live[:, None], v[:, min(i, D - 1)], vr)
        seg = nx - prev_x
        u = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
        step = np.sum(u * (nv - prev_v), axis=1)
        rate += np.where(live | end, step, 0.0) * (n >= 1)
        prev_x = np.where(live[:, None], nx, prev_x)
        prev_v = np.where(live[:, None], nv, prev_v)
        if i >= 1 and not (n >= i).any():
            break
    return rate
