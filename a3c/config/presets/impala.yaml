# impala's presets (IMPALA (V-trace)), read by a3c/config/presets.py.
#
# Keys: `defaults` is the algorithm's measured defaults (--defaults measured), beneath every
# preset, file and flag. Every other key is a preset for the env id it names, or for every env
# of the family it names (a3c envs lists them; `pixel`: every family of 84x84 frames); an
# env's entry sits on its family's, a family's on `pixel`, and all on the a3c-paper settings
# they were measured over. One line above each says what measured it; the experiments behind
# them are in docs/benchmarks/presets.md and the git history.

# as a3c's (bench_defaults.py's untuned suite)
defaults:
  optimizer: adam
  lr: 0.001
  max_grad_norm: 0.5
  norm_reward: true
  pixel_norm: frame

# as a3c's pixel preset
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

# as a3c's Atari preset
atari: &atari
  t_max: 20

# EnvPool's Atari: the same games, so the same preset as atari's
envpool: *atari

# as a2c's Mario preset
mario:
  gamma: 0.9
  env_kwargs:
    actions: RIGHT_ONLY

# solved in 110k-162k env steps, 2.1-2.9 s (seeds 1-5, bench_cartpole.py)
CartPole-v1:
  envs_per_worker: 32
  t_max: 5
  lr: 0.01
  entropy_coef: 0.0
  total_steps: 1000000

# -200 in 40 s, 936k env steps (seed 1, bench_continuous.py)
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
