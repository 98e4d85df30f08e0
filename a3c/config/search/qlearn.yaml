# The search space of `a3c tune --algo qlearn` (see a3c.yaml for the form).
lr: {low: 0.01, high: 0.9, log: true}
gamma: {choices: [0.9, 0.95, 0.99, 0.999]}
eps_fraction: {low: 0.05, high: 0.8}
eps_end: {low: 0.0, high: 0.2}
