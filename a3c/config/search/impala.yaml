# The search space of `a3c tune --algo impala` (see a3c.yaml for the form).
lr: {low: 1.0e-4, high: 1.0e-2, log: true}
entropy_coef: {low: 1.0e-5, high: 0.1, log: true}
gamma: {choices: [0.95, 0.98, 0.99, 0.995, 0.999]}
t_max: {choices: [8, 16, 32, 64]}
envs_per_worker: {choices: [4, 8, 16, 32]}
max_grad_norm: {choices: [0.5, 1.0, 5.0, 40.0]}
