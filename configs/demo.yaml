# The behaviour-matrix demo: batched episodes of every fixed flipper configuration on every terrain family.
# python train.py --config configs/demo.yaml   (or: python eval.py behaviour)
job: demo
episodes_per_cell: 2
split: train
seed: 0
sim:
  physics:
    backend: native        # native MuJoCo (C engine) is ~20x faster than MJX on CPU: see docs/physics.md, Speed
  robot:
    # The flipper configurations (thesis Fig. 6.2): target angles (rad, about +y; a front flipper rises
    # at negative angles, a rear one at positive) and servo torque limits = compliance (N m).
    configs:
      I: {front_angle: 0.0, rear_angle: 0.0, front_torque: 60.0, rear_torque: 60.0}
      V: {front_angle: -2.4, rear_angle: 2.4, front_torque: 40.0, rear_torque: 40.0}
      L: {front_angle: -0.8, rear_angle: 0.0, front_torque: 60.0, rear_torque: 60.0}
      U: {front_angle: 0.6, rear_angle: -0.6, front_torque: 80.0, rear_torque: 80.0}
