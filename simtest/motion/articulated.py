"""A walking person as rigid segments whose scatterers move on their own (micro-Doppler).

Model (in the spirit of Boulic, Magnenat-Thalmann and Thalmann 1990, "A global human walking
model with real-time kinematic personification", as V. C. Chen uses it for micro-Doppler):

* the gait cycle follows Boulic's normalisation: with the relative speed RV = v / H_t
  (H_t the leg length, hip height at rest), the cycle length is 1.346 sqrt(RV) H_t, so the
  cycle lasts T_c = 1.346 / sqrt(RV) s (1.08 s at 1.4 m/s for a 1.75 m person);
* segment lengths are Winter's anthropometric fractions of the height H (thigh 0.245 H,
  shank 0.246 H, ankle height 0.039 H, upper arm 0.186 H, forearm and hand 0.254 H, hip
  width 0.191 H, shoulder height 0.818 H, shoulder width 0.259 H);
* each foot is planted for the stance share ``duty`` (0.6) of its cycle, so it does not
  slide: relative to the body it moves back at -v; in the swing it covers one stride in the
  world with the velocity profile q(u) = (1 - (2u - 1)^4) / 0.8 (u the swing's fraction; zero
  at lift-off and touch-down, peak 1.25 x the swing's mean speed v / (1 - duty)), so the foot's
  peak ground speed is 1.25 v / (1 - duty) = 3.1 v; the two legs are half a cycle apart;
* the knee follows from the hip and ankle by two-link inverse kinematics (knee forward);
  the pelvis bobs twice per cycle (Boulic: amplitude 0.015 RV H_t) below the height that
  keeps the leg straight at the stride's ends;
* arms swing opposite to the legs of their side, shoulder amplitude 0.25 rad x min(1, v /
  1.4 m/s), elbow flexed 0.3 rad plus 0.3 rad in phase with the forward swing.

Joint curves are these kinematic rules, not Boulic's tabulated angle curves. Twelve segments
(head, torso, upper arms, forearms, thighs, shanks, feet) each carry one scatterer at their
centre with a fixed share of the person's RCS (:data:`RCS_SHARE`, torso largest). Standing
(v < 0.05 m/s) is the rest pose with no limb motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SEGMENTS = ("head", "torso", "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r",
            "thigh_l", "thigh_r", "shank_l", "shank_r", "foot_l", "foot_r")
RCS_SHARE = np.array([0.08, 0.40, 0.05, 0.05, 0.04, 0.04, 0.08, 0.08, 0.06, 0.06, 0.03, 0.03])
MIN_SPEED_MPS = 0.05


@dataclass(frozen=True)
class WalkingModel:
    """Kinematics of a person of ``height_m`` walking along body x (body frame: x forward, y left, z up)."""

    height_m: float = 1.75
    duty: float = 0.6

    @property
    def leg_m(self) -> float:
        return (0.245 + 0.246 + 0.039) * self.height_m

    def cycle_s(self, speed_mps: float) -> float:
        """Gait cycle duration T_c = 1.346 / sqrt(v / H_t) [s] (Boulic)."""
        return 1.346 / np.sqrt(max(speed_mps, MIN_SPEED_MPS) / self.leg_m)

    def stride_m(self, speed_mps: float) -> float:
        """Distance per cycle, v T_c [m]."""
        return max(speed_mps, MIN_SPEED_MPS) * self.cycle_s(speed_mps)

    def _foot(self, phi: np.ndarray, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Ankle x and z relative to the body origin at leg phase ``phi`` (0 = heel strike)."""
        H, d = self.height_m, self.duty
        L = self.stride_m(speed)
        phi = np.mod(phi, 1.0)
        stance = phi < d
        u = np.clip((phi - d) / (1 - d), 0.0, 1.0)
        w = 2 * u - 1
        swing_world = L * ((w - w**5 / 5) + 0.8) / 1.6            # world distance covered in the swing
        x = np.where(stance, d * L * (0.5 - phi / d),
                     -d * L / 2 + swing_world - speed * (phi - d) * self.cycle_s(speed))
        z = 0.039 * H + np.where(stance, 0.0, 0.06 * H * np.sin(np.pi * u) ** 2)
        return x, z

    def points(self, phase: float, speed_mps: float) -> np.ndarray:
        """[12, 3] body-frame scatterer positions (segment centres, order :data:`SEGMENTS`) at gait ``phase``."""
        H = self.height_m
        walking = speed_mps >= MIN_SPEED_MPS
        v = speed_mps if walking else 0.0
        L1, L2 = 0.245 * H, 0.246 * H
        stride = self.stride_m(speed_mps) if walking else 0.0
        reach = 0.995 * (L1 + L2)
        hip_z0 = np.sqrt(max(reach**2 - (self.duty * stride / 2) ** 2, (0.5 * reach) ** 2)) + 0.039 * H
        rv = v / self.leg_m
        bob = 0.015 * rv * self.leg_m
        hip_z = hip_z0 - bob * (1 + np.cos(4 * np.pi * phase)) / 2 if walking else hip_z0
        pts = {}
        for side, sy, off in (("l", 1.0, 0.0), ("r", -1.0, 0.5)):
            y = sy * 0.0955 * H
            if walking:
                ax, az = self._foot(np.asarray(phase + off), v)
                ax, az = float(ax), float(az)
            else:
                ax, az = 0.0, 0.039 * H
            hip = np.array([0.0, y, hip_z])
            ankle = np.array([ax, y, az])
            dv = ankle - hip
            dist = min(np.linalg.norm(dv), L1 + L2 - 1e-6)
            along = (L1**2 - L2**2 + dist**2) / (2 * dist)
            h = np.sqrt(max(L1**2 - along**2, 0.0))
            e = dv / np.linalg.norm(dv)
            perp = np.array([-e[2], 0.0, e[0]])  # in the sagittal plane, rotated towards +x (knee forward)
            if perp[0] < 0:
                perp = -perp
            knee = hip + along * e + h * perp
            ankle = hip + dist * e
            pts[f"thigh_{side}"] = (hip + knee) / 2
            pts[f"shank_{side}"] = (knee + ankle) / 2
            pts[f"foot_{side}"] = ankle + np.array([0.05 * H, 0.0, -0.02 * H])
            # the arm of this side swings with the other leg: forward when that leg is forward
            amp = 0.25 * min(1.0, v / 1.4)
            swing = -amp * np.cos(2 * np.pi * (phase + off)) if walking else 0.0
            shoulder = np.array([0.0, sy * 0.1295 * H, 0.818 * H + (hip_z - hip_z0)])
            ua = 0.186 * H * np.array([np.sin(swing), 0.0, -np.cos(swing)])
            elbow = shoulder + ua
            fore = swing + 0.3 + (0.3 * max(swing, 0.0) / amp if walking and amp > 0 else 0.0)
            fa = 0.254 * H * np.array([np.sin(fore), 0.0, -np.cos(fore)])
            pts[f"upper_arm_{side}"] = shoulder + ua / 2
            pts[f"forearm_{side}"] = elbow + fa / 2
        lift = hip_z - hip_z0
        pts["torso"] = np.array([0.0, 0.0, 0.63 * H + lift])
        pts["head"] = np.array([0.0, 0.0, 0.935 * H + lift])
        return np.array([pts[s] for s in SEGMENTS])

    def phase(self, t_s: float, speed_mps: float) -> float:
        """Gait phase in [0, 1) at time ``t_s`` for a constant ``speed_mps`` (distance / stride)."""
        if speed_mps < MIN_SPEED_MPS:
            return 0.0
        return float(np.mod(t_s / self.cycle_s(speed_mps), 1.0))

    def scatterers(self, t_s: float, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame positions [12, 3] and velocities relative to the body frame [12, 3] [m/s] at ``t_s``.

        The world velocity of a scatterer is the body's rigid velocity at its position plus
        R_world_body times this relative velocity.
        """
        p = self.points(self.phase(t_s, speed_mps), speed_mps)
        if speed_mps < MIN_SPEED_MPS:
            return p, np.zeros_like(p)
        tc = self.cycle_s(speed_mps)
        dphi = 1e-4
        ph = self.phase(t_s, speed_mps)
        vel = (self.points(ph + dphi, speed_mps) - self.points(ph - dphi, speed_mps)) / (2 * dphi * tc)
        return p, vel
