# a3c's presets (asynchronous advantage actor-critic), read by a3c/config/presets.py.
#
# Keys: `defaults` is the algorithm's measured defaults (--defaults measured), beneath every
# preset, file and flag; `defaults/vector` sits on it for a run whose model is an MLP on
# vector observations (ppo.yaml has the other kinds). Every other key is a preset for the env
# id it names, or for every env of the family it names (a3c envs lists them; `pixel`: every
# family of 84x84 frames); an env's entry sits on its family's, a family's on `pixel`, and all
# on the a3c-paper settings they were measured over. One line above each says what measured
# it; the experiments behind them are in docs/benchmarks/presets.md and the git history.

# bench_defaults.py's untuned suite: CartPole solved in 122k-140k env steps, where the paper's RMSProp solved none of it
defaults:
  optimizer: adam
  lr: 0.001
  max_grad_norm: 0.5
  norm_reward: true
  pixel_norm: frame

# An MLP on vectors, observations normalized: LunarLander-v3 213.5-224.8 greedy at 3M (seeds 1-3; `defaults` alone -40.7), MountainCarContinuous solved 2 of 3 (none)
defaults/vector:
  norm_obs: true

# the pixel dot (tests/dot_env.py) found with frame standardization, never with 1/255 in 90 s
pixel:
  lr: 0.0007
  rms_eps: 1.0e-05
  max_grad_norm: 0.5
  entropy_coef: 0.01
  lstm: true
  lstm_size: 256
  envs_per_worker: 16
  pixel_norm: frame
  total_steps: 10000000
  target_window: 10
  rms_eps_inside: false
  t_max: 5

# Pong +18 in 6.5-8.4 min on 2 cores (seeds 1-3, bench_pong.py); 5-step rollouts 8.2 to 25+ min
atari: &atari
  t_max: 20

# EnvPool's Atari: the same games, so the same preset as atari's
envpool: *atari

# Breakout's training return after 2M env steps 23.0 at lr 5e-3 against 4.8 at 7e-4 (seed 1)
minatar:
  lr: 0.005
  rms_eps: 1.0e-05
  max_grad_norm: 0.5
  entropy_coef: 0.01
  envs_per_worker: 16
  t_max: 5
  total_steps: 10000000

# A2C 1-1, seed 1, 60 min: the flag in 85% of 20 evaluation episodes against 20% with SIMPLE_MOVEMENT and 0.99
mario:
  gamma: 0.9
  env_kwargs:
    actions: RIGHT_ONLY

# median env steps to 475 (5-7 seeds): 119k-142k at lr 2e-2 against 156k-200k at 1e-2 (bench_cartpole.py)
CartPole-v1:
  envs_per_worker: 32
  t_max: 5
  lr: 0.02
  entropy_coef: 0.01
  total_steps: 1000000

# -200 in 14-17 s, 600k-740k env steps (seeds 1-3, bench_continuous.py)
Pendulum-v1:
  envs_per_worker: 16
  t_max: 8
  gamma: 0.9
  gae_lambda: 0.95
  entropy_coef: 0.0
  max_grad_norm: 0.5
  shared_encoder: false
  optimizer: adam
  lr: 0.001
  lr_anneal: false
  norm_reward: true
  total_steps: 3000000
