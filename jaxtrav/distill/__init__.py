"""Distillation of the RL policy into a small student network, and its export for on-robot inference.

- ``sense``: the student's raw input (what the robot senses, NaN where the DEM is unknown) and its names;
- ``student``: the MLP (at most ~20k parameters) with the NaN masking inside, and the teacher's rule;
- ``dagger``: ``DistillConfig`` and the DAgger job (``python -m jaxtrav.distill``), closed-loop retention;
- ``export``: ``policy.onnx`` + ``policy.npz`` + ``policy.json`` (``python -m jaxtrav.distill.export``);
- ``evaluate``: teacher and student side by side from a saved student (``python -m jaxtrav.distill.evaluate``).

The numpy-only runtime that loads an export is ``jaxtrav.deploy``.
"""
