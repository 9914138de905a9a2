# The thesis's pipeline on the simulator: record, annotate, fit forests, learn Q_EX.
# python train.py --config configs/tree_baseline.yaml ; python eval.py --baseline tree --offline --json OUT.json
job: tree_baseline
run: tree_baseline
seed: 0
per_family: 6            # train-range terrains per family (x 11 families)
repeats: 2               # episodes per terrain
record_decisions: 40     # 20 s of driving at 2 Hz
random_action_prob: 0.2
horizon: 4               # each configuration is rolled out 2 s from every recorded state
eps: 0.25
qex_episodes: 1000000    # the thesis used 2.5 million
forest: {n_trees: 10, max_depth: 8, min_leaf: 5}
raw_forest: {n_trees: 5, max_depth: 8, min_leaf: 5, max_features: 30}
sim:
  physics: {backend: native}
