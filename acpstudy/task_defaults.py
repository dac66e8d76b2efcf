"""The pretrained methods' fine-tuning defaults that differ by task, each measured on that task
(the task's ``TaskSpec`` carries them; ``PipelineConfig`` takes a given value over them)."""

from __future__ import annotations

from .config import GuardConfig

__all__ = ["GUARDS", "OBS_MIN_STD", "RUNNING_OBS_STATS"]

# Floors of the per-dimension std of the demonstration statistics, measured per task (results in
# benchmarks/results/: idp_diagnosis/, finetune_guards/, pusher_diagnosis/): IDP's pole cosines
# have std 3e-4 in the demonstrations, its BC scores 1.0-8.4k at step 0 without, 8.4-9.3k with;
# Pusher's one episode never moves the object (std 0): BC at 0.17 of G_tar without, 0.70 with.
# InvertedPendulum loses all it learned with one (its pole angle, std 0.011).
OBS_MIN_STD = {"InvertedDoublePendulum": 0.1, "Pusher": 0.1}

# Tasks whose pretrained methods fine-tune with running observation statistics instead of the
# demonstrations' frozen ones, measured seed for seed on the default passes' seeds 0-2
# (benchmarks/results/obs_stats/): on HumanoidStandup frozen statistics of the one demonstration
# episode keep every pretrained method from G_tar (AP, PIRL and ACP 0 of 3 each; every frozen run
# there, floored or not, peaks below it); running ones reach: AP on 3 of 3, PIRL 2, ACP 2 with its
# frozen backbone kept on the demonstrations' statistics (1 with it on PPO's; without the residual actor 3).
# Running statistics erase BC's start there within 512 steps, but that start is the untrained
# policy's return. On Pusher, Ant and Humanoid they change no more than the seeds do: frozen stays.
RUNNING_OBS_STATS = frozenset({"HumanoidStandup"})

# Fine-tuning guards of the pretrained methods (AP, PIRL, ACP), measured per task with the
# in-window experts (benchmarks/results/finetune_guards/summary.md; 3 seeds, the first 20k
# fine-tuning steps). Only one guard is used: the actor at 0.03x the critic's learning rate.
# InvertedDoublePendulum: with no guard ACP reaches G_tar on 1 of 3 seeds within 20-30k steps (one
# Adam step takes a 8,746 policy to ~3,000; target_kl, unnormalised advantages or a fixed log-std
# change nothing, freezing the actor for 5 updates only delays the fall on seed 1), with it on 3 of 3; AP
# with no guard ends near 300 on every seed (one touches G_tar at 256 steps first), with it
# reaches on 3 of 3. Hopper: AP with no guard falls to 0.40 of its
# step-0 return (mean curve), with it holds 0.98; ACP holds either way. Elsewhere the guard costs
# more than it saves: Reacher holds better without it (2/3 seeds against 0/3), InvertedPendulum's
# seed 2 reaches at 640 steps instead of 32, CartPole's ACP needs 565k steps with it against 62k
# without (benchmarks/results/discrete/). No guard where none was measured to help.
# Then (2026-12-15, the same 20k-step curves): a warm-up of the actor's rate over 10 updates on top
# keeps InvertedDoublePendulum's ACP mean curve at 0.94 of its step-0 return (0.88 without) with
# the same first steps at G_tar, but drops Hopper's AP to 0.82 (0.98 without): IDP only. On
# Reacher the actor frozen for 5 updates holds ACP at 0.94 (0.88 with none, 0.87 with 0.03x;
# target_kl 0.003 0.91) with the same final returns. Walker2d (its expert landed then): with no
# guard AP falls to 0.66 of its step-0 return on the mean curve, with 0.03x it holds 1.00; ACP
# holds 1.00 either way, on 3 of 3 seeds with 0.03x against 2 of 3.
GUARDS = {
    "InvertedDoublePendulum": GuardConfig(actor_lr_scale=0.03, lr_warmup=10),
    "Hopper": GuardConfig(actor_lr_scale=0.03),
    "Walker2d": GuardConfig(actor_lr_scale=0.03),
    "Reacher": GuardConfig(actor_frozen_updates=5),
}
