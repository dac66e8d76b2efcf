"""The deterministic actor of an expert, as plain arrays: what demonstrations need, nothing more.

An expert is only ever asked for its deterministic action. Whatever trained it (SB3's PPO, SAC,
TD3, sb3-contrib's TQC, or SBX's JAX versions of the off-policy three), that action is an MLP of
the (normalised, flattened) observation followed by a fixed output map: the Gaussian mean clipped
to the action box (PPO), or ``tanh`` and a rescale to the box (SAC, TQC, TD3). :class:`ActorNet`
holds exactly that — the layers, the output map and the observation normalisation — as NumPy
arrays in one ``.npz`` file of a few hundred KB: no critics, optimiser states or replay buffers,
and no dependence on the library or backend that trained it.

``tests/test_expert_actor.py`` checks, for every algorithm and backend, that the extracted actor
gives the library's own ``predict(obs, deterministic=True)`` actions.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from ..errors import ExpertError

__all__ = ["ActorNet", "actor_from_model"]

_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "leaky_relu": lambda x: np.where(x > 0, x, 0.01 * x),
    "identity": lambda x: x,
}
#: How the last layer's output becomes an action: clipped to the box (a Gaussian mean),
#: squashed by tanh and rescaled to the box (SAC, TQC, TD3), or the index of the largest logit
#: (a categorical PPO actor of a Discrete task; ``low`` then holds the space's ``start``, once
#: per logit).
_OUTPUTS = ("clip", "tanh", "argmax")
_FORMAT = "acpstudy-actor-1"


@dataclass(frozen=True)
class ActorNet:
    """``a = out(W_n act(... act(W_0 norm(flatten(obs)) + b_0) ...) + b_n)``, all in NumPy.

    ``obs_keys`` names the dict keys in the order they are concatenated (empty: a flat
    observation); ``obs_mean``/``obs_var`` (per key for dict observations, concatenated in the
    same order) and ``clip_obs`` are the ``VecNormalize`` statistics the actor was trained under
    (``None``: no normalisation).
    """

    weights: tuple[np.ndarray, ...]  #: (in, out) matrices
    biases: tuple[np.ndarray, ...]
    activation: str
    output: str  #: "clip" or "tanh"
    low: np.ndarray
    high: np.ndarray
    obs_keys: tuple[str, ...] = ()
    obs_mean: np.ndarray | None = None
    obs_var: np.ndarray | None = None
    clip_obs: float = 10.0
    epsilon: float = 1e-8

    def __post_init__(self) -> None:
        if self.activation not in _ACTIVATIONS:
            raise ExpertError(f"unknown actor activation {self.activation!r}")
        if self.output not in _OUTPUTS:
            raise ExpertError(f"unknown actor output {self.output!r}")
        if not self.weights or len(self.weights) != len(self.biases):
            raise ExpertError("an actor needs as many bias vectors as weight matrices, at least one")
        for w, b in zip(self.weights[1:], self.weights[:-1]):
            if w.shape[0] != b.shape[1]:
                raise ExpertError(f"actor layers do not chain: {b.shape} then {w.shape}")
        if self.weights[-1].shape[1] != self.low.size:
            raise ExpertError(f"actor output {self.weights[-1].shape[1]} does not fit an action of {self.low.size}")

    @property
    def obs_dim(self) -> int:
        return int(self.weights[0].shape[0])

    @property
    def n_params(self) -> int:
        return int(sum(w.size + b.size for w, b in zip(self.weights, self.biases)))

    def flatten(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """A batch of observations as one (n, obs_dim) array, in the training order of keys."""
        if isinstance(obs, dict):
            if not self.obs_keys:
                raise ExpertError("this actor takes flat observations, got a dict")
            parts = [np.asarray(obs[k], dtype=np.float64) for k in self.obs_keys]
            n = parts[0].shape[0]
            x = np.concatenate([p.reshape(n, -1) for p in parts], axis=1)
        else:
            x = np.asarray(obs, dtype=np.float64)
            x = x.reshape(x.shape[0], -1) if x.ndim > 1 else x.reshape(1, -1)
        if x.shape[1] != self.obs_dim:
            raise ExpertError(f"the actor takes observations of {self.obs_dim} numbers, got {x.shape[1]}")
        return x

    def __call__(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """Deterministic actions (n, *action_shape) for a batch of raw observations ((n,) integer
        indices for a Discrete task)."""
        x = self.flatten(obs)
        if self.obs_mean is not None and self.obs_var is not None:
            x = np.clip((x - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon), -self.clip_obs, self.clip_obs)
        act = _ACTIVATIONS[self.activation]
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            x = act(x @ w + b)
        x = x @ self.weights[-1] + self.biases[-1]
        if self.output == "argmax":  # a Discrete action: (n,) integer indices
            return np.asarray(np.argmax(x, axis=1) + self.low[0], dtype=np.int64)
        if self.output == "tanh":
            x = self.low + 0.5 * (np.clip(np.tanh(x), -1.0, 1.0) + 1.0) * (self.high - self.low)
        else:
            x = np.clip(x, self.low, self.high)
        actions: np.ndarray = x.astype(np.float32).reshape(x.shape[0], *self.low.shape)
        return actions

    # -- files ----------------------------------------------------------------------------

    def to_bytes(self) -> bytes:
        arrays: dict[str, np.ndarray] = {"low": self.low, "high": self.high}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            arrays[f"w{i}"], arrays[f"b{i}"] = w.astype(np.float32), b.astype(np.float32)
        if self.obs_mean is not None and self.obs_var is not None:
            arrays["obs_mean"], arrays["obs_var"] = self.obs_mean, self.obs_var
        header = {
            "format": _FORMAT,
            "layers": len(self.weights),
            "activation": self.activation,
            "output": self.output,
            "obs_keys": list(self.obs_keys),
            "clip_obs": self.clip_obs,
            "epsilon": self.epsilon,
        }
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
        return buf.getvalue()

    def save(self, path: str | Path) -> str:
        """Write the actor to ``path`` (an ``.npz``); returns the file's sha256."""
        data = self.to_bytes()
        Path(path).write_bytes(data)
        return hashlib.sha256(data).hexdigest()

    @classmethod
    def load(cls, path: str | Path) -> ActorNet:
        """Read an actor file; a damaged or foreign file is an :class:`ExpertError`."""
        try:
            with np.load(path, allow_pickle=False) as f:
                header = json.loads(bytes(f["header"]).decode())
                if header.get("format") != _FORMAT:
                    raise ExpertError(f"{str(path)!r} is not an acpstudy actor file (format {header.get('format')!r})")
                n = int(header["layers"])
                return cls(
                    weights=tuple(f[f"w{i}"] for i in range(n)),
                    biases=tuple(f[f"b{i}"] for i in range(n)),
                    activation=header["activation"],
                    output=header["output"],
                    low=f["low"],
                    high=f["high"],
                    obs_keys=tuple(header["obs_keys"]),
                    obs_mean=f.get("obs_mean", None),
                    obs_var=f.get("obs_var", None),
                    clip_obs=float(header["clip_obs"]),
                    epsilon=float(header["epsilon"]),
                )
        except ExpertError:
            raise
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
            raise ExpertError(f"cannot read actor file {str(path)!r}: {type(exc).__name__}: {exc}") from None


# -- extraction ------------------------------------------------------------------------------


def actor_from_model(model: Any, vec_normalize: Any = None) -> ActorNet:
    """The deterministic actor of an SB3, sb3-contrib or SBX model, with its normalisation."""
    space = model.action_space
    if isinstance(space, spaces.Discrete):
        low = np.full(int(space.n), float(space.start))
        high = np.full(int(space.n), float(space.start + space.n - 1))
    elif isinstance(space, spaces.Box):
        low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    else:
        raise ExpertError(f"experts need a Box or Discrete action space, got {type(space).__name__}")
    obs_space = model.observation_space
    keys = tuple(obs_space.spaces) if isinstance(obs_space, spaces.Dict) else ()
    if type(model).__module__.startswith("sbx"):
        weights, biases, activation, output = _from_sbx(model)
    else:
        weights, biases, activation, output = _from_torch(model)
    mean = var = None
    clip_obs, eps = 10.0, 1e-8
    if vec_normalize is not None and vec_normalize.norm_obs:
        mean, var = _obs_moments(vec_normalize, obs_space, keys)
        clip_obs, eps = float(vec_normalize.clip_obs), float(vec_normalize.epsilon)
    return ActorNet(
        weights=tuple(weights),
        biases=tuple(biases),
        activation=activation,
        output=output,
        low=low,
        high=high,
        obs_keys=keys,
        obs_mean=mean,
        obs_var=var,
        clip_obs=clip_obs,
        epsilon=eps,
    )


def _obs_moments(vn: Any, obs_space: spaces.Space[Any], keys: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    if not keys:
        return np.asarray(vn.obs_rms.mean, dtype=np.float64).ravel(), np.asarray(vn.obs_rms.var, np.float64).ravel()
    means, variances = [], []
    normed = set(vn.norm_obs_keys or keys)
    for k in keys:
        size = int(np.prod(obs_space.spaces[k].shape))  # type: ignore[attr-defined]
        if k in normed:
            means.append(np.asarray(vn.obs_rms[k].mean, np.float64).ravel())
            variances.append(np.asarray(vn.obs_rms[k].var, np.float64).ravel())
        else:  # a key VecNormalize leaves alone: identity (mean 0, var 1 - eps), never clipped in practice
            means.append(np.zeros(size))
            variances.append(np.full(size, 1.0 - float(vn.epsilon)))
    return np.concatenate(means), np.concatenate(variances)


def _torch_layers(modules: Any) -> tuple[list[np.ndarray], list[np.ndarray], list[str]]:
    """Linear layers and the names of the modules between them, in order."""
    from torch import nn

    weights, biases, others = [], [], []
    for m in modules:
        if isinstance(m, nn.Linear):
            weights.append(m.weight.detach().cpu().numpy().T.astype(np.float64))
            biases.append(m.bias.detach().cpu().numpy().astype(np.float64))
        elif isinstance(m, nn.Sequential):
            w, b, o = _torch_layers(m)
            weights += w
            biases += b
            others += o
        else:
            others.append(_torch_activation_name(m))
    return weights, biases, others


def _torch_activation_name(m: Any) -> str:
    from torch import nn

    names = {nn.ReLU: "relu", nn.Tanh: "tanh", nn.ELU: "elu", nn.LeakyReLU: "leaky_relu", nn.Identity: "identity"}
    for cls, name in names.items():
        if type(m) is cls:
            return name
    if isinstance(m, nn.Hardtanh):
        return "hardtanh"
    raise ExpertError(f"cannot express the actor layer {type(m).__name__} as an acpstudy actor")


def _from_torch(model: Any) -> tuple[list[np.ndarray], list[np.ndarray], str, str]:
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = model.policy
    if isinstance(policy, ActorCriticPolicy):  # PPO / A2C: mean = action_net(policy_net(x))
        if getattr(policy, "squash_output", False):
            raise ExpertError("squashed-output (gSDE) PPO experts are not supported")
        w, b, acts = _torch_layers(policy.mlp_extractor.policy_net)
        w2, b2, _ = _torch_layers([policy.action_net])
        output = "argmax" if isinstance(model.action_space, spaces.Discrete) else "clip"
        weights, biases = w + w2, b + b2
    elif hasattr(policy, "actor") and hasattr(policy.actor, "latent_pi"):  # SAC / TQC
        actor = policy.actor
        if getattr(actor, "use_sde", False):
            raise ExpertError("gSDE SAC/TQC experts are not supported; train without use_sde")
        w, b, acts = _torch_layers(actor.latent_pi)
        w2, b2, tail = _torch_layers([actor.mu])
        if tail:
            raise ExpertError(f"unexpected layers after the actor's mean: {tail}")
        weights, biases, output = w + w2, b + b2, "tanh"
    elif hasattr(policy, "actor") and hasattr(policy.actor, "mu"):  # TD3 / DDPG: mu ends in Tanh
        weights, biases, acts = _torch_layers(policy.actor.mu)
        if not acts or acts[-1] != "tanh":
            raise ExpertError("a TD3 actor must end in tanh")
        acts, output = acts[:-1], "tanh"
    else:
        raise ExpertError(f"cannot extract the actor of a {type(model).__name__} model")
    return weights, biases, _one_activation(acts, len(weights) - 1), output


def _from_sbx(model: Any) -> tuple[list[np.ndarray], list[np.ndarray], str, str]:
    import jax

    policy = model.policy
    name = type(model).__name__.lower()
    if name not in ("sac", "tqc", "td3"):
        raise ExpertError(f"SBX {type(model).__name__} experts are not supported (SAC, TQC, TD3 are)")
    actor_cls = type(policy.actor).__name__
    if actor_cls not in ("SquashedGaussianActor", "Actor"):
        raise ExpertError(f"SBX actor {actor_cls} is not a plain MLP actor")
    params = jax.device_get(policy.actor_state.params)["params"]
    dense = sorted((k for k in params if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    n_hidden = len(policy.actor.net_arch)
    # SAC/TQC: hidden layers, then the mean, then the log-std head (unused when deterministic)
    used = dense[: n_hidden + 1]
    weights = [np.asarray(params[k]["kernel"], dtype=np.float64) for k in used]
    biases = [np.asarray(params[k]["bias"], dtype=np.float64) for k in used]
    fn = policy.actor.activation_fn
    activation = {"relu": "relu", "tanh": "tanh", "elu": "elu", "leaky_relu": "leaky_relu"}.get(
        getattr(fn, "__name__", ""), ""
    )
    if not activation:
        raise ExpertError(f"SBX actor activation {fn!r} is not supported")
    return weights, biases, activation, "tanh"


def _one_activation(names: list[str], expected: int) -> str:
    if len(names) != expected or len(set(names)) > 1:
        raise ExpertError(f"the actor's hidden layers must share one activation, got {names}")
    return names[0] if names else "identity"
