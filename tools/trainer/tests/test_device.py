"""--device: refused by name, before anything is written, where this torch cannot use it; on
a machine with CUDA (skipped elsewhere), every trainer trains there and its checkpoint
exports on CPU."""
import pytest
import torch

from tools.trainer import export, offpolicy, train

PPO = ["--scenes", "forest", "urban", "--densities", "25", "50", "--drones", "3", "--num-envs", "2",
       "--rollout", "16", "--total-steps", "192", "--width", "24", "--heads", "2", "--layers", "1",
       "--threads", "1", "--quiet"]
OFFPOLICY = ["--scenes", "forest", "urban", "--densities", "25", "50", "--drones", "3", "--num-envs", "2",
             "--rollout", "16", "--total-steps", "384", "--learning-starts", "96", "--batch-size", "48",
             "--width", "16", "--critic-width", "16", "--threads", "1", "--quiet"]
CUDA = torch.cuda.is_available()


def absent_gpu() -> str:
    """A CUDA device this machine does not have."""
    return f"cuda:{torch.cuda.device_count()}" if CUDA else "cuda"


@pytest.mark.parametrize("device, says", [(absent_gpu(), "CUDA device"), ("mps", "cpu or cuda"),
                                          ("gpu0", "--device gpu0")])
@pytest.mark.parametrize("main, flags", [(train.main, PPO), (offpolicy.main, OFFPOLICY)])
def test_a_device_this_torch_cannot_use_is_refused_before_a_run_starts(tmp_path, main, flags, device, says):
    with pytest.raises(SystemExit, match=says) as e:
        main([*flags, "--device", device, "--run-dir", str(tmp_path)])
    assert f"--device {device}" in str(e.value)
    assert not list(tmp_path.iterdir()), "refused before any run folder"


@pytest.mark.parametrize("main, flags", [(train.main, PPO), (offpolicy.main, OFFPOLICY)])
def test_one_gpu_index_for_every_torchrun_rank_is_refused(tmp_path, monkeypatch, main, flags):
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(SystemExit, match="bare 'cuda'"):
        main([*flags, "--device", "cuda:0", "--run-dir", str(tmp_path)])
    assert not list(tmp_path.iterdir()), "refused before any run folder"


@pytest.mark.skipif(not CUDA, reason="no CUDA device here")
@pytest.mark.parametrize("main, flags", [
    (train.main, [*PPO, "--temporal", "causal", "--goal-features", "--brake", "--brake-drones"]),
    (train.main, [*PPO, "--temporal", "window"]),
    (train.main, [*PPO, "--algo", "mappo"]),
    (offpolicy.main, [*OFFPOLICY, "--algo", "maddpg", "--brake"]),
    (offpolicy.main, [*OFFPOLICY, "--algo", "mardpg"]),
])
def test_training_on_cuda_keeps_its_weights_there_and_exports_on_cpu(tmp_path, main, flags):
    stats = main([*flags, "--device", "cuda", "--run-dir", str(tmp_path)])
    ck = torch.load(f"{stats['run_dir']}/checkpoint.pt", weights_only=False)
    assert all(t.is_cuda for t in ck["net"].values()), "trained on the GPU"
    # The run leaves no default device behind: the export in the same process is on CPU.
    model, _ = export.deployed(f"{stats['run_dir']}/checkpoint.pt")
    assert all(not p.is_cuda for p in model.parameters())
    # A second run resumes the GPU checkpoint on the CPU.
    main([*flags, "--run-dir", str(tmp_path / "cpu"), "--resume", f"{stats['run_dir']}/checkpoint.pt",
          "--total-steps", str(2 * int(flags[flags.index("--total-steps") + 1]))])
