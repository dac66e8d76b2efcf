"""Fine-tuning with SB3 PPO: the stop rule, the step counts, PIRL's freeze, the frozen backbone,
the guards and the evaluation schedule."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from acpstudy.config import BCConfig, EvalConfig, GuardConfig, replace
from acpstudy.data import Trajectories
from acpstudy.envs import make_vec_env
from acpstudy.evaluation import VectorEvaluator
from acpstudy.finetune import FineTuneConfig, FineTunePPO, fine_tune, value_loss_converged
from acpstudy.normalization import Normalizer, observation_statistics, renormalisation, wrap_vec_normalize
from acpstudy.policies import (
    actor_parameters,
    backbone_parameters,
    build_policy,
    critic_parameters,
    policy_spec,
    set_backbone_input,
)
from acpstudy.pretraining import behavioural_cloning
from acpstudy.tasks import TaskSpec


def _setup(task: TaskSpec, demos: Trajectories, *, residual: bool, pretrain: bool = True):
    ppo = task.ppo
    obs_rms = observation_statistics(demos.observations)
    venv = wrap_vec_normalize(make_vec_env(task.env_id, n_envs=1, seed=3), ppo, obs_rms=obs_rms, freeze_obs=True)
    cls, kwargs = policy_spec(ppo, pretrained=True, residual=residual, log_std=-2.0)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    if pretrain:
        behavioural_cloning(policy, demos, Normalizer(obs_rms=obs_rms), BCConfig(epochs=20), seed=0)
    return policy, kwargs, venv, ppo


SPARSE = EvalConfig(every=10_000, episodes=5, dense_until=0)


def _snapshot(params) -> list[th.Tensor]:
    return [p.detach().clone() for p in params]


def _run(task, policy, kwargs, venv, ppo, cfg, episodes=5):
    with VectorEvaluator(task.env_id, n_episodes=episodes, seed=0) as ev:
        return fine_tune(policy, kwargs, venv, ppo, cfg, ev, seed=0)


def test_backbone_stays_bit_identical_while_the_head_learns(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=True)
    cfg = FineTuneConfig(target=1e9, budget=640, eval=SPARSE, freeze_backbone=True)
    result, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert result.updates == 20
    before_backbone = _snapshot(backbone_parameters(policy))
    after_backbone = backbone_parameters(model.policy)
    assert before_backbone and all(th.equal(a, b) for a, b in zip(before_backbone, after_backbone))
    head = model.policy.mlp_extractor.head
    start_head = policy.mlp_extractor.head
    assert any(not th.equal(a, b) for a, b in zip(start_head.parameters(), head.parameters()))
    assert any(not th.equal(a, b) for a, b in zip(critic_parameters(policy), critic_parameters(model.policy)))


def test_without_freezing_the_backbone_learns_too(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=True)
    cfg = FineTuneConfig(target=1e9, budget=320, eval=SPARSE, freeze_backbone=False)
    _, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert any(not th.equal(a, b) for a, b in zip(backbone_parameters(policy), backbone_parameters(model.policy)))


def test_pirl_keeps_the_actor_frozen_until_the_value_loss_converges(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    never = FineTuneConfig(
        target=1e9, budget=320, eval=EvalConfig(every=64, episodes=5, dense_until=0), pirl=True, pirl_threshold=1e-12
    )
    result, model = _run(ip_task, policy, kwargs, venv, ppo, never)
    assert all(th.equal(a, b) for a, b in zip(actor_parameters(policy), actor_parameters(model.policy)))
    assert th.equal(policy.log_std, model.policy.log_std)
    assert result.n_fro == 320 and result.n_fine == 0 and not result.reached
    # no evaluations while the actor cannot change: step 0 and the final one at the budget
    assert [p.steps for p in result.curve] == [0, 320]

    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    soon = replace(never, pirl_threshold=10.0)  # any change under 1000% counts as converged
    result, model = _run(ip_task, policy, kwargs, venv, ppo, soon)
    rollout = ppo.rollout_size
    # a moving average of 3 losses compared 3 times in a row: 6 updates are the fewest that can tell
    assert result.n_fro == 6 * rollout
    assert result.n_fro + result.n_fine == 320
    assert any(not th.equal(a, b) for a, b in zip(actor_parameters(policy), actor_parameters(model.policy)))


def test_reaching_the_target_stops_before_another_rollout(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False, pretrain=False)
    with VectorEvaluator(ip_task.env_id, n_episodes=5, seed=0) as ev:
        first = ev.evaluate(lambda obs: np.zeros((len(obs), 1), np.float32))
    # a target a random policy already reaches after some training; a tight eval grid
    target = first.mean + 1.0
    cfg = FineTuneConfig(target=target, budget=20_000, eval=EvalConfig(every=96, episodes=5, dense_until=0))
    result, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert result.reached
    assert result.curve[-1].mean >= target and all(p.mean < target for p in result.curve[:-1])
    # n_fine is the step count at the reaching evaluation, and PPO took no step beyond it
    assert result.n_fine == result.curve[-1].steps == model.num_timesteps


def test_already_reached_at_step_zero_costs_no_fine_tuning(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    cfg = FineTuneConfig(target=-1.0, budget=1000, eval=EvalConfig(every=100, episodes=5))
    result, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert result.reached and result.n_fine == 0 and model.num_timesteps == 0
    assert [p.steps for p in result.curve] == [0]


def test_budget_exhausted_counts_every_training_step(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    cfg = FineTuneConfig(target=1e9, budget=500, eval=EvalConfig(every=256, episodes=5, dense_until=0))
    result, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert not result.reached
    # PPO collects whole rollouts of 32 steps: 16 of them pass the budget of 500
    assert result.n_fine == model.num_timesteps == 512
    assert [p.steps for p in result.curve] == [0, 256, 512]
    # evaluation steps are the episodes' lengths, counted apart from training
    assert result.eval_steps == sum(p.eval_steps for p in result.curve)
    assert all(5 <= p.eval_steps <= 5 * ip_task.time_limit for p in result.curve)


def test_fine_tune_ppo_is_stable_baselines3_ppo() -> None:
    from stable_baselines3 import PPO

    assert issubclass(FineTunePPO, PPO)
    own = {name for name in vars(FineTunePPO) if callable(vars(FineTunePPO)[name]) and not name.startswith("__")}
    assert own == {"collect_rollouts", "train", "_update_learning_rate"}


def _same(a, b) -> bool:
    return all(th.equal(x, y) for x, y in zip(a, b))


def test_target_kl_stops_an_update_early(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    plain = FineTuneConfig(target=1e9, budget=96, eval=SPARSE)
    result, _ = _run(ip_task, policy, kwargs, venv, ppo, plain)
    assert [u.epochs for u in result.early_updates] == [ppo.n_epochs] * 3
    # a KL bound no update can keep: the first minibatch (ratio 1, KL 0) takes its gradient step,
    # then SB3 stops the update at the next one, which here (one minibatch per epoch) opens epoch 2
    tight = replace(plain, guard=replace(GuardConfig.off(), target_kl=1e-12))
    result, model = _run(ip_task, policy, kwargs, venv, ppo, tight)
    assert model.target_kl == 1e-12 and ppo.n_epochs > 2
    assert [u.epochs for u in result.early_updates] == [2, 2, 2]


def test_actor_frozen_for_k_updates_then_trained(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    actor = [*actor_parameters(policy), policy.log_std]
    k = 4
    guard = replace(GuardConfig.off(), actor_frozen_updates=k)
    cfg = FineTuneConfig(target=1e9, budget=k * ppo.rollout_size, eval=EvalConfig(every=64, episodes=5), guard=guard)
    result, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert _same(actor, [*actor_parameters(model.policy), model.policy.log_std])
    assert not _same(critic_parameters(policy), critic_parameters(model.policy))  # the critic adapted
    assert result.n_fro == k * ppo.rollout_size and result.n_fine == 0

    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    result, model = _run(ip_task, policy, kwargs, venv, ppo, replace(cfg, budget=(k + 2) * ppo.rollout_size))
    assert not _same(actor_parameters(policy), actor_parameters(model.policy))
    assert [u.actor_trainable for u in result.early_updates] == [False] * k + [True, True]
    assert result.n_fro == k * ppo.rollout_size and result.n_fine == 2 * ppo.rollout_size
    # no evaluation while the actor could not change: step 0, then the two updates that trained it
    assert [p.steps for p in result.curve] == [0, (k + 1) * ppo.rollout_size, (k + 2) * ppo.rollout_size]


def test_actor_learning_rate_scaled_and_warmed_up(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    guard = replace(GuardConfig.off(), actor_lr_scale=0.5, lr_warmup=4, log_std_trainable=False,
                    normalize_advantage=False)
    cfg = FineTuneConfig(target=1e9, budget=6 * ppo.rollout_size, eval=SPARSE, guard=guard)
    result, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    lr = ppo.learning_rate
    expected = [lr * 0.5 * u / 4 for u in (1, 2, 3, 4)] + [lr * 0.5] * 2
    assert [u.actor_learning_rate for u in result.early_updates] == pytest.approx(expected)
    groups = {g["name"]: g["lr"] for g in model.policy.optimizer.param_groups}
    assert groups == pytest.approx({"actor": lr * 0.5, "critic": lr})
    assert th.equal(policy.log_std, model.policy.log_std)  # a fixed log-std stays at BC's e^-2
    assert model.normalize_advantage is False


def test_dense_evaluation_after_each_early_update(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy, kwargs, venv, ppo = _setup(ip_task, ip_demos, residual=False)
    cfg = FineTuneConfig(target=1e9, budget=320, eval=EvalConfig(every=256, episodes=3, dense_until=96))
    result, _ = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    # after each update up to 96 steps, then at or past every multiple of 256, and at the budget
    assert [p.steps for p in result.curve] == [0, 32, 64, 96, 256, 320]


def test_pirl_rule_ignores_a_single_noisy_pair() -> None:
    noisy = [0.20, 0.21, 1.2, 3.6, 0.9, 2.5]  # one pair within 10%, then noise
    assert value_loss_converged(noisy[:2], threshold=0.1)  # the literal rule fires on it
    for n in range(2, len(noisy) + 1):
        assert not value_loss_converged(noisy[:n], threshold=0.1, window=3, patience=3)
    settled = [2.0, 1.0, 0.7, 0.62, 0.60, 0.61, 0.59, 0.60, 0.61]
    assert value_loss_converged(settled, threshold=0.1, window=3, patience=3)
    assert not value_loss_converged(settled[:5], threshold=0.1, window=3, patience=3)


def _fixed_actor(obs: np.ndarray) -> np.ndarray:
    """The same action for an observation whatever the batch (no batched-matmul rounding)."""
    return np.clip(-2.0 * obs[:, 1:2] - 0.5 * obs[:, 3:4], -3.0, 3.0).astype(np.float32)


def test_a_screened_evaluation_runs_the_rest_only_past_its_threshold(ip_task: TaskSpec) -> None:
    with VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as full, \
            VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as screened:
        for _ in range(2):  # two calls: the second draws fresh seeds in both
            reference = full.evaluate(_fixed_actor)
            passed = screened.evaluate(_fixed_actor, screen=2, threshold=-np.inf)
            assert not passed.screened and passed.returns == reference.returns
        reference = full.evaluate(_fixed_actor)
        stopped = screened.evaluate(_fixed_actor, screen=2, threshold=np.inf)
    # below the threshold only the screen ran: the first two episodes of the full evaluation
    assert stopped.screened and stopped.returns == reference.returns[:2]
    assert stopped.steps == sum(reference.lengths[:2])


def test_the_target_is_judged_only_on_full_evaluations(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    # a screen no evaluation passes: every point between step 0 and the budget is screened
    ev = EvalConfig(every=64, episodes=5, dense_until=0, screen=2)
    cfg = FineTuneConfig(target=1e9, budget=256, eval=ev, screen_threshold=np.inf)
    result, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False), cfg)
    assert [p.screened for p in result.curve] == [False, True, True, True, False]
    assert [p.steps for p in result.curve] == [0, 64, 128, 192, 256]
    assert all(p.eval_steps <= 2 * ip_task.time_limit for p in result.curve[1:-1])
    assert result.eval_steps == sum(p.eval_steps for p in result.curve)
    # the same run with the best screen's mean as G_tar: no screen counts, only the budget's
    # full evaluation may reach it
    best = max(p.mean for p in result.curve[1:-1])
    assert best > result.curve[0].mean  # the pretrained policy does not reach it at step 0
    again, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False), replace(cfg, target=best))
    assert [p.mean for p in again.curve] == [p.mean for p in result.curve]
    assert again.reached and again.n_fine == 256
    # the threshold passed at every point, but G_tar far beyond the screen's spread: screened all the same
    tested = replace(cfg, screen_threshold=-np.inf, eval=replace(ev, screen_z=3.0))
    by_test, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False), tested)
    assert [p.screened for p in by_test.curve] == [False, True, True, True, False]


def test_far_evaluations_space_out_while_the_mean_is_below_far_at(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    ev = EvalConfig(every=64, episodes=5, dense_until=0, far_every=192)
    far = FineTuneConfig(target=1e9, budget=512, eval=ev, far_threshold=np.inf)  # every mean is below
    result, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False), far)
    # step 0, the first grid point, then every 192 steps; the budget's evaluation always runs
    assert [p.steps for p in result.curve] == [0, 64, 192, 384, 512]
    near, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False),
                   replace(far, far_threshold=-np.inf))  # every mean above: the plain grid
    assert [p.steps for p in near.curve] == [0, 64, 128, 192, 256, 320, 384, 448, 512]
    from acpstudy.errors import ConfigError

    with pytest.raises(ConfigError, match=r"eval.far_every must be a multiple of eval.every \(64\) above it"):
        EvalConfig(every=64, far_every=100)
    assert EvalConfig(far_every=4000).to_dict()["far_at"] == 0.5


def test_screen_settings_are_checked_and_absent_from_a_record_while_off() -> None:
    from acpstudy.errors import ConfigError

    with pytest.raises(ConfigError, match="eval.screen must be below eval.episodes"):
        EvalConfig(episodes=5, screen=5)
    with pytest.raises(ConfigError, match="eval.screen_at"):
        EvalConfig(screen=5, screen_at=1.5)
    # a configuration without a screen keeps the record and checkpoint hash it had before
    assert set(EvalConfig().to_dict()) == {"every", "episodes", "deterministic", "dense_until"}
    assert EvalConfig(screen=5).to_dict()["screen_at"] == 0.8


def _zero_actor(obs: np.ndarray) -> np.ndarray:
    """No force: the pole falls, sooner or later depending on the initial state."""
    return np.zeros((len(obs), 1), dtype=np.float32)


def test_a_screen_with_a_test_stops_where_g_tar_is_beyond_z_standard_errors(ip_task: TaskSpec) -> None:
    """The falling pole's returns vary with the initial state: the first three episodes' mean and
    spread put G_tar in or out of reach, the threshold passed either way."""
    with VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as full, \
            VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as screened:
        outcomes = []
        for above in (-1e-6, 1e-6, None):
            head = np.asarray(full.evaluate(_zero_actor).returns[:3])
            assert head.std() > 0
            reach = head.mean() + 2.0 * head.std(ddof=1) / np.sqrt(3)
            target = np.inf if above is None else reach + above * max(1.0, abs(reach))
            ev = screened.evaluate(_zero_actor, screen=3, threshold=-np.inf, target=target,
                                   z=0.0 if above is None else 2.0)
            outcomes.append((ev.screened, len(ev.returns)))
    # within reach: in full; a hair beyond: the screen alone; no test (z = 0): in full, G_tar or not
    assert outcomes == [(False, 6), (True, 3), (False, 6)]


def test_the_screen_s_test_is_checked_and_recorded_only_when_on() -> None:
    from acpstudy.errors import ConfigError

    with pytest.raises(ConfigError, match="eval.screen_z needs eval.screen of at least 2 episodes, got 0"):
        EvalConfig(screen_z=3.0)
    with pytest.raises(ConfigError, match="eval.screen_z must be a finite number >= 0"):
        EvalConfig(screen=5, screen_z=-1.0)
    assert "screen_z" not in EvalConfig(screen=5).to_dict()  # the records and hashes of screens before it
    assert EvalConfig(screen=5, screen_z=3.0).to_dict()["screen_z"] == 3.0


def test_a_confirmation_pools_fresh_episodes_and_leaves_the_later_evaluations_alone(ip_task: TaskSpec) -> None:
    with VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as plain, \
            VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as confirming:
        first = plain.evaluate(_zero_actor)
        assert confirming.evaluate(_zero_actor).returns == first.returns
        pooled = confirming.confirm(_zero_actor, first, 2)
        # the first evaluation's episodes, then two batches from initial states of their own
        assert len(pooled.returns) == 18 and pooled.returns[:6] == first.returns
        batches = {pooled.returns[:6], pooled.returns[6:12], pooled.returns[12:]}
        assert len(batches) == 3 and pooled.steps == sum(pooled.lengths)
        # the next call starts where it would have without the confirmation
        second = plain.evaluate(_zero_actor)
        assert confirming.evaluate(_zero_actor).returns == second.returns
        assert second.returns not in batches
    with VectorEvaluator(ip_task.env_id, n_episodes=6, seed=4) as fresh, pytest.raises(ValueError, match="repeat"):
        fresh.evaluate(_zero_actor, repeat=1)  # nothing to confirm yet


def test_a_crossing_counts_only_when_its_confirmation_holds(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    ev = EvalConfig(every=64, episodes=5, dense_until=0)
    cfg = FineTuneConfig(target=1e9, budget=256, eval=ev)
    unconfirmed, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False), cfg)
    best = max(p.mean for p in unconfirmed.curve[1:])
    assert best > unconfirmed.curve[0].mean and all(p.pooled is None for p in unconfirmed.curve)
    confirmed, _ = _run(ip_task, *_setup(ip_task, ip_demos, residual=False, pretrain=False),
                        replace(cfg, target=best, eval=replace(ev, confirm=1)))
    n = len(confirmed.curve)
    # up to where it stops, the same training and evaluations as the run that never reached
    assert [p.mean for p in confirmed.curve] == [p.mean for p in unconfirmed.curve[:n]]
    # every evaluation at or above G_tar was confirmed (10 episodes), no other
    crossed = [p.mean >= best for p in confirmed.curve]
    assert [p.pooled is not None for p in confirmed.curve] == crossed and any(crossed)
    for p, q in zip(confirmed.curve, unconfirmed.curve):
        assert p.eval_steps > q.eval_steps if p.pooled is not None else p.eval_steps == q.eval_steps
    held = [p for p in confirmed.curve if p.pooled is not None and p.pooled >= best]
    assert confirmed.reached == bool(held)
    assert confirmed.n_fine == (held[0].steps if held else 256) and confirmed.curve[-1] is (held or confirmed.curve)[-1]
    assert confirmed.eval_steps == sum(p.eval_steps for p in confirmed.curve)


def test_confirmation_is_checked_absent_from_a_record_while_off_and_kept_in_curves() -> None:
    from acpstudy.errors import ConfigError
    from acpstudy.records import SeedCurve

    with pytest.raises(ConfigError, match="eval.confirm"):
        EvalConfig(confirm=-1)
    assert "confirm" not in EvalConfig().to_dict() and EvalConfig(confirm=2).to_dict()["confirm"] == 2
    curve = SeedCurve(0, (0.0, 64.0), (1.0, 5.0), (0.1, 0.2), pooled=((1, 4.5),))
    assert SeedCurve.from_dict(curve.to_dict()) == curve
    assert "pooled" not in SeedCurve(0, (0.0,), (1.0,), (0.1,)).to_dict()


def test_the_backbone_sees_its_own_statistics_while_ppos_run(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    """Statistics that update (HumanoidStandup's default): the frozen backbone's input is PPO's,
    renormalised with the demonstration statistics it learned on, as of the last update."""
    ppo, obs_rms = ip_task.ppo, observation_statistics(ip_demos.observations)
    venv = wrap_vec_normalize(make_vec_env(ip_task.env_id, n_envs=1, seed=3), ppo, obs_rms=obs_rms)
    cls, kwargs = policy_spec(ppo, pretrained=True, residual=True, log_std=-2.0)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    cfg = FineTuneConfig(target=1e9, budget=96, eval=SPARSE, freeze_backbone=True, backbone_obs_rms=obs_rms)
    _, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    assert venv.obs_rms.count > obs_rms.count  # the statistics did move on
    scale, shift = renormalisation(venv.obs_rms, obs_rms)
    ex = model.policy.mlp_extractor
    np.testing.assert_allclose(ex.backbone_scale.numpy(), scale, rtol=1e-6)
    np.testing.assert_allclose(ex.backbone_shift.numpy(), shift, rtol=1e-6, atol=1e-7)
    assert float(ex.backbone_clip) == 10.0 and not np.allclose(shift, 0.0)
    # without backbone_obs_rms the backbone sees what PPO sees
    venv = wrap_vec_normalize(make_vec_env(ip_task.env_id, n_envs=1, seed=3), ppo, obs_rms=obs_rms)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    _, model = _run(ip_task, policy, kwargs, venv, ppo, replace(cfg, backbone_obs_rms=None))
    ex = model.policy.mlp_extractor
    assert th.equal(ex.backbone_scale, th.ones(4)) and th.equal(ex.backbone_shift, th.zeros(4))


def test_the_backbone_input_is_the_identity_until_set(ip_task: TaskSpec) -> None:
    venv = make_vec_env(ip_task.env_id, n_envs=1, seed=0)
    cls, kwargs = policy_spec(ip_task.ppo, pretrained=True, residual=True, log_std=-2.0)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    ex = policy.mlp_extractor
    x = th.linspace(-50.0, 50.0, 4 * 7).reshape(7, 4)  # beyond VecNormalize's clip: not clipped here
    with th.no_grad():
        assert th.equal(ex.forward_actor(x), ex.head(th.cat([ex.backbone(x), x], dim=-1)))
        set_backbone_input(policy, np.full(4, 2.0), np.full(4, 1.0), clip=10.0)
        assert th.equal(ex.forward_actor(x), ex.head(th.cat([ex.backbone(th.clamp(2 * x + 1, -10, 10)), x], dim=-1)))
    saved = policy.state_dict()
    fresh = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=1)
    fresh.load_state_dict(saved, strict=True)  # the setting travels with the weights (model.zip)
    assert th.equal(fresh.mlp_extractor.backbone_shift, th.ones(4))
    older = {k: v for k, v in saved.items() if "backbone_" not in k.split(".")[-1]}  # saved before the buffers
    fresh.load_state_dict(older, strict=True)
    assert th.equal(fresh.mlp_extractor.backbone_scale, th.full((4,), 2.0))  # left as they were
    venv.close()


def test_the_whole_actor_sees_its_own_statistics_the_critic_ppos(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    """actor_obs_rms: every action the policy takes on PPO's normalisation is the one the same
    weights take on the demonstrations' (up to the clip), while its values stay PPO's."""
    ppo, fixed = ip_task.ppo, observation_statistics(ip_demos.observations)
    venv = wrap_vec_normalize(make_vec_env(ip_task.env_id, n_envs=1, seed=3), ppo, obs_rms=fixed)
    cls, kwargs = policy_spec(ppo, pretrained=True, residual=False, log_std=-2.0, fixed_actor_input=True)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    plain_cls, plain_kwargs = policy_spec(ppo, pretrained=True, residual=False, log_std=-2.0)
    plain = build_policy(plain_cls, plain_kwargs, venv.observation_space, venv.action_space, seed=0)
    plain.load_state_dict(policy.state_dict(), strict=False)  # the same weights, no extractor buffers
    cfg = FineTuneConfig(target=1e9, budget=96, eval=SPARSE, actor_obs_rms=fixed)
    _, model = _run(ip_task, policy, kwargs, venv, ppo, cfg)
    current = venv.obs_rms
    assert current.count > fixed.count  # the statistics did move on
    plain.load_state_dict(model.policy.state_dict(), strict=False)
    raw = np.random.default_rng(0).normal(ip_demos.observations.mean(0), ip_demos.observations.std(0), (16, 4))

    def normalised(rms) -> th.Tensor:
        return th.as_tensor(np.clip((raw - rms.mean) / np.sqrt(rms.var + 1e-8), -10, 10), dtype=th.float32)

    with th.no_grad():
        moved, kept = model.policy.get_distribution(normalised(current)), plain.get_distribution(normalised(fixed))
        th.testing.assert_close(moved.distribution.mean, kept.distribution.mean, rtol=1e-4, atol=1e-5)
        # the critic sees PPO's statistics: the same value as the plain policy on PPO's normalisation
        values = model.policy.predict_values(normalised(current))
        th.testing.assert_close(values, plain.predict_values(normalised(current)))
        assert not th.allclose(values, plain.predict_values(normalised(fixed)))
    assert th.equal(model.policy.vf_features_extractor.scale, th.ones(4))
    # without actor_obs_rms the actor sees what PPO sees
    venv = wrap_vec_normalize(make_vec_env(ip_task.env_id, n_envs=1, seed=3), ppo, obs_rms=fixed)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    _, model = _run(ip_task, policy, kwargs, venv, ppo, replace(cfg, actor_obs_rms=None))
    ex = model.policy.pi_features_extractor
    assert th.equal(ex.scale, th.ones(4)) and th.equal(ex.shift, th.zeros(4))
