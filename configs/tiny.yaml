# A tiny run for tests and smoke checks (about a minute): few envs, few iterations.
job: rl
run: rl_tiny
seed: 0
train_per_family: 2
chunk_iters: 20
agent: {num_envs: 32, iterations: 60, updates_per_iter: 2, batch_size: 64, buffer_size: 4096, learning_starts: 256}
eval: {suite: test, per_family: 1}
sim:
  # Safety cost per drive onto unknown ground that is truly hazardous (privileged: reward only, README).
  env: {reward: {unsafe: 3.0}}
  physics: {backend: native}
