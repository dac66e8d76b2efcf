"""benchmarks/critic_replay.py on a real storage: an ACP default pass on InvertedPendulum replayed
through its pretraining by a real worker process, its critic's targets and their episodes beside
the held-out EV the pass recorded (a few seconds)."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest
from benchmark_scripts import load_script

from acpstudy.study import create_study, run_worker

critic_replay = load_script("critic_replay")
acp_vs_ap = load_script("acp_vs_ap")  # imports its neighbour critic_replay, loaded above


def test_a_default_pass_replays_to_its_recorded_critic_and_gains_the_episode_count(
        tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url, replay = f"sqlite:///{tmp_path / 's.db'}", f"sqlite:///{tmp_path / 'replay.db'}"
    # no extended step limit (T_ext = T): every rollout state before T is a target
    spec = quick_spec(method="acp-no-ext", seeds=(0,), budget=256, n_rol=400, **{"critic.epochs": 10})
    create_study("InvertedPendulum-v5-acp", spec, storage_url=url, cache_dir=cache_dir)
    run_worker("InvertedPendulum-v5-acp", url, n_trials=1, cache_dir=cache_dir)
    recorded = optuna.load_study(study_name="InvertedPendulum-v5-acp", storage=url).trials[0]
    out = tmp_path / "critic_replay.md"
    argv = ["--storage", url, "--replay", replay, "--task", "InvertedPendulum-v5", "--out", str(out),
            "--budget", "64", "--cache-dir", str(cache_dir)]
    critic_replay.main(argv)  # planned, not run: reported as waiting
    assert "Not replayed yet: InvertedPendulum." in out.read_text()
    critic_replay.main([*argv, "--run"])
    (row,) = [critic_replay.result(url, replay, "InvertedPendulum-v5", "InvertedPendulum-v5-acp", 0)]
    assert row is not None and row.exact and row.tail == 0 and row.n_rol == 400 and row.seeds == 1
    assert not critic_replay.dataclasses.replace(row, ev=(row.ev[0] + 1e-3, *row.ev[1:])).exact  # code changed since
    assert not critic_replay.dataclasses.replace(row, ev=(None,)).exact
    assert critic_replay.dataclasses.replace(row, ev=(None,), recorded_ev=(None,)).exact  # untrained both times
    assert row.recorded_ev == tuple(s["critic_heldout_ev"] for s in recorded.user_attrs["per_seed"])
    assert all(0 < t <= 400 for t in row.targets) and all(1 <= e <= t for e, t in zip(row.episodes, row.targets))
    replayed = optuna.load_study(study_name="InvertedPendulum-v5-acp.replay-t0", storage=replay).trials[0]
    assert [s["seed"] for s in replayed.user_attrs["per_seed"]] == [0]
    assert max(s["n_fine"] for s in replayed.user_attrs["per_seed"]) <= 64 + 32  # cut at the replay's budget
    assert critic_replay.replayed_episodes(replay) == {"InvertedPendulum": ("InvertedPendulum-v5-acp t0", row.episodes)}
    text = out.read_text()
    assert "| InvertedPendulum | InvertedPendulum-v5-acp t0 | " in text and "Not replayed yet" not in text
    assert "| yes |" in text


def test_the_held_out_ev_is_summed_up_by_the_targets_episodes() -> None:
    def row(episodes: tuple, ev: tuple) -> object:
        return critic_replay.Replay(task="T", source="T-acp t0", n_rol=1000, tail=230, recorded_ev=ev, ev=ev,
                                    targets=tuple(900 if e else 0 for e in episodes), episodes=episodes, reached=0,
                                    seeds=len(episodes))

    rows = [row((1, 2, 7), (-13.0, -3.0, 0.7)), row((0, 14), (None, 0.5))]
    assert critic_replay.by_episodes(rows) == ("* The critic's held-out EV by its targets' episodes, 1-2 episodes: "
                                               "median -8.00 over 2 seed(s); more than 2: median 0.60 over 2 seed(s).")
    text = critic_replay.table(rows)
    assert "| 900 / 900 / 900 | 1 / 2 / 7 | -13.00 / -3.00 / 0.70 | yes |" in text
    assert "* No target on some seed (the critic stayed untrained): T." in text


def test_acp_vs_ap_takes_the_cell_s_episodes_and_else_the_replay_s_marked() -> None:
    replayed = ("Hopper-v5-acp t0", (1, None, 3))
    assert acp_vs_ap.episodes_text({"acp_critic_episodes": "2"}, replayed) == "2"  # the cell's own record first
    assert acp_vs_ap.episodes_text({"acp_critic_episodes": "1.6667"}, None) == "1.7"
    assert acp_vs_ap.episodes_text({"acp_critic_episodes": ""}, replayed) == "1 / - / 3 †"
    assert acp_vs_ap.episodes_text({}, None) == "" and acp_vs_ap.episodes_text({}, ("X-acp t0", (None,))) == ""


def test_acp_vs_ap_names_a_missing_replay_storage_and_writes_nothing(tmp_path: Path, monkeypatch) -> None:
    table, out = tmp_path / "table1.csv", tmp_path / "acp_vs_ap.md"
    table.write_text("env\n")
    monkeypatch.setattr("sys.argv", ["acp_vs_ap.py", "--table", str(table), "--out", str(out),
                                     "--replay", f"sqlite:///{tmp_path / 'none.db'}"])
    with pytest.raises(SystemExit, match="acp_vs_ap: no studies at .*none.db.*does not exist"):
        acp_vs_ap.main()
    assert not out.exists() and not (tmp_path / "none.db").exists()
