# usage: run_at_commit.sh COMMIT DIR  -- runs the tiny RL config, a small tree-baseline run and bench deploy at COMMIT
set -e
C=$1; D=$2
rm -rf $D && git clone -q ${SRC:-/work/main} $D && cd $D && git checkout -q $C
export PYTHONPATH=$D
python train.py --config configs/tiny.yaml --set run=bi > tiny.log 2>&1
python train.py --config configs/tree_baseline.yaml --set run=tb per_family=1 repeats=1 record_decisions=16 qex_episodes=8192 forest.n_trees=5 forest.max_depth=6 forest.min_leaf=3 raw_forest.n_trees=2 raw_forest.max_depth=5 > tree.log 2>&1
python -m jaxtrav.bench deploy --calls 200 --repeats 2 > deploy.log 2>&1
echo done $C
