# A grid over hyperparameters x seeds; one results table in checkpoints/sweep_quick/results.md (and .csv).
# python train.py --config configs/sweep.yaml          (4 settings x 2 seeds x 600 iterations; not timed yet)
job: sweep
name: sweep_quick
base: configs/quick.yaml
seeds: [0, 1]
set: {agent.iterations: 600, eval.per_family: 4}
grid:
  agent.lr: [3.0e-4, 1.0e-3]
  agent.updates_per_iter: [2, 4]
