"""Tests of the off-policy baselines (MADDPG, MARDPG): training runs with finite losses, the
replay buffer's windows keep to episodes, soft updates, export round trips, the committed
tiny fixture models."""
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import swarmpilot_sitl as sim

from tools.trainer import dpg, export, offpolicy, replay, train

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[3]
TINY = ["--scenes", "forest", "urban", "--densities", "25", "50", "--drones", "3", "--num-envs", "2",
        "--rollout", "16", "--learning-starts", "192", "--batch-size", "48", "--width", "16",
        "--critic-width", "16", "--threads", "1", "--quiet"]


def rows(run_dir):
    with open(f"{run_dir}/progress.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("algo", ["maddpg", "mardpg"])
def test_training_runs_with_finite_losses(tmp_path, algo):
    stats = offpolicy.main(["--algo", algo, *TINY, "--total-steps", "576", "--run-dir", str(tmp_path)])
    log = rows(stats["run_dir"])
    assert len(log) == 6 and int(log[-1]["global_step"]) == 576
    assert set(log[0]) >= {"iteration", "global_step", "episodic_return", "success_rate", "collision_rate",
                           "actor_loss", "critic_loss", "sps", "update_sps"}
    learning = [r for r in log if int(r["global_step"]) >= 192]
    assert learning
    for r in learning:
        assert math.isfinite(float(r["critic_loss"])) and math.isfinite(float(r["actor_loss"])), r
        assert float(r["update_sps"]) > 0
    assert (Path(stats["run_dir"]) / "checkpoint.pt").exists()


def test_resume_continues_from_the_checkpoint(tmp_path):
    common = ["--algo", "maddpg", *TINY, "--run-dir", str(tmp_path), "--checkpoint-every", "1"]
    first = offpolicy.main([*common, "--total-steps", "192"])
    offpolicy.main([*common, "--total-steps", "384", "--resume", f"{first['run_dir']}/checkpoint.pt"])
    log = rows(first["run_dir"])
    assert [int(r["iteration"]) for r in log] == [1, 2, 3, 4]
    assert int(log[-1]["global_step"]) == 384
    assert math.isnan(float(log[2]["critic_loss"])), "no update before the replay refills to learning_starts"
    assert math.isfinite(float(log[-1]["critic_loss"])), "the refilled replay is trained on"


def fill(rb: replay.Replay, steps: int, lengths):
    """Drive `rb` as the training loop does, with observations that name themselves:
    ego rel_pos = (step in episode, episode id, drone); env e's episodes last lengths[e]."""
    M, N = rb.envs, rb.drones
    t, ep = torch.zeros(M), torch.zeros(M)

    def obs():
        o = torch.zeros(M, N, 5, 31)
        o[:, :, 0, 2], o[:, :, 0, 3] = t.view(M, 1), ep.view(M, 1)
        o[:, :, 0, 4] = torch.arange(N).float()
        return o

    rb.push(obs(), torch.arange(M), torch.ones(M, dtype=torch.bool))
    for _ in range(steps):
        a = torch.zeros(M, N, 3)
        a[..., 0], a[..., 1], a[..., 2] = t.view(M, 1), ep.view(M, 1), 1.0  # 1 = a recorded row
        done = (t + 1) >= torch.tensor(lengths, dtype=torch.float)
        rb.record(a, torch.ones(M, N), done.view(M, 1).expand(M, N), torch.ones(M, N))
        t += 1
        if done.any():
            ended = done.nonzero().squeeze(1)
            rb.push(obs()[ended], ended, torch.zeros(len(ended), dtype=torch.bool), final=True)
        t[done], ep[done] = 0.0, ep[done] + 1
        rb.push(obs(), torch.arange(M), done)


def test_replay_transitions_follow_their_own_episode():
    torch.manual_seed(0)
    rb = replay.Replay(2, 3, 16, 5, 31)
    assert rb.sample(4, 2) is None, "nothing fits before the first step"
    fill(rb, 40, [5, 1000])  # env 0 resets every 5 steps; both rings have wrapped
    b = rb.sample(256, 2)
    assert b["obs"].shape == (256, 2, 3, 5, 31) and b["action"].shape == (256, 2, 3, 3)
    assert b["reward"].shape == b["term"].shape == b["active"].shape == (256, 2, 3)
    assert b["start"].shape == b["final"].shape == (256, 2)
    ego, nxt = b["obs"][:, 0, :, 0], b["obs"][:, 1, :, 0]
    acting = b["final"][:, 0] == 0
    assert acting.any() and (~acting).any(), "final rows are sampled, and masked by the losses"
    # A row that acts was recorded, and its next row is the next step of the same episode.
    assert (b["action"][acting, 0, :, 2] == 1).all()
    assert torch.equal(nxt[acting][..., 3], ego[acting][..., 3])
    assert torch.equal(nxt[acting][..., 2], ego[acting][..., 2] + 1)
    assert torch.equal(b["action"][acting, 0, :, 0], ego[acting][..., 2])
    # Termination is recorded on the step whose next row is the final observation.
    assert torch.equal(b["term"][:, 0][acting] > 0, b["final"][:, 1][acting].unsqueeze(-1).expand(-1, 3) > 0)


def test_replay_sequences_with_burn_in_never_mix_episodes():
    torch.manual_seed(0)
    rb = replay.Replay(2, 3, 32, 5, 31)
    fill(rb, 100, [7, 1000])
    K = 4 + 6 + 1  # burn-in 4, 6 trained steps, 1 for the target
    b = replay.sequences(rb.sample(64, K))
    assert b["obs"].shape == (64 * 3, K, 5, 31) and b["action"].shape == (64 * 3, K, 3)
    assert b["start"].shape == b["valid"].shape == b["reward"].shape == (64 * 3, K)
    ego = b["obs"][:, :, 0]
    assert (ego[..., 4] == ego[:, :1, 4]).all(), "a sequence is one drone's"
    same = ego[:, 1:, 3] == ego[:, :-1, 3]
    # Within an episode the steps are consecutive; an episode change is a start row after a
    # final row.
    assert torch.equal(ego[:, 1:, 2][same], ego[:, :-1, 2][same] + 1)
    assert (b["start"][:, 1:][~same] == 1).all() and (b["final"][:, :-1][~same] == 1).all()
    assert (b["start"][:, 1:][same] == 0).all()
    assert (~same).any(), "some windows cross a reset"
    # Trained on: exactly the stepped, non-final rows of the episode the window began in.
    first = ego[..., 3] == ego[:, :1, 3]
    stepped = b["action"][..., 2] == 1
    assert torch.equal(b["valid"] > 0, first & stepped & (b["final"] == 0))
    # The windows stay inside each ring's written history (the newest row only ends one).
    assert stepped[:, :-1][b["final"][:, :-1] == 0].all()
    # A window's next-observation row is its own episode's wherever a step is trained.
    assert (ego[:, 1:, 3][b["valid"][:, :-1] > 0] == ego[:, :1, 3].expand(-1, K - 1)[b["valid"][:, :-1] > 0]).all()


def test_deployed_gru_skips_masked_steps_and_matches_the_training_gru():
    torch.manual_seed(0)
    rec = dpg.Recurrent(10, 8, 0, 3)
    x = torch.randn(4, 9, 10)
    with torch.no_grad():
        fused = rec.states(x)
        assert torch.allclose(rec.masked_state(x, torch.ones(4, 9)), fused[:, -1], atol=1e-6)
        # A window whose first 5 steps precede the episode: as if it began at step 5.
        mask = torch.ones(4, 9)
        mask[:, :5] = 0.0
        junk = torch.randn(4, 9, 10) * (1 - mask[..., None]) + x * mask[..., None]
        assert torch.allclose(rec.masked_state(junk, mask), rec.states(x[:, 5:])[:, -1], atol=1e-6)
        # Burn-in then continuation equals one pass.
        assert torch.allclose(rec.states(x[:, 4:], rec.states(x[:, :4])[:, -1]), fused[:, 4:], atol=1e-6)


def test_soft_update_moves_targets_exactly_tau_toward_online():
    torch.manual_seed(0)
    for net in [dpg.MADDPG(31, 5, 3, 8, 8), dpg.MARDPG(31, 5, 8, 8)]:
        with torch.no_grad():
            for p in [*net.actor.parameters(), *net.critic.parameters()]:
                p.add_(torch.randn_like(p))
        for online, target in net.pairs():
            before = [t.detach().clone() for t in target.parameters()]
            on = [p.detach().clone() for p in online.parameters()]
            offpolicy.soft_update(online, target, 0.125)
            for t0, t1, p, p1 in zip(before, target.parameters(), on, online.parameters()):
                assert torch.allclose(t1 - t0, 0.125 * (p - t0), atol=1e-6)
                assert torch.equal(p, p1), "the online network does not move"


def check_model_folder(out: Path, algo: str, script: str, version: int = sim.TASK_VERSION):
    import onnxruntime as ort

    f = json.loads((out / "fixture.json").read_text())
    sess = ort.InferenceSession(str(out / "model.onnx"))
    obs = np.array(f["obs"], np.float32).reshape(f["obs_shape"])
    mask = np.array(f["step_mask"], np.float32).reshape(f["step_mask_shape"])
    assert obs.shape[1:] == (20, 5, 31) and mask.min() == 0.0
    action, value = sess.run(None, {"obs": obs, "step_mask": mask})
    assert action.shape == (obs.shape[0], 3) and value.shape == (obs.shape[0],)
    assert np.abs(action - np.array(f["action"]).reshape(action.shape)).max() < 1e-4
    assert np.abs(value - np.array(f["value"])).max() < 1e-4
    assert np.abs(action).max() <= 1.0
    a3, _ = sess.run(None, {"obs": obs[:3], "step_mask": mask[:3]})
    assert np.abs(a3 - action[:3]).max() < 1e-5, "the batch is dynamic"
    # Steps outside the mask do not matter.
    noisy = obs + np.random.default_rng(0).normal(size=obs.shape).astype(np.float32) * (mask[..., None, None] < 0.5)
    assert np.abs(sess.run(None, {"obs": noisy, "step_mask": mask})[0] - action).max() < 1e-5
    card = (out / "model.toml").read_text()
    assert f'algo = "{algo}"' in card and f"task_version = {version}\n" in card
    assert "obs_shape = [-1, 20, 5, 31]" in card and 'outputs = ["action", "value"]' in card
    assert f'command = "python -m tools.trainer.{script}' in card
    return value


@pytest.mark.parametrize("algo", ["maddpg", "mardpg", "mappo"])
def test_export_round_trip_matches_onnxruntime(tmp_path, algo):
    if algo == "mappo":  # the PPO baseline exports through the same path
        stats = train.main(["--algo", "mappo", "--scenes", "empty", "--densities", "0", "--drones", "2",
                            "--num-envs", "2", "--rollout", "16", "--total-steps", "64", "--threads", "1",
                            "--run-dir", str(tmp_path), "--quiet"])
    else:
        stats = offpolicy.main(["--algo", algo, *TINY, "--total-steps", "288", "--run-dir", str(tmp_path)])
    out = tmp_path / "model"
    export.main([f"{stats['run_dir']}/checkpoint.pt", str(out), "--batch", "4"])
    value = check_model_folder(out, algo, "train" if algo == "mappo" else "offpolicy")
    assert (value == 0).all() if algo != "mardpg" else np.abs(value).max() > 0


@pytest.mark.parametrize("name", ["tiny-maddpg", "tiny-mardpg"])
def test_committed_fixture_models_replay_in_onnxruntime(name):
    out = ROOT / "tests" / "fixtures" / "models" / name
    # Trained before contract v2 (the rays' band), whose builds still run v1 models.
    check_model_folder(out, name.split("-")[1], "offpolicy", version=1)
    assert sum(p.stat().st_size for p in out.iterdir()) < 200_000


@pytest.mark.parametrize("algo", ["maddpg", "mardpg", "mappo"])
def test_the_baselines_take_the_table_recipe_and_export_it(tmp_path, algo):
    """tools/reproduce gives every method DTPPO's recipe: goal features, the contact price
    and the braking layer with the separation rule. The baselines train with it, and their
    graphs end in the layer they trained through."""
    import tomllib

    import onnxruntime as ort
    from tools.trainer import brake as brake_mod

    recipe = ["--goal-features", "--contact-penalty", "10", "--brake", "--brake-drones"]
    if algo == "mappo":
        stats = train.main(["--algo", "mappo", "--scenes", "forest", "--densities", "50", "--drones", "4",
                            "--num-envs", "2", "--rollout", "16", "--total-steps", "128", "--threads", "1",
                            "--run-dir", str(tmp_path), "--quiet", *recipe])
    else:
        stats = offpolicy.main(["--algo", algo, *TINY, "--total-steps", "288", "--run-dir", str(tmp_path), *recipe])
    assert "-goal-cp10-brake-drones_" in stats["run_dir"]
    out = tmp_path / "model"
    export.main([f"{stats['run_dir']}/checkpoint.pt", str(out), "--batch", "16"])
    f = json.loads((out / "fixture.json").read_text())
    obs = np.array(f["obs"], np.float32).reshape(f["obs_shape"])
    mask = np.array(f["step_mask"], np.float32).reshape(f["step_mask_shape"])
    got, _ = ort.InferenceSession(str(out / "model.onnx")).run(None, {"obs": obs, "step_mask": mask})
    assert np.abs(got - np.array(f["action"], np.float32).reshape(got.shape)).max() < 1e-4

    ck = torch.load(f"{stats['run_dir']}/checkpoint.pt", weights_only=False)
    assert ck["args"]["goal_features"] and ck["args"]["brake"]
    deployed, _ = export.deployed(f"{stats['run_dir']}/checkpoint.pt")
    layer, unbraked = deployed.brake, type(deployed)(deployed.net)
    with torch.no_grad():
        raw, _ = unbraked(torch.from_numpy(obs), torch.from_numpy(mask))
        braked = layer(raw, torch.from_numpy(obs[:, -1])).numpy()
    assert np.abs(braked - got).max() < 1e-5, "the graph ends in the braking layer"
    assert np.abs(raw.numpy() - got).max() > 1e-3, "the fixture's windows meet the brake"
    assert layer.separation == brake_mod.SEPARATION
    card = tomllib.loads((out / "model.toml").read_text())
    assert card["architecture"]["goal_features"] is True and card["architecture"]["brake"] is True
