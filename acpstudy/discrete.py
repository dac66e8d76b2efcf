"""Discrete action spaces: what changes from the paper's Gaussian actor, and what does not.

The paper is written for continuous actions (a Gaussian actor whose log-std is fixed at -2 in
BC); it says the method "is also applicable to ... discrete action spaces" without trying it.
For a ``gymnasium.spaces.Discrete`` task acpstudy runs the same four pipelines with these
changes, and only these:

* **Actor.** SB3's ``ActorCriticPolicy`` with a categorical head: ``action_net`` maps the actor's
  latent to one logit per action. The residual actor (backbone + head on ``[z, s]``) is the same
  module; only the size of ``action_net``'s output differs.
* **BC** minimises the cross-entropy between the policy's categorical distribution and the
  expert's action (the discrete counterpart of the MSE onto the Gaussian mean), with **label
  smoothing** ``eps`` (``bc.label_smoothing``): the target puts ``1 - eps + eps / K`` on the
  expert's action and ``eps / K`` on each other. That replaces the fixed log-std: in the paper the
  std is not learnt but set, so the BC policy keeps a known amount of exploration noise for
  rollouts and for PPO's first updates. Plain cross-entropy on a deterministic expert drives the
  logits apart without bound (the greedy probability tends to 1, the entropy to 0: nothing left
  for PPO to explore, and the rollouts of ACP become the deterministic policy's); with ``eps``
  the optimum is exactly the smoothed target, a BC policy that takes the expert's action with
  probability ``1 - eps (K - 1) / K`` and is no more certain than that. Measured with ACP, 3 seeds
  (``benchmarks/results/discrete/``): with ``eps = 0`` no Acrobot run got past -159 in 200k
  steps, with 0.1 all reached -100 (the zoo's Acrobot PPO has no entropy bonus); CartPole and
  MountainCar were within seed noise either way.
* **Critic pretraining, the extended step limit, PIRL's freeze and the step accounting** do not
  depend on the action space and are unchanged.
* **Experts** are PPO with the zoo's hyperparameters; their deterministic action is the argmax of
  the logits (:class:`acpstudy.experts.ActorNet` with output ``"argmax"``).
* **The expert window's baseline** ``R_0`` is the better of uniformly random actions and the
  constant middle action ``K // 2`` (Acrobot and MountainCar: no torque / no push; the
  counterpart of the box's centre, zero torques).

Demonstrations store a discrete action as one number per step (its index, as float32, in the
``(n, 1)`` action array of :class:`acpstudy.data.Trajectories`).
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from .errors import TaskError

__all__ = [
    "action_dim",
    "categorical_bc_loss",
    "check_action_space",
    "expert_action_probability",
    "is_discrete",
    "middle_action",
]


def is_discrete(space: spaces.Space) -> bool:  # type: ignore[type-arg]
    """True for a ``Discrete`` action space (one categorical choice per step)."""
    return isinstance(space, spaces.Discrete)


def action_dim(space: spaces.Space) -> int:  # type: ignore[type-arg]
    """Numbers per action in a dataset: 1 (the index) for ``Discrete``, the box's size otherwise.

    (``gymnasium.spaces.flatdim`` counts a ``Discrete(K)`` as K, its one-hot size.)
    """
    return 1 if is_discrete(space) else int(spaces.flatdim(space))


def check_action_space(space: spaces.Space, env_id: str) -> None:  # type: ignore[type-arg]
    """Raise :class:`TaskError` unless the pipelines can act in ``space`` (a Box or a Discrete)."""
    if not isinstance(space, (spaces.Box, spaces.Discrete)):
        raise TaskError(
            f"task {env_id!r} has a {type(space).__name__} action space; acpstudy's pipelines need a "
            "continuous (Box) one (a Gaussian actor, as in the paper) or a Discrete one (a categorical actor)"
        )


def middle_action(space: spaces.Discrete) -> int:
    """The constant action of the window's baseline: the middle index ``start + K // 2``."""
    return int(space.start) + int(space.n) // 2


def _indices(policy: ActorCriticPolicy, actions: th.Tensor) -> th.Tensor:
    space = policy.action_space
    if not isinstance(space, spaces.Discrete):
        raise TypeError(f"a categorical BC loss needs a Discrete action space, got {type(space).__name__}")
    return (actions.reshape(-1).round().long() - int(space.start)).clamp_(0, int(space.n) - 1)


def categorical_bc_loss(
    policy: ActorCriticPolicy, obs: th.Tensor, actions: th.Tensor, *, label_smoothing: float
) -> th.Tensor:
    """Mean cross-entropy of the policy's categorical distribution against the expert's actions,
    the target smoothed by ``label_smoothing`` (see the module doc). ``actions`` are (n, 1) or (n,)
    action values as stored in demonstrations (``start``-based indices)."""
    logits = policy.get_distribution(obs).distribution.logits  # type: ignore[union-attr]
    return th.nn.functional.cross_entropy(logits, _indices(policy, actions), label_smoothing=label_smoothing)


def expert_action_probability(policy: ActorCriticPolicy, obs: th.Tensor, actions: th.Tensor) -> np.ndarray:
    """Per step, the probability the policy gives the expert's action (for reports and tests)."""
    with th.no_grad():
        probs = policy.get_distribution(obs).distribution.probs  # type: ignore[union-attr]
        picked = probs.gather(1, _indices(policy, actions)[:, None]).squeeze(1)
    return np.asarray(picked.cpu().numpy(), dtype=np.float64)
