"""Visual-inertial 3-D reconstruction: pose sources, feature tracks, static triangulation and the
dynamic reconstruction (DVIR) of moving rigid objects.

Modules, in data-flow order:

* :mod:`~mmemp.recon.pose_source` -- ``PoseSource`` protocol, ``DriftingPoseSource`` (VIO-like drift),
  ``TruthPoseSource``;
* :mod:`~mmemp.recon.inputs` -- ``ReconInputs``: everything a reconstruction may see (no truth);
* :mod:`~mmemp.recon.masks`, :mod:`~mmemp.recon.features` -- segmentation (with degradation) and
  KLT tracks with forward-backward checks;
* :mod:`~mmemp.recon.triangulate` -- static multi-view triangulation;
* :mod:`~mmemp.recon.dvir` -- the DVIR variants (``Variant``), ``solve(ObjectWindow, variant)``, on the
  block-sparse Levenberg-Marquardt of :mod:`~mmemp.recon.lm`;
* :mod:`~mmemp.recon.pipeline` -- ``reconstruct(inputs, config)`` per radar frame, conventional baseline,
  label matrices (:mod:`mmemp.labels`);
* :mod:`~mmemp.recon.output`, :mod:`~mmemp.recon.cli` -- on-disk layout and ``mmemp reconstruct``;
* :mod:`~mmemp.recon.evaluate` -- errors against the truth (the only module that reads the truth);
  :mod:`~mmemp.recon.synthetic` -- problems with known answers.

The DVIR report is a study, :mod:`mmemp.studies.dvir`.
"""
