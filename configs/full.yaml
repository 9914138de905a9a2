# The full RL run: quick.yaml's learner for 2000 iterations on a twice larger training bank, two seeds
# trained at once (vmapped), evaluated on twice the val suite; mean and spread over the seeds.
# Budget: at most 60 minutes on 2 cores (docs/training.md).
job: rl
run: rl_full
seeds: [0, 1]
train_per_family: 48
chunk_iters: 100
agent:
  num_envs: 256
  iterations: 2000            # 512k decisions per seed
  updates_per_iter: 4
  batch_size: 256
  buffer_size: 65536
  learning_starts: 8192
  lr: 3.0e-4
  gamma: 0.95
  explore_fraction: 0.3
  eps: 0.25
  gate: derived               # as quick.yaml (selected on val; docs/results.md)
  bootstrap: max
  unsafe_lagrangian: false   # as quick.yaml (the shield instead of a price; docs/results.md, run (hh))
  stop: learned              # as quick.yaml: the learned, bounded no-probe STOP and the probe share
  stop_target: no_probe
  cap_waiting: true
  stop_bound: true
  huber_delta: 50.0
  probe_share: 0.25
  lr_final_frac: 0.1          # as quick.yaml (run (p), docs/results.md)
  burst_follows: true
  hazard_veto: true           # as quick.yaml (candidate (s), docs/results.md)
  track_shield: true          # as quick.yaml: the track shield, its window on DEM lines 13-14 (run (hh))
  shield_line: 13
  shield_probe: furthest      # as quick.yaml (run (ii))
  shield_fast: true           # as quick.yaml (candidate (xx))
  shield_fast_columns: wide
  v_veto_drop: 0.08           # as quick.yaml (candidate (ll))
  v_veto_rise: 0.08
  stall_speed: 0.1            # as quick.yaml (candidate (oo))
  acting_configs: [I, L, U]   # as quick.yaml (candidate (pp), chosen on quick's networks: full's own seed 3 values
                              # V and stands without it, docs/results.md)
  veto_reference: contact
  stall_escape: U             # as quick.yaml (candidate (rr))
  stall_hold: 0.75            # as quick.yaml (candidate (bbb))
eval: {suite: val, per_family: 16, select: best}   # keep each seed's best-checked iterate (held-out training terrains)
sim:
  # Hidden holes, channels and drops of other shapes than the pits, each with a harmless twin, in training
  # only (never in val or test; docs/evaluation.md).
  terrain: {train_only: [pothole, foil_pothole, foil_dip, foil_drop]}
  # No safety cost per drive onto unknown hazardous ground, and the stand cost, as quick.yaml.
  env: {reward: {unsafe: 0.0, stand: 0.5}}
  physics: {backend: native}
  dynamics: {draw: train, reflect_none: 0.75}   # randomised, as quick.yaml
