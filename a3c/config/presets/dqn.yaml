# dqn's presets (deep Q-learning), read by a3c/config/presets.py.
#
# Keys: `defaults` is the algorithm's measured defaults (--defaults measured), beneath every
# preset, file and flag. Every other key is a preset for the env id it names, or for every env
# of the family it names (a3c envs lists them; `pixel`: every family of 84x84 frames); an
# env's entry sits on its family's, a family's on `pixel`, and all on the a3c-paper settings
# they were measured over. One line above each says what measured it; the experiments behind
# them are in docs/benchmarks/presets.md and the git history.

# bench_defaults.py's suite: CartPole in 161k, Acrobot in 61k, FrozenLake in 11k env steps
defaults:
  optimizer: adam
  lr: 0.0005
  lr_anneal: false
  hidden:
  - 256
  - 256
  n_step: 3
  target_update: 250
  max_grad_norm: 10.0

# the Nature DQN on 4 stacked frames, near rl-baselines3-zoo's Atari DQN
pixel:
  env_kwargs:
    frame_stack: 4
  cnn: nature
  envs_per_worker: 4
  t_max: 16
  lr: 0.0001
  lr_anneal: false
  optimizer: adam
  batch_size: 32
  buffer_size: 100000
  learning_starts: 10000
  replay_ratio: 8.0
  target_update: 1000
  eps_end: 0.01
  eps_fraction: 0.1
  n_step: 3
  max_grad_norm: 10.0
  total_steps: 10000000
  target_window: 10

# VizdoomBasic: short scenarios explore over 50k steps (bench_doom.py)
doom:
  total_steps: 500000
  learning_starts: 5000
  replay_ratio: 4.0
  target_update: 500

# trading:spread: a small MLP and a short horizon (bench_trading.py)
trading:
  hidden:
  - 64
  - 64
  envs_per_worker: 8
  t_max: 16
  lr: 0.001
  lr_anneal: false
  optimizer: adam
  gamma: 0.9
  buffer_size: 50000
  learning_starts: 1000
  replay_ratio: 4.0
  target_update: 500
  eps_fraction: 0.2
  eps_end: 0.02
  total_steps: 300000
  max_grad_norm: 10.0
  target_window: 100

# near rl-baselines3-zoo's DQN with 3-step returns and short exploration: solves the 475 rule (bench_cartpole.py)
CartPole-v1:
  envs_per_worker: 4
  t_max: 16
  lr: 0.001
  lr_anneal: false
  optimizer: adam
  hidden:
  - 256
  - 256
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  n_step: 3
  replay_ratio: 8.0
  target_update: 250
  eps_end: 0.01
  eps_fraction: 0.05
  total_steps: 200000
  max_grad_norm: 10.0
