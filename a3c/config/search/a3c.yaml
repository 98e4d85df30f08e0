# The search space of `a3c tune --algo a3c` (and a2c's, which reads the same settings):
#   setting: {low: L, high: H[, log: true]}   a float (an int where both bounds are ints)
#   setting: {choices: [...]}                 one of the values
# Ranges as rl-baselines3-zoo's A2C sampler and CleanRL's tuner draw them.
lr: {low: 1.0e-4, high: 3.0e-2, log: true}
entropy_coef: {low: 1.0e-5, high: 0.1, log: true}
gamma: {choices: [0.95, 0.98, 0.99, 0.995, 0.999]}
gae_lambda: {choices: [0.9, 0.95, 0.98, 1.0]}
t_max: {choices: [5, 8, 16, 32]}
envs_per_worker: {choices: [4, 8, 16, 32]}
max_grad_norm: {choices: [0.5, 1.0, 5.0, 40.0]}
