"""Train the shipped odometry networks: ``python -m mmemp.odometry.train inertial|flow ...``.

``inertial`` needs nothing but the simulator's IMU model; ``flow`` needs sequence stores with
radar, IMU and truth (the radar point clouds are made with CA-CFAR on the fly, or read from
``DATA/points/ca-cfar`` when present). Weights go to ``mmemp/odometry/weights/`` by default.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mmemp.odometry.train")
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("inertial", help="TLIO-style network on simulated IMU streams")
    p.add_argument("--trajectories", type=int, default=120)
    p.add_argument("--epochs", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--calibrate-only", action="store_true",
                   help="only recalibrate the sigmas of the weights at -o (default: the shipped ones)")
    p.add_argument("-o", "--output", default=None)
    p = sub.add_parser("flow", help="radar scene-flow network on sequence stores")
    p.add_argument("data", nargs="+", help="training sequence stores")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pseudo-gt", choices=("ekf", "ekf-vio", "truth"), default="ekf",
                   help="supervision: the EKF's fused transforms (default) or the exact ones")
    p.add_argument("-o", "--output", default=None)
    args = ap.parse_args(argv)
    t0 = time.time()
    if args.what == "inertial":
        from mmemp.odometry.inertial import DEFAULT_WEIGHTS, InertialModel, calibrate_sigma, train_inertial

        if args.calibrate_only:
            model = calibrate_sigma(InertialModel.load(args.output or DEFAULT_WEIGHTS), seed=args.seed + 1000)
        else:
            model = train_inertial(args.trajectories, seed=args.seed, epochs=args.epochs)
        path = model.save(args.output or DEFAULT_WEIGHTS)
    else:
        from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS as FLOW_WEIGHTS
        from mmemp.odometry.sceneflow import train_flow

        model = train_flow(args.data, epochs=args.epochs, seed=args.seed, pseudo_gt=args.pseudo_gt)
        path = model.save(args.output or FLOW_WEIGHTS)
    print(json.dumps(model.info, indent=1))
    print(f"wrote {path} in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
