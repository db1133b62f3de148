"""Training on a user's scene files beside the generated families, through the core's one
loader: a map's own drones or drones placed on it, and the loader's errors."""
import pytest
import swarmpilot_sitl as sim

from tools.trainer import offpolicy, train

MAP = """format = 1
name = "site"

[arena]
size_x = 60.0
size_y = 60.0
floor = 2.0
ceiling = 20.0
"""
PILLARS = "".join(f'\n[[obstacles]]\nshape = "cylinder"\nx = 30.0\ny = {e}\nradius = 1.5\nheight = 25.0\n'
                  for e in (10.0, 25.0, 40.0))


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_a_map_without_drones_gets_new_starts_every_episode(tmp_path):
    bare = write(tmp_path, "field.toml", MAP + PILLARS)
    env = sim.VecEnv([], [], num_envs=1, drones=3, seed=4, scene_files=[bare], task="max_steps = 5")
    starts = []
    for _ in range(3):
        obs = env.reset()
        starts.append(tuple(round(float(x), 3) for x in obs[:, 0, 2:5].ravel()))  # rel_pos to goal
    assert len(set(starts)) == 3, starts


def test_the_trainers_co_train_on_files_and_families(tmp_path):
    own = write(tmp_path, "yard.toml", MAP + PILLARS + "".join(
        f"\n[[drones]]\nstart = [5.0, {e}, 6.0]\ngoal = [55.0, {e}, 6.0]\n" for e in (18.0, 33.0)))
    bare = write(tmp_path, "field.toml", MAP + PILLARS)
    stats = train.main(["--scenes", "forest", "--densities", "25", "--scene-files", own, bare, "--drones", "2",
                        "--num-envs", "3", "--rollout", "16", "--total-steps", "96", "--width", "24", "--heads",
                        "2", "--layers", "1", "--threads", "1", "--quiet", "--run-dir", str(tmp_path / "ppo")])
    assert "_forest+yard+field_" in stats["run_dir"]
    stats = offpolicy.main(["--algo", "maddpg", "--scenes", "--scene-files", bare, "--drones", "2", "--num-envs",
                            "2", "--rollout", "16", "--total-steps", "64", "--learning-starts", "32",
                            "--batch-size", "16", "--width", "16", "--critic-width", "16", "--threads", "1",
                            "--quiet", "--run-dir", str(tmp_path / "off")])
    assert "_field_" in stats["run_dir"]


def test_bad_files_are_named_with_line_and_field(tmp_path):
    broken = write(tmp_path, "broken.toml", MAP.replace("size_x = 60.0", 'size_x = "wide"'))
    with pytest.raises(ValueError, match=r"broken\.toml.*size_x"):
        sim.VecEnv([], [], num_envs=1, drones=2, scene_files=[broken])
    two = write(tmp_path, "two.toml", MAP + "\n[[drones]]\nstart = [5.0, 20.0, 6.0]\ngoal = [55.0, 20.0, 6.0]\n")
    with pytest.raises(ValueError, match="places 1 drones, the environment has 2"):
        sim.VecEnv([], [], num_envs=1, drones=2, scene_files=[two])
