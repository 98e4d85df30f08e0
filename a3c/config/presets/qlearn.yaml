# qlearn's presets (tabular Q-learning), read by a3c/config/presets.py.
#
# Keys: `defaults` is the algorithm's measured defaults (--defaults measured), beneath every
# preset, file and flag. Every other key is a preset for the env id it names, or for every env
# of the family it names (a3c envs lists them; `pixel`: every family of 84x84 frames); an
# env's entry sits on its family's, a family's on `pixel`, and all on the a3c-paper settings
# they were measured over. One line above each says what measured it; the experiments behind
# them are in docs/benchmarks/presets.md and the git history.

# bench_defaults.py's suite: slippery FrozenLake's window 0.53 in 300k env steps against 0.06 at 7e-4
defaults:
  lr: 0.1

# slippery 4x4 lake: alpha 0.1 annealed, long exploration (tests/learning)
FrozenLake-v1:
  lr: 0.1
  gamma: 0.99
  envs_per_worker: 8
  t_max: 32
  eps_fraction: 0.5
  eps_end: 0.05
  param_interval: 100
  total_steps: 500000
  target_window: 100
