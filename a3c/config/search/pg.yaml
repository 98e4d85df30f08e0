# The search space of `a3c tune --algo pg` (see a3c.yaml for the form).
lr: {low: 1.0e-4, high: 3.0e-2, log: true}
entropy_coef: {low: 1.0e-5, high: 0.1, log: true}
gamma: {choices: [0.95, 0.98, 0.99, 0.995, 0.999]}
envs_per_worker: {choices: [1, 2, 4, 8]}
