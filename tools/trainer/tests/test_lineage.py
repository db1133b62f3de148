"""tools.trainer.lineage: recorded commands say every flag's value, and checkpoints written
before the retired shaping flags went still resume as the stage they were."""
import torch

from tools.trainer import lineage, train

TINY = ["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
        "--checkpoint-every", "1", "--width", "24", "--heads", "2", "--layers", "1", "--quiet"]


def test_a_recorded_command_keeps_explicit_zeros():
    a = {"algo": "dtppo", "scenes": ["forest"], "scene_files": [], "densities": [25.0], "task": "",
         "entropy_coef": 0.0, "threads": 0, "brake": False, "goal_features": True,
         "quiet": True, "resume": "ck.pt", "run_dir": "runs", "device": "cuda"}
    command = lineage.command_of(a)
    assert command == ("python -m tools.trainer.train --algo dtppo --scenes forest --densities 25 "
                       "--entropy-coef 0.0 --threads 0 --goal-features")
    # A stage's key leaves zeros out, as the keys checkpoints recorded always did.
    assert "--entropy-coef" not in lineage.stage_key(a)


def test_the_retired_shaping_flags_leave_commands_where_they_did_nothing():
    old = {"algo": "dtppo", "contact_penalty": 10.0, "proximity_penalty": 0.0, "proximity_range": 1.5,
           "ttc_penalty": 0.0, "ttc_horizon": 1.0}
    assert lineage.command_of(old) == "python -m tools.trainer.train --algo dtppo --contact-penalty 10.0"
    # Where a penalty was on, the command says what ran.
    shaped = {**old, "proximity_penalty": 0.5}
    assert "--proximity-penalty 0.5 --proximity-range 1.5" in lineage.command_of(shaped)
    key = lineage.stage_key(old)
    recorded = {"flags": key.replace("10.0", "10.0 --proximity-range 1.5 --ttc-horizon 1.0"), "task_version": 2}
    assert lineage.same_stage(recorded, key)
    recorded["flags"] = key.replace("10.0", "10.0 --proximity-penalty 0.5 --proximity-range 1.5")
    assert not lineage.same_stage(recorded, key)


def test_a_checkpoint_from_before_the_retired_flags_resumes_as_its_stage(tmp_path):
    """A checkpoint whose arguments still hold proximity_*/ttc_* at their defaults, and whose
    stage recorded them, resumes with the same flags as the same stage."""
    first = train.main([*TINY, "--run-dir", str(tmp_path), "--total-steps", "64"])
    path = f"{first['run_dir']}/checkpoint.pt"
    ck = torch.load(path, weights_only=False)
    ck["args"].update(proximity_penalty=0.0, proximity_range=1.5, ttc_penalty=0.0, ttc_horizon=1.0)
    for stage in ck["stages"]:
        stage["flags"] = stage["flags"].replace(" --width", " --proximity-range 1.5 --ttc-horizon 1.0 --width")
        assert "--proximity-range 1.5" in stage["flags"]
    torch.save(ck, path)
    train.main([*TINY, "--run-dir", str(tmp_path), "--total-steps", "128", "--resume", path])
    again = torch.load(path, weights_only=False)
    assert [(s["from"], s["to"]) for s in again["stages"]] == [(0, 128)]
    assert "proximity_range" not in again["args"] and "--proximity" not in again["stages"][0]["command"]


def test_a_mappo_run_records_no_dtppo_flag_and_its_older_stages_still_match():
    a = {"algo": "mappo", "contact_penalty": 10.0, "predictor_coef": 0.01, "width": 150, "heads": 6,
         "layers": 3, "no_spatial": False, "temporal": "causal", "no_residual": False, "seed": 1}
    command = lineage.command_of(a)
    assert command == "python -m tools.trainer.train --algo mappo --contact-penalty 10.0 --seed 1"
    key = lineage.stage_key(a)
    # Stages recorded before held them (the window reading under its old name too).
    old = key.replace(" --seed", " --predictor-coef 0.01 --width 150 --heads 6 --layers 3 --temporal transformer --seed")
    assert lineage.same_stage({"flags": old, "task_version": 2}, key)
    assert not lineage.same_stage({"flags": old.replace("10.0", "5.0"), "task_version": 2}, key)
    # DTPPO's own commands keep them.
    assert "--width 150 --heads 6 --layers 3 --temporal causal" in lineage.command_of({**a, "algo": "dtppo"})


def test_every_command_a_model_card_records_still_parses():
    """A card's commands are how its model is reproduced (README, the model READMEs)."""
    import shlex
    import tomllib
    from pathlib import Path

    from tools.trainer import offpolicy, runs
    root = Path(__file__).resolve().parents[3]
    cards = [*root.glob("models/*/model.toml"), *root.glob("docs/results/models/*/model.toml"),
             *root.glob("tests/fixtures/models/*/model.toml")]
    checked = 0
    for card in cards:
        t = tomllib.loads(card.read_text()).get("training", {})
        for command in [t.get("command"), *(s["command"] for s in t.get("stages", []))]:
            if not command or not command.startswith("python -m tools.trainer."):
                continue
            words = shlex.split(command)
            script = {"tools.trainer.train": train, "tools.trainer.offpolicy": offpolicy}[words[2]]
            runs.parse_args(words[3:], script.Args, "")  # argparse exits on a flag it lacks
            checked += 1
    assert checked > 10, checked
