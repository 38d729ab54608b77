"""The paper's applications of enhanced radar clouds, scored against the simulator's exact truth.

* :mod:`mmemp.apps.mapping`: radar clouds accumulated in the world frame along a trajectory, against the
  true map (points sampled on the static meshes' surfaces that the drive's radar positions see): accuracy,
  completeness and their mean, the Chamfer distance;
* :mod:`mmemp.apps.detection`: DBSCAN clusters with a minimum-area oriented box per radar frame, scored
  against the exact actor boxes in the radar's bird's-eye view: AP at rotated-box IoU 0.3 and 0.5, false
  alarms per frame and how many of them are multipath ghosts;
* :mod:`mmemp.apps.drift`: a trajectory's ATE and its drift per 10 m travelled (evo's RPE over segments of
  a length in metres).

Definitions, units and directions: docs/metrics.md; the studies that run them: docs/applications.md.
"""
