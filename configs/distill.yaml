# Distil an RL run into the small student by DAgger, then teacher and student side by side on the held-out
# suite (python -m jaxtrav.distill --config configs/distill.yaml --set teacher=checkpoints/RUN).
# Writes checkpoints/<RUN>_student/; export with python -m jaxtrav.distill.export.
job: distill
teacher: checkpoints/rl_quick
teacher_seed: 0
seed: 0
hidden: [64, 32]                # 18,686 parameters (max_params 20000)
train_per_family: 8             # train-range terrains per family for the rollouts
num_envs: 128
steps_per_round: 30
rounds: 8                       # 30,720 labelled states in all
beta_start: 1.0                 # teacher's share of the decisions: 1, 0.5, 0.25, ... (round 0 = behaviour cloning)
beta_decay: 0.5
updates_per_round: 1500
batch_size: 512
lr: 1.0e-3
w_agree: 0.2
eval: {suite: val, per_family: 8, terrain_seed: 12345, seed: 0}
