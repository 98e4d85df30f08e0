# pg's presets (vanilla policy gradient (REINFORCE)), read by a3c/config/presets.py.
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

# seeds 21-36 all solved, 35k-173k env steps (median 47k), 0.58-2.56 s (bench_cartpole.py)
CartPole-v1:
  envs_per_worker: 8
  lr: 0.01
  optimizer: adam
  entropy_coef: 0.01
  total_steps: 1000000
