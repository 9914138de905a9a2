# A tiny run for tests and smoke checks (one to two minutes on 2 cores): flat ground and pits only, 32 envs,
# 300 iterations. Enough to learn to drive on the flat and to stop before a pit. The learner is the quick
# config's (every agent key but the budget and the unsafe multiplier, and its rewards and dynamics), so that
# the tests that train exercise what train.py trains by default (tests/test_config.py holds the two configs
# to that).
job: rl
run: rl_tiny
seed: 0
train_per_family: 4
chunk_iters: 60
agent:
  # the budget
  num_envs: 32
  iterations: 300
  updates_per_iter: 2
  batch_size: 64
  buffer_size: 4096
  learning_starts: 256
  # the learner: as configs/quick.yaml
  lr: 3.0e-4
  gamma: 0.95
  explore_fraction: 0.4
  eps: 0.25
  gate: derived
  bootstrap: max
  # Not as quick.yaml: the default prices no drive onto unknown ground (the track shield keeps the ground
  # ahead known), and in 300 iterations the crash penalty alone teaches nothing measurable at the pits; the
  # unsafe cost as a multiplier (from 3) makes the learning visible at this budget (test_training_learns).
  unsafe_lagrangian: true
  stop: learned
  stop_target: no_probe
  cap_waiting: true
  stop_bound: true
  huber_delta: 50.0
  probe_share: 0.25
  lr_final_frac: 0.1
  burst_follows: true
  hazard_veto: true
  track_shield: true
  shield_line: 13
  shield_probe: furthest
  shield_fast: true
  shield_fast_columns: wide
  v_veto_drop: 0.08
  v_veto_rise: 0.08
  stall_speed: 0.1
  acting_configs: [I, L, U]
  veto_reference: contact
  stall_escape: U
  stall_hold: 0.75
eval: {suite: val, per_family: 1, episodes_per_terrain: 1, greedy_per_family: 1}
sim:
  env: {reward: {unsafe: 0.0, stand: 0.5}}
  physics: {backend: native}
  dynamics: {draw: train, reflect_none: 0.75}
  terrain: {families: [flat, pit], val_families: []}   # val: the same two families (no val-only shapes)
