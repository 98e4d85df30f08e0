# The search space of `a3c tune --algo ppo` (see a3c.yaml for the form); rl-baselines3-zoo's
# PPO sampler's ranges, with our names (t_max: n_steps per env, minibatches: rollout / batch).
lr: {low: 1.0e-5, high: 3.0e-3, log: true}
entropy_coef: {low: 1.0e-8, high: 0.1, log: true}
gamma: {choices: [0.95, 0.98, 0.99, 0.995, 0.999]}
gae_lambda: {choices: [0.8, 0.9, 0.95, 0.98, 1.0]}
t_max: {choices: [16, 32, 64, 128, 256]}
envs_per_worker: {choices: [4, 8, 16]}
epochs: {choices: [1, 4, 10, 20]}
minibatches: {choices: [1, 2, 4, 8]}
clip_coef: {choices: [0.1, 0.2, 0.3]}
max_grad_norm: {choices: [0.5, 1.0, 5.0]}
