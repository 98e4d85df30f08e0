"""Per-env, per-algorithm hyperparameter presets, as rl-baselines3-zoo keeps them.

A preset sits between the defaults and the user's own settings: dataclass defaults < the
algorithm's measured defaults (``a3c.algorithms``; ``--defaults a3c-paper`` instead keeps the
dataclass defaults, the A3C paper's) < preset for (--env, --algo) < --config file < flags.
``--no-preset`` skips it. Presets are for speed, the defaults for correctness. A preset
records what was measured to work best for one env and algorithm with ``launch
--workers 2`` on 2 cores (scripts/bench_cartpole.py). Where no preset names the env, its
family's record (``envs.families``) may hold one; for families of 84x84 pixel frames it sits
on top of the pixel preset of the algorithm here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

_PENDULUM_AC = {"envs_per_worker": 16, "t_max": 8, "gamma": 0.9, "gae_lambda": 0.95,
                "entropy_coef": 0.0, "max_grad_norm": 0.5, "shared_encoder": False,
                "optimizer": "adam", "lr": 1e-3, "lr_anneal": False, "norm_reward": True,
                "total_steps": 3_000_000}


def paper_settings() -> dict[str, Any]:
    """The dataclass defaults (the A3C paper's optimizer: RMSProp shared by the workers, alpha
    0.99, eps 0.1 inside the square root, lr 7e-4 annealed to 0, clipping at 40; the rest as
    in every version before 2026-12-16) of every setting that some algorithm's measured
    defaults change. ``--defaults a3c-paper`` puts them beneath everything, and every preset
    carries them beneath its own values, since presets were measured over them."""
    from a3c.algorithms import ALGORITHMS
    from a3c.settings import SETTINGS

    names = sorted({k for a in ALGORITHMS.values() for k in a.defaults})
    return {k: SETTINGS[k].default for k in names}


PRESETS: dict[tuple[str, str], dict[str, Any]] = {
    # 32 envs per worker and short rollouts keep both cores busy; the paper's RMSProp (alpha
    # 0.99, eps 0.1) with a larger step suits the per-sample mean loss. A step of 2e-2 against
    # 1e-2: the median env steps to solve 119k-142k against 156k-200k (a3c, three runs of 5-7
    # seeds) and 118k against 204k (a2c, 7 seeds). The entropy bonus of 0.01 (the defaults'):
    # without it, 2 of 116 a3c --lstm runs to 195 here (and one in CI) went deterministic (a
    # return of 9-10) and stayed there for their 1.5M steps; with it, 86 of 86 solved (median 102k
    # against 116k-120k steps), and to 475 it costs nothing measurable (median of 8 seeds:
    # a3c 144k against 140k steps, a2c 123k against 120k). Tried on 2026-12-20 against this
    # preset (a3c, seeds 1-8 each, median env steps to 475): 153k; --gae-lambda 0.95 147k;
    # --no-shared-encoder 162k; --lr 4e-2 139k but one seed unsolved in 1M; Adam 3e-3 221k,
    # 1e-3 693k; --norm-reward solved none in 1M. None solved faster beyond the seeds' spread.
    ("CartPole-v1", "a3c"): {"envs_per_worker": 32, "t_max": 5, "lr": 2e-2,
                             "entropy_coef": 0.01, "total_steps": 1_000_000},
    ("CartPole-v1", "a2c"): {"envs_per_worker": 32, "t_max": 5, "lr": 2e-2,
                             "entropy_coef": 0.01, "total_steps": 1_000_000},
    # IMPALA with A3C's settings: solved in 110k-162k env steps, 2.1-2.9 s (seeds 1-5). No
    # entropy bonus: on 2026-12-19 seeds 1-24 all solved without it (median 135k env steps)
    # and with 0.01 (132k), and 60 of 60 --lstm runs to 195 solved without it (median 91k,
    # at most 121k): the collapse A3C's preset showed (2 of 116) was not seen here.
    ("CartPole-v1", "impala"): {"envs_per_worker": 32, "t_max": 5, "lr": 1e-2,
                                "entropy_coef": 0.0, "total_steps": 1_000_000},
    # REINFORCE as the seed's chapter 2 trains it, with Adam at 1e-2 (as Spinning Up's VPG on
    # CartPole): one gradient per 8 whole episodes per worker, solved in 37k-79k env steps,
    # 0.8-1.5 s (seeds 1-7). With --baseline, also --no-shared-encoder: a value head regressed
    # on returns of up to 100 beside the policy on one encoder slowed it 4-5 times. An entropy
    # bonus of 0.01: without it, one CI run's policy went near-deterministic (entropy 0.13)
    # within 137k steps and stayed below 400 for its 1M; with it, seeds 21-36 all solved, in
    # 35k-173k env steps (median 47k), 0.58-2.56 s.
    ("CartPole-v1", "pg"): {"envs_per_worker": 8, "lr": 1e-2, "optimizer": "adam",
                            "entropy_coef": 0.01, "total_steps": 1_000_000},
    # rl-baselines3-zoo's PPO for CartPole-v1 (8 envs, 32 steps, 20 epochs over one batch of
    # 256, lambda 0.8, gamma 0.98, lr 1e-3 annealed), split over two workers, with its 0.5
    # gradient clipping and, as SB3's MlpPolicy, separate policy and value networks. Rollouts
    # one version old are used (--async, lag 1), so workers collect while the learner learns:
    # 0.66 of SB3's time to solve, against 0.77 synchronously (--no-async), same env steps.
    ("CartPole-v1", "ppo"): {"envs_per_worker": 4, "t_max": 32, "epochs": 20, "minibatches": 1,
                             "gae_lambda": 0.8, "gamma": 0.98, "lr": 1e-3, "optimizer": "adam",
                             "entropy_coef": 0.0, "max_grad_norm": 0.5, "total_steps": 100_000,
                             "shared_encoder": False, "asynchronous": True,
                             "max_policy_lag": 1},
    # Near rl-baselines3-zoo's DQN for CartPole-v1 (batch 64, 1e5 buffer, 1000 learning starts,
    # net [256, 256], Adam, gradient clipping 10). The zoo's own settings (lr 2.3e-3, 32 samples
    # per env step, epsilon 0.04 after 16% of 5e4 steps) never met the 475 rule here, nor in
    # SB3 itself within its 5e4 steps; 3-step returns, lr 1e-3, 8 samples per env step, a target
    # synced every 250 learner steps and a short exploration phase (5% of 2e5 steps, to 0.01) did.
    ("CartPole-v1", "dqn"): {"envs_per_worker": 4, "t_max": 16, "lr": 1e-3, "lr_anneal": False,
                             "optimizer": "adam", "hidden": [256, 256], "batch_size": 64,
                             "buffer_size": 100_000, "learning_starts": 1000, "n_step": 3,
                             "replay_ratio": 8.0, "target_update": 250, "eps_end": 0.01,
                             "eps_fraction": 0.05, "total_steps": 200_000,
                             "max_grad_norm": 10.0},
    # Tabular Q-learning on the slippery 4x4 lake: alpha 0.1 annealed to 0, long exploration.
    ("FrozenLake-v1", "qlearn"): {"lr": 0.1, "gamma": 0.99, "envs_per_worker": 8, "t_max": 32,
                                  "eps_fraction": 0.5, "eps_end": 0.05, "param_interval": 100,
                                  "total_steps": 500_000, "target_window": 100},
    # Pendulum-v1 (continuous torque): rl-baselines3-zoo's PPO (4 envs x 1024 steps, 10
    # epochs of minibatches of 64, lambda 0.95, gamma 0.9, lr 1e-3, no entropy bonus; SB3's
    # separate policy and value networks and 0.5 clipping) without its gSDE: -200 in 53k-61k
    # env steps, 12-13 s (seeds 1-2).
    ("Pendulum-v1", "ppo"): {"envs_per_worker": 2, "t_max": 1024, "minibatches": 64,
                             "epochs": 10, "gae_lambda": 0.95, "gamma": 0.9, "lr": 1e-3,
                             "lr_anneal": False, "optimizer": "adam", "entropy_coef": 0.0,
                             "max_grad_norm": 0.5, "shared_encoder": False,
                             "total_steps": 200_000},
    # A3C and A2C on Pendulum with the zoo A2C's gamma 0.9, lambda, clipping and no entropy
    # bonus, Adam at 1e-3 and rewards scaled by the return's running std: -200 in 14-17 s
    # (a3c, 600k-740k env steps) and 25-26 s (a2c, 845k-896k), seeds 1-3; IMPALA with them: 40 s
    # (936k, seed 1). In scripts/bench_continuous.py, seed 1: a3c 23.2 s, a2c 37.5 s.
    ("Pendulum-v1", "a3c"): _PENDULUM_AC,
    ("Pendulum-v1", "a2c"): _PENDULUM_AC,
    ("Pendulum-v1", "impala"): _PENDULUM_AC,
    # LunarLanderContinuous-v3: the zoo's PPO (16 envs x 1024 steps, 4 epochs of minibatches of
    # 64, lambda 0.98, gamma 0.999; SB3's lr 3e-4 and 0.5 clipping) without its entropy bonus
    # of 0.01, which held the policy's std at 1.0 (greedy evaluation 264 +/- 24 at 1M env
    # steps, 150 s, against the zoo's 271 +/- 32; sampled evaluations are lower, so the final
    # one plays the most likely actions, as the zoo's figure does)
    ("LunarLanderContinuous-v3", "ppo"): {
        "envs_per_worker": 8, "t_max": 1024, "minibatches": 256, "epochs": 4,
        "gae_lambda": 0.98, "gamma": 0.999, "lr": 3e-4, "lr_anneal": False,
        "optimizer": "adam", "entropy_coef": 0.0, "max_grad_norm": 0.5,
        "shared_encoder": False, "eval_greedy": True, "total_steps": 1_000_000},
    # HalfCheetah-v5: the zoo's tuned PPO for HalfCheetah-v4 (VecNormalize, log-std -2, ReLU
    # [256, 256] policy and value networks, gamma 0.98, lambda 0.92, clip 0.1, value 0.58,
    # clipping 0.8, entropy 4e-4) with 4 times its samples per update (2 envs per worker x 256
    # steps) in 8 minibatches of 128 over 10 epochs, lr 8e-5 for its 2.06e-5: a quarter of
    # its gradient steps per sample, each on a batch twice as large. 1M env steps (seed 1):
    # last 20 episodes 4,308 and 4,885 in two runs, 364-425 s of training; SB3 with the zoo's
    # settings in the same benchmark run: 5,541 in 1,353 s. 16 epochs: 4,890 in 548 s.
    ("HalfCheetah-v5", "ppo"): {
        "norm_obs": True, "norm_reward": True, "envs_per_worker": 2, "t_max": 256,
        "minibatches": 8, "epochs": 10, "gamma": 0.98, "lr": 8e-5, "lr_anneal": False,
        "entropy_coef": 0.000401762, "clip_coef": 0.1, "gae_lambda": 0.92,
        "max_grad_norm": 0.8, "value_coef": 0.58096, "log_std_init": -2.0,
        "activation": "relu", "hidden": [256, 256], "shared_encoder": False,
        "optimizer": "adam", "total_steps": 1_000_000},
}

# Pixels (the families whose records say ``pixel``): the A3C paper's CNN with an LSTM(256) core
# for the actor-critics; the Nature CNN on 4 stacked frames for DQN. RMSProp as OpenAI's A2C
# uses it on Atari (eps 1e-5: with the per-sample mean loss the paper's eps 0.1 inside the
# square root shrinks the small CNN gradients to nothing).
_RMS = {"lr": 7e-4, "rms_eps": 1e-5, "max_grad_norm": 0.5, "entropy_coef": 0.01}
_PIXEL = {**_RMS, "lstm": True, "lstm_size": 256, "envs_per_worker": 16, "pixel_norm": "frame",
          "total_steps": 10_000_000, "target_window": 10}
# Each frame standardized for every pixel actor-critic, and eps outside the square root (as
# torch's RMSprop, which pytorch-a2c uses on Atari): on a 2x2 dot that decides the reward
# (tests/dot_env.py), 1/255 scaling with eps inside never found the dot in 90 s of A3C, and
# in a supervised check on Pong-like frames had not learned it after 400 steps where frame
# standardization with eps outside had after 100. t_max 5 over 16 envs: baselines' A2C
# batch of 80, four times the updates of 20-step rollouts.
_PIXEL_AC = {**_PIXEL, "rms_eps_inside": False, "t_max": 5}
# PPO: CleanRL's Atari settings (Adam 2.5e-4, 128-step rollouts, 4 epochs of 4 minibatches,
# clip 0.1) on the same CNN-LSTM. Before frame standardization moved into _PIXEL, PPO's preset
# lacked it and scaled by 1/255: on Mario 1-1 it never learned the level in 60 minutes (the
# flag in 0.0-0.4% of each 10 minutes' episodes); standardized, the flag in 55% of 20
# evaluation episodes after 60 minutes and in 63-73% of its last 20 minutes' training
# episodes. ViZDoom Basic, 5 minutes: an evaluation of 67 against -95 (random play -108).
_PIXEL_PPO = {**_PIXEL, "t_max": 128, "epochs": 4, "minibatches": 4, "lr": 2.5e-4,
              "optimizer": "adam", "clip_coef": 0.1, "max_grad_norm": 0.5, "gae_lambda": 0.95}
_PIXEL_DQN = {"env_kwargs": {"frame_stack": 4}, "cnn": "nature", "envs_per_worker": 4,
              "t_max": 16, "lr": 1e-4, "lr_anneal": False, "optimizer": "adam",
              "batch_size": 32, "buffer_size": 100_000, "learning_starts": 10_000,
              "replay_ratio": 8.0, "target_update": 1000, "eps_end": 0.01,
              "eps_fraction": 0.1, "n_step": 3, "max_grad_norm": 10.0,
              "total_steps": 10_000_000, "target_window": 10}
PIXEL_PRESETS: dict[str, dict[str, Any]] = {
    "a3c": _PIXEL_AC, "a2c": _PIXEL_AC, "impala": _PIXEL_AC, "ppo": _PIXEL_PPO,
    "dqn": _PIXEL_DQN,
}


def _copy(values: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
            for k, v in values.items()}


def defaults_for(algo: str, name: str) -> tuple[dict[str, Any], str]:
    """The defaults layer beneath presets, files and flags, and its label: the algorithm's
    measured defaults (``--defaults measured``) or the A3C paper's (``a3c-paper``)."""
    from a3c.algorithms import algorithm

    if name == "a3c-paper":
        return paper_settings(), "defaults a3c-paper"
    values = algorithm(algo).defaults
    return (_copy(values), f"defaults {algo}") if values else ({}, "")


def preset_for(env: str, algo: str) -> tuple[dict[str, Any], str]:
    """The preset settings for ``env`` and ``algo`` and where they come from ('' and {}: none).

    An env's own preset wins; else its family's, on top of the pixel preset for pixel
    families. Every preset was measured over the a3c-paper settings and carries them
    beneath its own, so a preset does what it was measured to do whatever the defaults."""
    from envs import family

    if (env, algo) in PRESETS:
        return {**paper_settings(), **_copy(PRESETS[(env, algo)])}, f"preset {env}/{algo}"
    fam = family(env)
    base = PIXEL_PRESETS.get(algo, {}) if fam.pixel else {}
    own = fam.presets.get(algo, {})
    if not base and not own:
        return {}, ""
    return {**paper_settings(), **_copy({**base, **own})}, f"preset {fam.name}/{algo}"
