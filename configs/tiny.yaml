# A tiny run for tests and smoke checks (about a minute on 2 cores): flat ground and pits only, 32 envs,
# 100 iterations. Enough to learn to drive on the flat and to stop before a pit.
job: rl
run: rl_tiny
seed: 0
train_per_family: 4
chunk_iters: 20
agent: {num_envs: 32, iterations: 100, updates_per_iter: 2, batch_size: 64, buffer_size: 4096, learning_starts: 256}
eval: {suite: val, per_family: 1, episodes_per_terrain: 1, greedy_per_family: 1}
sim:
  env: {reward: {unsafe: 3.0}}
  physics: {backend: native}
  terrain: {families: [flat, pit], val_families: []}   # val: the same two families (no val-only shapes)
