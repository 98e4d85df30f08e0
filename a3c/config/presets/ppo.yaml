# ppo's presets (proximal policy optimization), read by a3c/config/presets.py.
#
# Keys: `defaults` is the algorithm's measured defaults (--defaults measured), beneath every
# preset, file and flag; `defaults/vector`, `defaults/image` and `defaults/recurrent` sit on
# it for a run whose model is an MLP on vectors, a CNN without an LSTM, or has an LSTM, and
# `defaults/discrete` or `defaults/continuous` on those for its kind of actions, and
# `defaults/FAMILY` (a family `a3c envs` lists) on those for the env's family. Every
# other key is a preset for the env id it names, or for every env of the family it names (a3c
# envs lists them; `pixel`: every family of 84x84 frames); an env's entry sits on its
# family's, a family's on `pixel`, and all on the a3c-paper settings they were measured over.
# One line above each says what measured it; the experiments behind them are in
# docs/benchmarks/presets.md and the git history.

# bench_defaults.py's suite: the LSTM solved Recall and the T-maze in 57k and 35k env steps (none in 60 s with 128-step rollouts)
defaults:
  optimizer: adam
  lr: 0.0003
  max_grad_norm: 0.5
  norm_reward: true
  pixel_norm: frame
  t_max: 32
  gae_lambda: 0.95

# SB3's gradient steps per sample (2,048-sample batches over 2 workers x 8 envs, 10 epochs of
# 64, a separate value network): LunarLander-v3 evaluation 251 +/- 37 at 1.5M env steps, 473 s
# (the `defaults` alone: 128.6 at 4.4M). An LSTM or a CNN keeps `defaults`: the learner's
# step-by-step unroll bounded it (Recall: 52.9k env steps in 32 s, against 26.9k in 96 s with
# these; the pixel dot: 9k in 13 s, against not solved in 100 s); with the fused unroll
# (2026-12-25, seed 1, 250k) these reach the memory tasks' 0.9 sooner, 8-21 s against 10-27 s,
# but a whole budget takes 1.5-1.6x as long (docs/benchmarks/presets.md)
defaults/vector:
  t_max: 128
  minibatches: 32
  epochs: 10
  shared_encoder: false

# Box actions: no entropy bonus (SB3's and CleanRL's continuous PPO), over the model's kind.
# Seed 1, no preset, greedy; sampled evaluation against entropy 0.01: LunarLanderContinuous-v3
# 500k 214.9; 205.3 (209.7; 140.8), Pendulum-v1 150k -151.8; -152.6 (-143.7; -157.0), outside
# the suite InvertedDoublePendulum-v5 200k 9,360; 9,343 (9,360; 8,526), Reacher-v5 200k -7.2;
# -7.9 (-8.3; -9.1). --norm-obs over it costs LunarLanderContinuous-v3 34 greedy (below SB3's
# defaults there), so it is the MuJoCo family's alone (below)
defaults/continuous:
  entropy_coef: 0.0

# MuJoCo robots: observations normalized (the zoo's and CleanRL's MuJoCo PPO), over
# `defaults/continuous`. 1M env steps, greedy; sampled, against without: HalfCheetah-v5 seeds
# 1-3 2,924.6; 2,643.1 (1,437.5; 1,332.0; SB3's defaults 1,461.7), Hopper-v5 seeds 1-3
# 2,401.1; 1,833.3 (3,017.7; 2,151.6; SB3 1,601.5), outside the suite Walker2d-v5 seed 1
# 5,281.0; 4,027.5 (2,937.5; 2,160.3), Swimmer-v5 44.8; 47.1
# (39.3; 37.4) (docs/benchmarks/presets.md)
defaults/mujoco:
  norm_obs: true

# CleanRL's Atari settings on the CNN-LSTM: Mario 1-1 flag in 55% of 20 evaluation episodes after 60 min
pixel:
  lr: 0.00025
  rms_eps: 1.0e-05
  max_grad_norm: 0.5
  entropy_coef: 0.01
  lstm: true
  lstm_size: 256
  envs_per_worker: 16
  pixel_norm: frame
  total_steps: 10000000
  target_window: 10
  t_max: 128
  epochs: 4
  minibatches: 4
  optimizer: adam
  clip_coef: 0.1
  gae_lambda: 0.95

# rl-baselines3-zoo's PPO for MuJoCo (VecNormalize, SB3's defaults); measured here on HalfCheetah-v5 only
mujoco:
  norm_obs: true
  norm_reward: true
  envs_per_worker: 1
  t_max: 1024
  minibatches: 32
  epochs: 10
  lr: 0.0003
  lr_anneal: false
  optimizer: adam
  gae_lambda: 0.95
  entropy_coef: 0.0
  max_grad_norm: 0.5
  shared_encoder: false
  total_steps: 1000000

# 1-1, seeds 1-2, 60 min: the flag in 55-85% of 20 evaluation episodes; 4 envs keep updates frequent
mario:
  gamma: 0.9
  env_kwargs:
    actions: RIGHT_ONLY
  envs_per_worker: 4

# rl-baselines3-zoo's PPO over two workers, one version of lag: 0.66 of SB3's time to solve (bench_cartpole.py)
CartPole-v1:
  envs_per_worker: 4
  t_max: 32
  epochs: 20
  minibatches: 1
  gae_lambda: 0.8
  gamma: 0.98
  lr: 0.001
  optimizer: adam
  entropy_coef: 0.0
  max_grad_norm: 0.5
  total_steps: 100000
  shared_encoder: false
  asynchronous: true
  max_policy_lag: 1

# rl-baselines3-zoo's PPO without gSDE: -200 in 53k-61k env steps, 12-13 s (seeds 1-2)
Pendulum-v1:
  envs_per_worker: 2
  t_max: 1024
  minibatches: 64
  epochs: 10
  gae_lambda: 0.95
  gamma: 0.9
  lr: 0.001
  lr_anneal: false
  optimizer: adam
  entropy_coef: 0.0
  max_grad_norm: 0.5
  shared_encoder: false
  total_steps: 200000

# the zoo's PPO without its entropy bonus: greedy evaluation 264 +/- 24 at 1M env steps (zoo: 271 +/- 32)
LunarLanderContinuous-v3:
  envs_per_worker: 8
  t_max: 1024
  minibatches: 256
  epochs: 4
  gae_lambda: 0.98
  gamma: 0.999
  lr: 0.0003
  lr_anneal: false
  optimizer: adam
  entropy_coef: 0.0
  max_grad_norm: 0.5
  shared_encoder: false
  eval_greedy: true
  total_steps: 1000000

# the zoo's tuned PPO, 4x its samples per update: 4,308-4,885 at 1M env steps, seed 1 (SB3 5,541, bench_continuous.py)
HalfCheetah-v5:
  norm_obs: true
  norm_reward: true
  envs_per_worker: 2
  t_max: 256
  minibatches: 8
  epochs: 10
  gamma: 0.98
  lr: 8.0e-05
  lr_anneal: false
  entropy_coef: 0.000401762
  clip_coef: 0.1
  gae_lambda: 0.92
  max_grad_norm: 0.8
  value_coef: 0.58096
  log_std_init: -2.0
  activation: relu
  hidden:
  - 256
  - 256
  shared_encoder: false
  optimizer: adam
  total_steps: 1000000
