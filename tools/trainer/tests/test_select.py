"""tools.trainer.select: kept checkpoints and baselines flown on the same held-out episodes,
ranked by clean success (reached the goal without touching anything)."""
import csv

from tools.trainer import select, train

TINY = ["--width", "24", "--heads", "2", "--layers", "1", "--quiet"]


def test_select_exports_every_kept_checkpoint_and_ranks_by_clean_success(tmp_path):
    run = train.main(["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
                      "--run-dir", str(tmp_path / "runs"), "--checkpoint-every", "1", "--keep-every", "1",
                      "--total-steps", "128", *TINY])["run_dir"]
    out = tmp_path / "select"
    select.main([run, "--baseline", "zero", "--baseline", "potential-field", "--scenes", "empty", "--densities", "0",
                 "--episodes", "2", "--drones", "2", "--seed", "7", "--out", str(out)])
    with open(out / "select.csv", newline="") as f:
        rows = {r["model"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"ck-64", "ck-128", "zero", "potential-field"}
    assert [int(rows[m]["agent_steps"]) for m in ("ck-64", "ck-128")] == [64, 128]
    assert (out / "models" / "ck-128" / "model.onnx").is_file()
    # On an open arena the reference flies every drone home untouched; hovering reaches none.
    assert float(rows["potential-field"]["clean_success"]) == 1.0
    assert float(rows["zero"]["clean_success"]) == 0.0
    for r in rows.values():
        assert float(r["clean_success"]) <= float(r["success"])
    ranked = [float(r["clean_success"]) for r in rows.values()]
    assert ranked == sorted(ranked, reverse=True), "best first"
    assert "| potential-field | - | 100.0% |" in (out / "select.md").read_text()


def test_a_run_folder_without_kept_checkpoints_is_refused_before_any_work(tmp_path):
    import pytest

    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"")
    with pytest.raises(SystemExit, match=f"select: {run}: a folder without kept checkpoints"):
        select.main([str(run), "--out", str(tmp_path / "select")])
    assert not (tmp_path / "select").exists()
