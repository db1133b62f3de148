"""Smoke tests of the trainer: it learns on an easy task, every variant runs, losses finite."""
import csv
import math
from pathlib import Path

import pytest

from tools.trainer import lineage, runs, train

TINY = ["--width", "24", "--heads", "2", "--layers", "1", "--quiet"]


def rows(run_dir):
    with open(f"{run_dir}/progress.csv") as f:
        return list(csv.DictReader(f))


def test_dtppo_learns_to_reach_the_goal_on_an_open_arena(tmp_path):
    # 40k steps: at 20k seeds 1-3 stood at 0.21-0.67 on one CPU (torch's kernels, and so the
    # run, differ between CPUs); at 40k seeds 1-4 reached 0.58-0.82.
    stats = train.main(["--scenes", "empty", "--densities", "0", "--drones", "1", "--num-envs", "8",
                        "--arena", "20", "--total-steps", "40000", "--rollout", "32", "--seed", "1",
                        "--run-dir", str(tmp_path), *TINY])
    log = rows(stats["run_dir"])
    for k in ["policy_loss", "value_loss", "predictor_loss", "entropy", "approx_kl"]:
        assert all(math.isfinite(float(r[k])) for r in log), k
    success = [float(r["success_rate"]) for r in log if r["success_rate"] != "nan"]
    assert success, "episodes finished"
    assert success[-1] >= 0.3 and success[-1] > success[0], success


@pytest.mark.parametrize("variant", [
    ["--algo", "mappo"],
    ["--no-spatial"],
    ["--temporal", "gru"],
    ["--no-residual"],
])
def test_every_variant_trains_with_finite_losses(tmp_path, variant):
    stats = train.main(["--scenes", "forest", "urban", "--densities", "25", "50", "--drones", "3", "--num-envs", "4",
                        "--total-steps", "1536", "--rollout", "32", "--run-dir", str(tmp_path), *TINY, *variant])
    log = rows(stats["run_dir"])
    assert len(log) == 4
    assert all(math.isfinite(float(r["value_loss"])) and math.isfinite(float(r["policy_loss"])) for r in log)


class _Recording:
    """Delegates to a VecEnv and keeps, per step, the contract's collision term and what the
    step left behind (the last observation of an episode that ended, and who flew)."""

    def __init__(self, env):
        self.env, self.drones, self.terms, self.after = env, env.drones, [], []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, a):
        import numpy as np

        out = self.env.step(a)
        self.terms.append(out[2][:, runs.COLLISION_TERM].copy())
        ended = np.repeat(out[6], self.drones)[:, None, None]
        self.after.append((np.where(ended, self.env.final_obs, out[0]), out[5].copy()))
        return out


def _fly_pair(seed, actions_seed, shaping, full_speed=False):
    """Two identical 50% forests flown with the same random actions for 80 steps through
    `train.env_step`, the first unpriced, the second with `shaping` (its keyword args);
    returns the two recordings and their rollout rows (rewards, ends, actives, truncs)."""
    import numpy as np
    import torch

    import swarmpilot_sitl as sim

    envs = [_Recording(sim.VecEnv(["forest"], [50.0], num_envs=2, drones=4, seed=seed)) for _ in range(2)]
    for e in envs:
        e.env.reset()
    A, T = envs[0].env.num_agents, 80
    bufs = [[torch.zeros(T, A) for _ in range(4)] for _ in envs]
    age = torch.zeros(A, dtype=torch.long)
    rng = np.random.default_rng(actions_seed)
    for t in range(T):
        a = torch.from_numpy(rng.uniform(-1, 1, (A, 3)).astype(np.float32))
        if full_speed:
            a[:, :2] = torch.sign(a[:, :2])
        train.env_step(envs[0], a, t, *bufs[0], age)
        train.env_step(envs[1], a, t, *bufs[1], age, **shaping)
    return envs, bufs


def test_contact_penalty_prices_each_new_contact_and_nothing_else():
    """Two identical environments flown identically into a dense forest: the shaped reward
    is the contract's minus the penalty times that step's new contacts (read from the
    contract's own collision term), and nothing else in the rollout changes."""
    import numpy as np
    import torch

    # Full speed: contacts are certain in 50% forest.
    envs, bufs = _fly_pair(3, 0, {"contact_penalty": 10.0}, full_speed=True)
    new_contacts = -torch.from_numpy(np.stack(envs[0].terms))  # the contract pays -1 each
    assert torch.equal(new_contacts, -torch.from_numpy(np.stack(envs[1].terms))), "same flights"
    assert new_contacts.sum() >= 5, "the flight should touch something"
    assert torch.allclose(bufs[0][0] - bufs[1][0], 10.0 * new_contacts, atol=1e-4)
    for k in (1, 2, 3):  # ends, actives, truncations are untouched
        assert torch.equal(bufs[0][k], bufs[1][k])


def test_resume_continues_from_the_checkpoint(tmp_path):
    common = ["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
              "--run-dir", str(tmp_path), "--checkpoint-every", "1", *TINY]
    import torch

    first = train.main([*common, "--total-steps", "128"])
    ck = f"{first['run_dir']}/checkpoint.pt"
    assert torch.load(ck, weights_only=False)["opt"]["param_groups"][0]["lr"] == 5e-4
    # A fine-tune's smaller --lr wins over the rate saved in Adam's state, --reset-std sets its
    # exploration noise, and --keep-every keeps every 2nd checkpoint under its agent-step count.
    train.main([*common, "--total-steps", "256", "--resume", ck, "--lr", "1e-4", "--keep-every", "2",
                "--reset-std", "0.3"])
    log = rows(first["run_dir"])
    assert [int(r["iteration"]) for r in log] == [1, 2, 3, 4]
    assert int(log[-1]["global_step"]) == 256
    tuned = torch.load(ck, weights_only=False)
    assert tuned["opt"]["param_groups"][0]["lr"] == 1e-4
    # Two iterations of 1e-4 steps move it by at most 8 x 1e-4 from log(0.3) = -1.20.
    assert torch.allclose(tuned["net"]["log_std"], torch.full((3,), math.log(0.3)), atol=2e-3)
    kept = sorted(p.name for p in Path(first["run_dir"]).glob("ck-*.pt"))
    assert kept == ["ck-256.pt"], "iteration 3 (192 steps) is not a 2nd checkpoint"
    assert torch.load(Path(first["run_dir"]) / "ck-256.pt", weights_only=False)["global_step"] == 256


def test_a_fine_tune_with_other_flags_is_a_second_stage_in_the_card(tmp_path):
    import tomllib

    import torch

    from tools.trainer.card import write_card

    common = ["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
              "--checkpoint-every", "1", *TINY]
    first = train.main([*common, "--run-dir", str(tmp_path / "a"), "--total-steps", "128"])
    ck = f"{first['run_dir']}/checkpoint.pt"
    train.main([*common, "--run-dir", str(tmp_path / "a"), "--total-steps", "256", "--resume", ck])
    stages = torch.load(ck, weights_only=False)["stages"]
    assert [(s["from"], s["to"]) for s in stages] == [(0, 256)], "same flags: the same stage"
    tuned = train.main([*common, "--run-dir", str(tmp_path / "b"), "--total-steps", "384", "--resume", ck,
                        "--contact-penalty", "5"])
    ck2 = torch.load(f"{tuned['run_dir']}/checkpoint.pt", weights_only=False)
    assert [(s["from"], s["to"]) for s in ck2["stages"]] == [(0, 256), (256, 384)]
    assert "--contact-penalty 5" in ck2["stages"][1]["command"]
    assert "--contact-penalty 0.0 " in ck2["stages"][0]["command"], "an explicit zero is recorded"
    out = tmp_path / "card"
    out.mkdir()
    write_card(out, ck2, sim_layout(), (1, 20, 5, 31))
    card = tomllib.loads((out / "model.toml").read_text())
    assert card["training"]["command"] == ck2["stages"][1]["command"]
    assert [s["to_agent_steps"] for s in card["training"]["stages"]] == [256, 384]


def test_a_resume_on_a_newer_task_contract_is_a_stage_of_its_own(tmp_path):
    """The same flags on another contract (v1's rays were blind to tops below the drone) are
    not the same training: the resumed run starts a stage, and the card's `task_version` is
    the contract the model was last trained on."""
    import tomllib

    import swarmpilot_sitl as sim
    import torch

    from tools.trainer.card import write_card

    common = ["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
              "--checkpoint-every", "1", *TINY]
    first = train.main([*common, "--run-dir", str(tmp_path / "a"), "--total-steps", "128"])
    ck_path = Path(first["run_dir"]) / "checkpoint.pt"
    ck = torch.load(ck_path, weights_only=False)
    assert [s["task_version"] for s in ck["stages"]] == [sim.TASK_VERSION]
    # As a checkpoint trained before v2 recorded it: no version is v1.
    del ck["stages"][0]["task_version"]
    torch.save(ck, ck_path)
    tuned = train.main([*common, "--run-dir", str(tmp_path / "b"), "--total-steps", "256", "--resume", str(ck_path)])
    ck2 = torch.load(f"{tuned['run_dir']}/checkpoint.pt", weights_only=False)
    assert [(s["from"], s["to"]) for s in ck2["stages"]] == [(0, 128), (128, 256)]
    assert ck2["stages"][0]["flags"] == ck2["stages"][1]["flags"], "the same flags"

    def card_version(c: dict, name: str) -> int:
        out = tmp_path / name
        out.mkdir()
        write_card(out, c, sim_layout(), (1, 20, 5, 31))
        return tomllib.loads((out / "model.toml").read_text())["task_version"]

    assert card_version(ck, "v1") == 1
    assert card_version(ck2, "v2") == sim.TASK_VERSION


def sim_layout():
    import swarmpilot_sitl as sim

    return sim.task_layout()


def test_export_round_trip_matches_onnxruntime_and_writes_the_card(tmp_path, monkeypatch):
    import json
    import tomllib

    import numpy as np
    import onnxruntime as ort
    from tools.trainer import export, halves

    stats = train.main(["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
                        "--total-steps", "64", "--run-dir", str(tmp_path), *TINY, "--temporal", "window"])
    out = tmp_path / "model"
    export.main([f"{stats['run_dir']}/checkpoint.pt", str(out)])
    f = json.loads((out / "fixture.json").read_text())
    sess = ort.InferenceSession(str(out / "model.onnx"))
    obs = np.array(f["obs"], np.float32).reshape(f["obs_shape"])
    mask = np.array(f["step_mask"], np.float32).reshape(f["step_mask_shape"])
    assert mask.min() == 0.0, "the fixture exercises short windows"
    action, value = sess.run(None, {"obs": obs, "step_mask": mask})
    assert np.abs(action - np.array(f["action"]).reshape(action.shape)).max() < 1e-4
    assert np.abs(value - np.array(f["value"])).max() < 1e-4
    # A different batch size through the dynamic axis.
    a3, _ = sess.run(None, {"obs": obs[:3], "step_mask": mask[:3]})
    assert np.abs(a3 - action[:3]).max() < 1e-5
    # The Rust side parses the card (tests/models/); here check what it will read.
    card = (out / "model.toml").read_text()
    assert "task_version = 2\n" in card and "obs_shape = [-1, 20, 5, 31]" in card
    assert 'command = "python -m tools.trainer.train' in card
    # The split halves give the same answer: encode every real step once, then the heads.
    enc = ort.InferenceSession(str(out / "encoder.onnx"))
    heads = ort.InferenceSession(str(out / "heads.onnx"))
    b, l, t, d = obs.shape
    codes = enc.run(None, {"step": obs.reshape(b * l, t, d)})[0].reshape(b, l, -1)
    codes[mask < 0.5] = 123.0  # masked steps' codes must not matter
    a2, v2 = heads.run(None, {"codes": codes, "step_mask": mask})
    assert np.abs(a2 - action).max() < 1e-5 and np.abs(v2 - value).max() < 1e-4
    assert '[split]' in card and f"code_width = {codes.shape[-1]}" in card
    # A row is the code, then the per-step terms of the heads (halves.step_terms).
    assert 'code_parts = ["code", "qkv", "actor", "critic"]' in card
    # The attention clamp's margin is measured and stated; past half the bound, no export.
    split = tomllib.loads(card)["split"]
    assert 0.0 < split["largest_score"] <= split["score_bound"] / 2 == halves.SCORE_BOUND / 2, split
    monkeypatch.setattr(halves, "SCORE_BOUND", split["largest_score"])
    with pytest.raises(SystemExit, match="past half"):
        export.main([f"{stats['run_dir']}/checkpoint.pt", str(tmp_path / "refused")])
    assert not (tmp_path / "refused").exists(), "a refused export writes nothing"


@pytest.mark.parametrize("width,heads,layers,length", [(24, 2, 1, 20), (48, 6, 2, 20), (30, 3, 3, 20), (48, 6, 2, 5)])
def test_exported_attention_computes_what_pytorch_encoder_does(width, heads, layers, length):
    """halves.last_query (written out for tract's costs: see halves.attend) gives the
    PyTorch encoder's output at one position, with padded keys, for any query position,
    head count and depth, over a window (20 steps) or a step's tokens (5)."""
    import torch
    from tools.trainer import halves
    from tools.trainer.networks import encoder

    torch.manual_seed(width + layers)
    enc = encoder(width, heads, layers).eval()
    x = torch.randn(7, length, width) * 2.0
    pad = torch.rand(7, length) < 0.4
    pad[:, length - 1] = False  # the current step (a step's ego token) is always real
    pad[0] = False  # and one window is full
    with torch.no_grad():
        full = enc(x, src_key_padding_mask=pad)
        for at in (0, length // 3, length - 1):
            got = halves.last_query(enc, x, pad, at)
            assert torch.allclose(got, full[:, at], atol=1e-5), (got - full[:, at]).abs().max()
            # The first layer's projections given ready, as the heads get them.
            qkv = torch.nn.functional.linear(x, *halves._in_proj_of(enc.layers[0].self_attn))
            got = halves.last_query(enc, x, pad, at, first_qkv=qkv)
            assert torch.allclose(got, full[:, at], atol=1e-5), (got - full[:, at]).abs().max()


def test_exported_normaliser_computes_what_the_network_does():
    """halves.normalise (one matmul and a clamp) is networks.Normaliser: scaled and shifted
    features, clamped to +-10, flags passed through."""
    import torch
    from tools.trainer import halves
    from tools.trainer.networks import FLAGS, Normaliser

    torch.manual_seed(3)
    norm = Normaliser(31)
    norm.update(torch.randn(500, 31) * 4.0 + 2.0)
    x = torch.randn(64, 5, 31) * 30.0  # far outside the statistics: the clamp acts
    x[..., list(FLAGS)] = (torch.rand(64, 5, len(FLAGS)) < 0.5).float()
    with torch.no_grad():
        want, got = norm(x), halves.normalise(norm, x)
    assert (want.abs() == 10.0).any() and torch.equal(got[..., list(FLAGS)], x[..., list(FLAGS)])
    assert torch.allclose(got, want, atol=1e-5), (got - want).abs().max()


@pytest.mark.parametrize("variant", [["--no-spatial", "--temporal", "window"], ["--temporal", "gru"],
                                     ["--no-residual", "--temporal", "window"]])
def test_every_ablation_exports_split_halves_that_tract_runs(tmp_path, variant):
    """Each ablation of the window reading (and the GRU) exports split halves that agree
    with its one graph (onnxruntime), and the Rust runtime loads and runs them. No variant's
    heads read the ego token: the residual link's share of the heads is one of the per-step
    terms the encoder computes."""
    import json
    import os
    import subprocess
    from pathlib import Path

    import numpy as np
    import onnxruntime as ort
    from tools.trainer import export

    stats = train.main(["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
                        "--total-steps", "64", "--run-dir", str(tmp_path), *TINY, *variant])
    out = tmp_path / "model"
    export.main([f"{stats['run_dir']}/checkpoint.pt", str(out)])
    f = json.loads((out / "fixture.json").read_text())
    obs = np.array(f["obs"], np.float32).reshape(f["obs_shape"])
    mask = np.array(f["step_mask"], np.float32).reshape(f["step_mask_shape"])
    action = np.array(f["action"], np.float32).reshape(f["action_shape"])
    enc = ort.InferenceSession(str(out / "encoder.onnx"))
    heads = ort.InferenceSession(str(out / "heads.onnx"))
    b, l, t, d = obs.shape
    codes = enc.run(None, {"step": obs.reshape(b * l, t, d)})[0].reshape(b, l, -1)
    # The heads read each step's row only: the residual link's ego term is a per-step term.
    assert [i.name for i in heads.get_inputs()] == ["codes", "step_mask"]
    a2, _ = heads.run(None, {"codes": codes, "step_mask": mask})
    assert np.abs(a2 - action).max() < 1e-5
    binary = Path(os.environ.get("CARGO_TARGET_DIR", Path(__file__).resolve().parents[3] / "target")) / "release" / "swarmpilot"
    res = subprocess.run([str(binary), "bench-policy", "--model", str(out), "--drones", str(b), "--ticks", "3"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["split"] is True and report["ticks"] == 3, report


def test_a_checkpoint_resumed_in_place_is_one_stage(tmp_path):
    """A pre-stages checkpoint whose --resume names its own file (a run resumed in place)
    is one stage, not an endless chain."""
    import torch

    path = tmp_path / "checkpoint.pt"
    ck = {"args": {"algo": "dtppo", "resume": str(path), "total_steps": 10}, "global_step": 100}
    torch.save(ck, path)
    assert [(s["from"], s["to"]) for s in lineage.stages_of(ck)] == [(0, 100)]


def test_a_curve_holds_one_row_per_iteration_up_to_its_checkpoint(tmp_path):
    """A run stopped between checkpoints wrote rows that its resumed run wrote again: the
    card's [curve] reads the resumed rows, and none past the checkpoint."""
    from tools.trainer.card import curve_summary

    path = tmp_path / "progress.csv"
    lines = ["iteration,global_step,episodic_return,success_rate"]
    lines += [f"{i},{64 * i},{i}.0,0.{i}" for i in range(1, 6)]  # stopped after 5, checkpoint at 3
    lines += [f"{i},{64 * i},{i}.5,0.0" for i in range(4, 7)]  # resumed from 3, checkpoint at 6
    path.write_text("\n".join(lines) + "\n")
    rows = runs.progress_rows(path, 320)
    assert [r["global_step"] for r in rows] == ["64", "128", "192", "256", "320"]
    assert [r["episodic_return"] for r in rows[3:]] == ["4.5", "5.5"], "the resumed run's rows win"
    assert len(runs.progress_rows(path)) == 6
    curve = "\n".join(curve_summary(path, 320))
    assert "best = { agent_steps = 192, success_rate = 0.300" in curve, curve
    assert "last = { agent_steps = 320, success_rate = 0.000, episodic_return = 5.5 }" in curve, curve


def test_a_resumed_run_with_other_steps_per_iteration_replaces_every_row_after_its_start(tmp_path):
    """Rows from the resumed run's first iteration on are its own, even where its steps per
    iteration differ; a row cut short by a killed process is skipped."""
    path = tmp_path / "progress.csv"
    lines = ["iteration,global_step,episodic_return,success_rate"]
    lines += [f"{i},{64 * i},{i}.0,0.1" for i in range(1, 6)]  # checkpoint at 3, stopped after 5
    lines += ["6,3"]  # the killed process's last, torn row
    lines += [f"{i},{192 + 128 * (i - 3)},{i}.5,0.2" for i in range(4, 6)]  # resumed: 128 per iteration
    path.write_text("\n".join(lines) + "\n")
    rows = runs.progress_rows(path)
    assert [r["global_step"] for r in rows] == ["64", "128", "192", "320", "448"]
    assert [r["episodic_return"] for r in rows[3:]] == ["4.5", "5.5"]
    assert [r["global_step"] for r in runs.progress_rows(path, 320)] == ["64", "128", "192", "320"]


def test_a_checkpoint_save_that_fails_leaves_the_last_one_whole(tmp_path):
    """A save cut short (here: an object pickle refuses) must not cost the run its last
    checkpoint: it is written aside and renamed over it only once whole."""
    import torch

    path = tmp_path / "checkpoint.pt"
    runs.save_checkpoint({"iteration": 1, "w": torch.ones(3)}, path)
    with pytest.raises(Exception):
        runs.save_checkpoint({"iteration": 2, "w": torch.ones(3), "bad": lambda: 0}, path)
    assert torch.load(path, weights_only=False)["iteration"] == 1
