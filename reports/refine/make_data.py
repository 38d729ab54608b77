"""Make the refinement experiment's sequence stores: ``python reports/refine/make_data.py [DIR]``.

Ego-moving radar + IMU variants of the shipped scenes (:func:`mmemp.refine.scenes.ego_variant`),
40 frames each, written under DIR (default ``/tmp/refine/data``):

* held out (the report): ``sc_v5``, ``sc_v12`` (street_canyon at 5 and 12 m/s) and ``uc_v5``,
  ``uc_v12`` (urban_crossing), with the scenes' own seeds;
* training (the scene-flow network): other speeds, seeds and gently curved paths of the same
  streets, ``*_t*``;
* held out too: ``hw_v20`` (the highway's guard rails at 20 m/s, without its traffic) and ``il_v1``
  (the indoor lab at 1 m/s), and ``tu_v12`` (the road tunnel at 12 m/s, geometry no training
  sequence contains);
* training of the ghost classifier beside ``*_t*``: ``hw_t*`` and ``il_t*``, other drives through the
  highway and the lab.

Runs are resumable (``simtest generate --resume``): rerunning the script after an interruption
finishes what is missing and leaves complete stores alone.

The shipped networks were trained on the ten training drives (``T`` below), then the report made::

    T="DATA/sc_t8 DATA/uc_t8 DATA/sc_t3 DATA/uc_t10 DATA/uc_t3 DATA/sc_t14 DATA/hw_t15 DATA/hw_t25
       DATA/il_t05 DATA/il_t2"
    python -m mmemp.odometry.train flow $T --epochs 8          # mmemp/odometry/weights/sceneflow.pt
    python -m mmemp.refine.classifier $T                         # mmemp/refine/weights/ghost_classifier.joblib
    for d in DATA/ucc_v5 DATA/ucc_v12; do mmemp reconstruct $d --variant ground-plane; done
    python -m mmemp.refine.report DATA/sc_v5 DATA/sc_v12 DATA/uc_v5 DATA/uc_v12 DATA/hw_v20 DATA/il_v1 \
        DATA/tu_v12 --per-object DATA/ucc_v5 DATA/ucc_v12 -o reports/refine

(The inertial network is trained on simulated drives of its own: ``python -m mmemp.odometry.train
inertial``.)
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mmemp.refine.scenes import ego_variant

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "scenes"

# name: (scene, speed m/s, ego_variant keywords). Street canyon: the radar 2 m ahead of the ego
# origin, the drive starting 2 m before the street (the scene's own radar stands at x = 0).
SC = dict(radar_mount_m=(2.0, 0.0, 0.8), start_xy_m=(-2.0, 0.0))
HELD_OUT = {
    "sc_v5": ("street_canyon", 5.0, dict(seed=7, **SC)),
    "sc_v12": ("street_canyon", 12.0, dict(seed=7, **SC)),
    "uc_v5": ("urban_crossing", 5.0, dict(seed=11)),
    "uc_v12": ("urban_crossing", 12.0, dict(seed=11)),
}
TRAINING = {
    "sc_t8": ("street_canyon", 8.0, dict(seed=21, curve_m=1.0, **SC)),
    "uc_t8": ("urban_crossing", 8.0, dict(seed=23, curve_m=-1.5)),
    "sc_t3": ("street_canyon", 3.0, dict(seed=22, curve_m=-0.5, **SC)),
    "uc_t10": ("urban_crossing", 10.0, dict(seed=24, curve_m=1.0)),
    "uc_t3": ("urban_crossing", 3.0, dict(seed=25, curve_m=0.5)),
    "sc_t14": ("street_canyon", 14.0, dict(seed=26, curve_m=0.8, **SC)),
}
# more held-out sequences: the highway's guard rails (without its traffic) and the lab room; the
# first classifier saw neither geometry, the second trains on other drives through both (TRAINING_2)
UNSEEN = {
    "hw_v20": ("highway", 20.0, dict(start_xy_m=(0.0, -4.0))),
    "il_v1": ("indoor_lab", 1.0, dict(start_xy_m=(0.5, 0.0))),
}
# training drives through the highway and the lab (other seeds and speeds) for the ghost classifier
TRAINING_2 = {
    "hw_t15": ("highway", 15.0, dict(seed=41, start_xy_m=(0.0, -4.0), curve_m=0.8)),
    "hw_t25": ("highway", 25.0, dict(seed=42, start_xy_m=(0.0, -8.0))),
    "il_t05": ("indoor_lab", 0.5, dict(seed=43, start_xy_m=(0.5, 0.5))),
    "il_t2": ("indoor_lab", 2.0, dict(seed=44, start_xy_m=(0.5, -0.5), curve_m=0.3)),
}
# geometry no training sequence contains: the road tunnel
TUNNEL = {
    "tu_v12": ("tunnel", 12.0, dict(start_xy_m=(0.0, -1.75))),
}
# urban crossing again with its camera, for Algorithm 1's per-object neighbourhoods from the
# dynamic reconstruction (`mmemp reconstruct DATA/ucc_v* --variant ground-plane`)
WITH_CAMERA = {
    "ucc_v5": ("urban_crossing", 5.0, dict(seed=11, keep_camera=True)),
    "ucc_v12": ("urban_crossing", 12.0, dict(seed=11, keep_camera=True)),
}
FRAMES = 40


def make(name: str, spec: tuple, out: Path) -> Path:
    scene, speed, kw = spec
    toml = ego_variant(SCENES / f"{scene}.toml", out / "scenes" / f"{name}.toml", speed, frames=FRAMES,
                       name_suffix=f"_{name}", **kw)
    store = out / name
    cmd = [sys.executable, "-m", "simtest.cli", "generate", str(toml), "-o", str(store), "--resume", "-q"]
    subprocess.run(cmd, check=True)
    return store


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path("/tmp/refine/data")
    out.mkdir(parents=True, exist_ok=True)
    for name, spec in {**HELD_OUT, **TRAINING, **UNSEEN, **TRAINING_2, **TUNNEL, **WITH_CAMERA}.items():
        print(f"{name}: {make(name, spec, out)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
