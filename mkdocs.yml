site_name: a3c-zmq
site_description: Asynchronous actor-learner training over ZeroMQ
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
hooks:
  - docs/hooks/reference.py
extra_css:
  - stylesheets/extra.css
exclude_docs: |
  hooks/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Get started:
      - Install and the first run: get-started/index.md
      - The Python API: get-started/python-api.md
      - Your own env: get-started/own-env.md
      - Choosing an algorithm: get-started/choosing.md
  - Concepts:
      - Learner and workers: concepts/architecture.md
      - How it works: concepts/how-it-works.md
      - Runs, checkpoints and resume: concepts/runs.md
      - Action spaces and normalization: concepts/action-spaces.md
  - Algorithms:
      - Overview: algorithms/index.md
      - a3c: algorithms/a3c.md
      - a2c: algorithms/a2c.md
      - ppo: algorithms/ppo.md
      - impala: algorithms/impala.md
      - pg: algorithms/pg.md
      - dqn: algorithms/dqn.md
      - qlearn: algorithms/qlearn.md
  - Envs:
      - Families: envs/index.md
      - CartPole: envs/cartpole.md
      - FrozenLake: envs/frozenlake.md
      - Super Mario Bros.: envs/mario.md
      - Doom: envs/doom.md
      - Market making: envs/trading.md
      - Retro and Sonic: envs/retro.md
      - Continuous control: envs/continuous.md
      - Pong: envs/pong.md
      - MinAtar: envs/minatar.md
  - Guides:
      - Many hosts (ssh, Slurm, Ray): guides/many-hosts.md
      - In a container: guides/container.md
      - A GPU learner: guides/gpu.md
      - Resume, faults and security: guides/faults-security.md
      - Configuration and tuning: guides/tuning.md
      - Watch, record and plot: guides/watch-record-plot.md
      - Export a policy (ONNX, TorchScript): guides/export.md
      - Troubleshooting: guides/troubleshooting.md
  - Reference:
      - Settings: reference/settings.md
      - Process options: reference/options.md
      - Metrics: reference/metrics.md
      - Env families: reference/families.md
      - Commands: reference/cli.md
  - Benchmarks:
      - Results: benchmarks/index.md
      - Presets, what measured them: benchmarks/presets.md
  - Development: development.md
