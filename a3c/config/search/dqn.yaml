# The search space of `a3c tune --algo dqn` (see a3c.yaml for the form); rl-baselines3-zoo's
# DQN sampler's ranges.
lr: {low: 1.0e-5, high: 1.0e-2, log: true}
gamma: {choices: [0.95, 0.98, 0.99, 0.995, 0.999]}
batch_size: {choices: [32, 64, 128, 256]}
target_update: {choices: [100, 250, 1000, 5000]}
n_step: {choices: [1, 3, 5]}
eps_fraction: {low: 0.02, high: 0.5}
eps_end: {low: 0.0, high: 0.2}
replay_ratio: {choices: [1.0, 2.0, 4.0, 8.0]}
