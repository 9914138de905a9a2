# Default config of `python train.py`: Q_AT + NaN gate + probe network, trained jointly by double DQN on
# the native MuJoCo backend, then the greedy policy evaluated on the val split (test: eval.py only).
# Two seeds trained at once (vmapped): single runs of this learner vary by several points (docs/results.md),
# so the run reports the mean and spread. Budget: at most 15 minutes on 2 cores.
job: rl
run: rl_quick
seeds: [0, 1]
train_per_family: 24          # train-range terrains per family (x 11 families)
chunk_iters: 50               # progress / metrics / checkpoint every 50 iterations
agent:
  num_envs: 256
  # 256k decisions a seed: the native backend's MuJoCo calls are 85 % of training (python -m jaxtrav.bench
  # train), and 1500 iterations did not fit the 15-minute budget
  # for 2 seeds; 1000 held (p)'s val success over 5 seeds (docs/results.md, run (t)).
  iterations: 1000
  updates_per_iter: 4
  batch_size: 256
  buffer_size: 65536
  learning_starts: 8192
  lr: 3.0e-4
  gamma: 0.95
  explore_fraction: 0.4
  eps: 0.25
  # Selected on val over 5 seeds against the head gate with rule bootstrapping (docs/results.md)
  gate: derived
  bootstrap: max
  # No price on driving onto unknown ground (the env's unsafe cost is 0, below): the track shield keeps the
  # ground ahead known instead; the multiplier and the fixed weight made the heads wait at harmless hidden
  # ground (docs/results.md, runs (cc)-(gg)).
  unsafe_lagrangian: false
  # STOP learned as the value of deciding without probing, its wait capped and read through its own fixed
  # point, a quarter of each minibatch drawn among probes, and a stand cost (below); selected on val over
  # 5 seeds (docs/results.md, run (f); why each: docs/training.md).
  stop: learned
  stop_target: no_probe
  cap_waiting: true
  stop_bound: true
  huber_delta: 50.0
  probe_share: 0.25
  # Adam's step cosine-decayed to a tenth by the last gradient step, and exploratory probe bursts that
  # follow the probe network until a configuration beats standing: selected on val over 5 seeds
  # with the training-only hazards and best-iterate selection below (docs/results.md, run (p)).
  lr_final_frac: 0.1
  burst_follows: true
  # The acting policy (greedy evaluation, selection, export) ends with the hazard veto: a drive at a failed
  # probe or a known cell deeper than terrain.hazard_drop in the arm's reach becomes STOP. A hand-written
  # filter, not learned; selected on val over 5 seeds (docs/results.md, candidate (s)).
  hazard_veto: true
  # Then the track shield, for the behaviour policy as well: a drive while both cells of a track's column on
  # DEM lines 13-14 (0.45-0.65 m ahead) are unknown becomes a probe of one. Hand-written, not learned; the
  # window at 13 keeps the robot a line back from ground it has not seen, which ended the flips at pits under
  # shifted dynamics (run (hh)); probing the window's furthest cell, one probe a track per 0.2 m, crosses long
  # hidden patches in time (run (ii)).
  track_shield: true
  shield_line: 13
  shield_probe: furthest
  # Above 0.4 m/s commanded, where one decision carries the robot past that window, the window is the arm's last
  # lines (14-15) on every column but the centre line's, and any unknown cell there is probed first. Hand-written;
  # training's speeds never reach it, so training is unchanged; selected on val over 5 seeds under shifted dynamics
  # (docs/results.md, candidate (xx)).
  shield_fast: true
  shield_fast_columns: wide
  # And the acting policy chooses V (flippers folded up, for flat ground) only where the known ground ahead
  # is level within 0.08 m either way: V is the configuration that flips on steps, down from 0.25-0.30 m and
  # up from 0.11-0.14 m, where I, L and U take every one (python -m jaxtrav.bench steps). Hand-written,
  # acting-only; selected on val over 5 seeds (docs/results.md, candidates (jj) and (ll)).
  v_veto_drop: 0.08
  v_veto_rise: 0.08
  # And it does not choose the configuration it is stalled in on sensed ground (the last decision's speed under
  # a tenth of the commanded one, a main track's current over agent.stall_current, every arm cell known): it
  # drives in the best other one, or stops. Hand-written, acting-only; selected on val over 5 seeds under
  # shifted dynamics, where the networks keep driving into the stall (docs/results.md, candidate (oo)).
  stall_speed: 0.1
  # And it drives only in I, L and U: under dynamics outside the training ranges V flips on ground where I, L
  # and U, fixed or switched at random every decision, never do; and the vetoes measure heights from the robot's
  # lowest contact (its flippers in U, 0.139 m below the tracks), not from the tracks' plane. Hand-written,
  # acting-only; selected on val over 5 seeds (docs/results.md, candidate (pp)).
  acting_configs: [I, L, U]
  veto_reference: contact
  # And a stall on sensed ground drives U, the configuration with the most clearance, unless U is the one stalled
  # in (then the best other one): with V out, the best other can be a second configuration that stalls, and the
  # two alternate. The decision to drive or stop is unchanged. Hand-written, acting-only; selected on val over 5
  # seeds (docs/results.md, candidate (rr)).
  stall_escape: U
  # And the escape holds: in U, slow (the last decision under 0.75 of the commanded speed) on known ground, a drive
  # stays in U, where the networks would switch back to the configuration that stalled and the two alternate on
  # rough rubble. Hand-written, acting-only; selected on val over 5 seeds (docs/results.md, candidates (aaa) at 0.5
  # and (bbb) at 0.75).
  stall_hold: 0.75
eval: {suite: val, per_family: 8, select: best}   # keep each seed's best-checked iterate (held-out training terrains)
sim:
  # Hidden holes, channels and drops of other shapes than the pits, each with a harmless twin, in training
  # only (never in val or test; docs/evaluation.md).
  terrain: {train_only: [pothole, foil_pothole, foil_dip, foil_drop]}
  # No safety cost per drive onto unknown hazardous ground (the shield above does that job), and the
  # operator's time per decision standing still, which the learned STOP value prices (docs/training.md).
  env: {reward: {unsafe: 0.0, stand: 0.5}}
  # The native backend, ~10x faster than MJX on CPU (docs/physics.md, Speed). Training steps 0.02 s and every
  # evaluation 0.01 s (the defaults of physics.timestep and physics.eval_timestep): at 0.02 s a flipper switch
  # under out-of-range dynamics can launch the robot, a contact artefact; training at 0.01 s costs 1.74x
  # (docs/evaluation.md, The physics step of an evaluation; docs/results.md, candidate (uu)).
  physics: {backend: native}
  # Per-episode domain randomisation of the robot, ground, sensing and operator in the training ranges, with
  # reflective ground fully invisible in three draws of four (docs/training.md, Domain randomisation).
  dynamics: {draw: train, reflect_none: 0.75}
