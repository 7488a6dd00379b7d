"""The studies (``craneassist study ...``): the paper's, of why the agent works, and one of the
hydraulic resolver.

- :mod:`~craneassist.studies.perturb`: offset the target over a grid on one pile, heatmap of
  the actual grasps;
- :mod:`~craneassist.studies.noise_eval`: Gaussian noise on one observation at a time during
  evaluation;
- :mod:`~craneassist.studies.sensitivity`: noise on one observation at a time over recorded
  episodes, change of each action (overall and by grasp-cycle stage);
- :mod:`~craneassist.studies.retrain`: retrain with the observation variants, lessons passed
  per variant;
- :mod:`~craneassist.studies.straight_line`: a 3 m straight tip move at full demand in
  PyBullet under the hydraulic model, coordinated by the resolver and with per-joint clipping.

Each is a command module (``configure``/``run``) with its study as ``run_study``. They share
the recording format of :mod:`craneassist.studies.recording`, the observation groups of
:mod:`craneassist.studies.observations` and the worker / Ray runner of
:mod:`craneassist.studies.runner`; each writes JSON + PNG to ``--out`` and continues an
interrupted run with ``--resume``.
"""

from __future__ import annotations
