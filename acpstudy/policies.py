"""The actor-critic policies PPO fine-tunes, the residual architecture, and freezing.

Both policies are SB3 ``ActorCriticPolicy`` objects, so pretrained weights drop into SB3's PPO
through its own seam (``get_distribution``, ``predict_values``, ``evaluate_actions``).

Residual architecture (paper, Sec. Residual Model Architecture): the actor is a backbone MLP
``s -> z`` and a decision head MLP ``[z, s] -> latent``, followed by SB3's linear ``action_net``
to the action mean (for a discrete action space: to the logits of a categorical head). BC trains
all of it; during fine-tuning the backbone stays frozen, so the head keeps direct access to the
observation through the residual connection. Where fine-tuning's observation statistics move
on from the demonstrations', the backbone can keep seeing observations normalised as it learned
them (:func:`set_backbone_input`), or the whole actor can, the critic seeing PPO's
(:class:`RenormalisedFlatten` as the actor's own feature extractor, :func:`set_actor_input`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.utils import ConstantSchedule
from torch import nn

from .config import ACTIVATIONS, PPOConfig
from .seeding import torch_seeded

__all__ = [
    "RenormalisedFlatten",
    "ResidualActorCriticPolicy",
    "ResidualMlpExtractor",
    "actor_parameters",
    "backbone_parameters",
    "build_policy",
    "critic_parameters",
    "grouped_optimizer",
    "log_std_parameters",
    "policy_spec",
    "set_actor_input",
    "set_backbone_input",
    "set_trainable",
]


def _mlp(in_dim: int, widths: Iterable[int], activation: type[nn.Module]) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    dim = in_dim
    for width in widths:
        layers += [nn.Linear(dim, width), activation()]
        dim = width
    return nn.Sequential(*layers), dim


class RenormalisedFlatten(FlattenExtractor):
    """SB3's ``FlattenExtractor``, then ``clip(features * scale + shift, -clip, clip)``: the identity
    until :func:`set_actor_input`. As the actor's own extractor (``share_features_extractor=False``)
    it lets the actor see observations normalised with the statistics it learned on while the
    critic's extractor, another instance never set, passes PPO's through."""

    scale: th.Tensor
    shift: th.Tensor
    clip: th.Tensor

    def __init__(self, observation_space: gym.Space[Any]) -> None:
        super().__init__(observation_space)
        self.register_buffer("scale", th.ones(self.features_dim))
        self.register_buffer("shift", th.zeros(self.features_dim))
        self.register_buffer("clip", th.tensor(float("inf")))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.clamp(super().forward(observations) * self.scale + self.shift, -self.clip, self.clip)


class ResidualMlpExtractor(nn.Module):
    """SB3 ``MlpExtractor`` stand-in: residual actor (backbone + head) and a plain MLP critic."""

    backbone_scale: th.Tensor
    backbone_shift: th.Tensor
    backbone_clip: th.Tensor

    def __init__(
        self,
        feature_dim: int,
        *,
        backbone_arch: Iterable[int],
        head_arch: Iterable[int],
        vf_arch: Iterable[int],
        activation_fn: type[nn.Module],
    ) -> None:
        super().__init__()
        self.backbone, backbone_dim = _mlp(feature_dim, backbone_arch, activation_fn)
        # The head sees the backbone's latent and, through the residual connection, the observation.
        self.head, self.latent_dim_pi = _mlp(backbone_dim + feature_dim, head_arch, activation_fn)
        self.value_net, self.latent_dim_vf = _mlp(feature_dim, vf_arch, activation_fn)
        # What the backbone sees: clip(features * scale + shift); the identity until set_backbone_input.
        self.register_buffer("backbone_scale", th.ones(feature_dim))
        self.register_buffer("backbone_shift", th.zeros(feature_dim))
        self.register_buffer("backbone_clip", th.tensor(float("inf")))

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        # weights saved before these buffers existed leave them as they are (the identity, when fresh)
        for name in ("backbone_scale", "backbone_shift", "backbone_clip"):
            state_dict.setdefault(prefix + name, getattr(self, name).clone())
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        seen = th.clamp(features * self.backbone_scale + self.backbone_shift, -self.backbone_clip, self.backbone_clip)
        latent: th.Tensor = self.head(th.cat([self.backbone(seen), features], dim=-1))
        return latent

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        latent: th.Tensor = self.value_net(features)
        return latent


class ResidualActorCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose actor is backbone + residual head (``head_arch`` hidden layers).

    ``net_arch["pi"]`` sizes the backbone and ``net_arch["vf"]`` the critic, as in SB3.
    """

    def __init__(self, *args: Any, head_arch: Iterable[int] = (64,), **kwargs: Any) -> None:
        self.head_arch = tuple(int(w) for w in head_arch)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        net_arch = self.net_arch if isinstance(self.net_arch, dict) else {"pi": self.net_arch, "vf": self.net_arch}
        self.mlp_extractor = ResidualMlpExtractor(  # type: ignore[assignment]
            self.features_dim,
            backbone_arch=net_arch.get("pi", []),
            head_arch=self.head_arch,
            vf_arch=net_arch.get("vf", []),
            activation_fn=self.activation_fn,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["head_arch"] = self.head_arch
        return data


def policy_spec(
    ppo: PPOConfig, *, pretrained: bool, residual: bool, log_std: float, head_arch: tuple[int, ...] | None = None,
    fixed_actor_input: bool = False,
) -> tuple[type[ActorCriticPolicy], dict[str, Any]]:
    """The policy class and ``policy_kwargs`` one method fine-tunes.

    NP keeps the zoo's network exactly. Pretrained methods use ReLU MLPs of the zoo's sizes (the
    paper: "feedforward networks with ReLU activations ... sized as the zoo's defaults") and
    start from the BC log-std (``e^-2``; a categorical policy has none and ignores it); the
    residual head defaults to one layer as wide as the backbone's last. ``fixed_actor_input``: the
    actor gets a feature extractor of its own, :class:`RenormalisedFlatten`.
    """
    kwargs = ppo.policy_kwargs()
    if not pretrained:
        return ActorCriticPolicy, kwargs
    kwargs["activation_fn"] = ACTIVATIONS["relu"]
    kwargs["log_std_init"] = log_std
    if fixed_actor_input:
        kwargs.update(features_extractor_class=RenormalisedFlatten, share_features_extractor=False)
    if not residual:
        return ActorCriticPolicy, kwargs
    kwargs["head_arch"] = tuple(head_arch) if head_arch is not None else (ppo.net_pi[-1],)
    return ResidualActorCriticPolicy, kwargs


def build_policy(
    policy_class: type[ActorCriticPolicy],
    policy_kwargs: dict[str, Any],
    observation_space: gym.Space[Any],
    action_space: gym.Space[Any],
    *,
    seed: int,
) -> ActorCriticPolicy:
    """A fresh policy on the CPU with weights drawn from ``seed``."""
    with torch_seeded(seed):  # SB3 draws the initial weights from torch's global generator
        # the learning-rate schedule is PPO's to set; building the policy needs one
        return policy_class(observation_space, action_space, ConstantSchedule(0.0), **policy_kwargs).to("cpu")


def actor_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """Everything that shapes the action mean: actor MLP (backbone + head) and ``action_net``.

    ``log_std`` is separate (see :func:`set_trainable`); the feature extractor of an
    ``MlpPolicy`` (``Flatten``) has no parameters.
    """
    ex = policy.mlp_extractor
    if isinstance(ex, ResidualMlpExtractor):
        nets: list[nn.Module] = [ex.backbone, ex.head]
    else:
        nets = [ex.policy_net]
    return [p for net in [*nets, policy.action_net, policy.pi_features_extractor] for p in net.parameters()]


def backbone_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """The residual actor's backbone (empty for a plain MLP actor)."""
    ex = policy.mlp_extractor
    return list(ex.backbone.parameters()) if isinstance(ex, ResidualMlpExtractor) else []


def _copy_input(buffers: tuple[th.Tensor, th.Tensor, th.Tensor], scale: np.ndarray, shift: np.ndarray,
                clip: float) -> None:
    """Write ``scale, shift, clip`` into the (scale, shift, clip) buffers of a renormalised input."""
    scale_t, shift_t, clip_t = buffers
    scale_t.copy_(th.as_tensor(scale, dtype=th.float32))
    shift_t.copy_(th.as_tensor(shift, dtype=th.float32))
    clip_t.fill_(float(clip))


def set_backbone_input(policy: ActorCriticPolicy, scale: np.ndarray, shift: np.ndarray, clip: float) -> None:
    """Have the residual actor's backbone see ``clip(features * scale + shift, -clip, clip)``: with
    :func:`acpstudy.normalization.renormalisation`, observations normalised with the statistics it
    learned on while PPO's run. Nothing for a plain MLP actor."""
    ex = policy.mlp_extractor
    if isinstance(ex, ResidualMlpExtractor):
        _copy_input((ex.backbone_scale, ex.backbone_shift, ex.backbone_clip), scale, shift, clip)


def set_actor_input(policy: ActorCriticPolicy, scale: np.ndarray, shift: np.ndarray, clip: float) -> None:
    """Have the whole actor see ``clip(features * scale + shift, -clip, clip)`` (see
    :func:`set_backbone_input`); nothing for a policy built without ``fixed_actor_input``."""
    ex = policy.pi_features_extractor
    if isinstance(ex, RenormalisedFlatten):
        _copy_input((ex.scale, ex.shift, ex.clip), scale, shift, clip)


def critic_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    ex = policy.mlp_extractor
    nets = [ex.value_net, policy.value_net, policy.vf_features_extractor]
    return [p for net in nets for p in net.parameters()]


def log_std_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """The Gaussian ``log_std`` (a one-element list), or nothing for a categorical policy, whose
    action distribution is the logits of ``action_net`` alone."""
    log_std = getattr(policy, "log_std", None)
    return [log_std] if isinstance(log_std, nn.Parameter) else []


def grouped_optimizer(policy: ActorCriticPolicy) -> th.optim.Optimizer:
    """The policy's optimizer, of the class and keyword arguments SB3 built it with, with two
    parameter groups: ``"actor"`` (what shapes the action distribution: actor MLP, ``action_net``,
    ``log_std``) and ``"critic"`` (everything else), so that their learning rates can differ.

    Adam keeps its statistics per parameter, so with equal rates this optimizer steps exactly
    as SB3's single-group one.
    """
    actor = [*actor_parameters(policy), *log_std_parameters(policy)]
    ids = {id(p) for p in actor}
    rest = [p for p in policy.parameters() if id(p) not in ids]
    lr = policy.optimizer.param_groups[0]["lr"]
    groups = [{"params": actor, "name": "actor"}, {"params": rest, "name": "critic"}]
    return policy.optimizer_class(groups, lr=lr, **policy.optimizer_kwargs)  # type: ignore[call-arg]


def set_trainable(params: Iterable[nn.Parameter], trainable: bool) -> None:
    """Freeze (``False``) or unfreeze parameters.

    A frozen parameter gets no gradient, and torch's Adam skips parameters whose ``grad`` is
    None, so it stays bit-identical through PPO's updates (clipping by ``max_grad_norm`` ignores
    it too).
    """
    for p in params:
        p.requires_grad_(trainable)
        if not trainable:
            p.grad = None
