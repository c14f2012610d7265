"""lewam.robotwin as RoboTwin's evaluation worker drives it, against a fake task_env."""
import json

import numpy as np
import pytest

import lewam
from lewam import robotwin
from conftest import images


class FakeTaskEnv:
    def __init__(self):
        self.actions = []

    def take_action(self, action, action_type="qpos"):
        self.actions.append((np.array(action, copy=True), action.dtype, action.shape, action_type))


def observation(seed):
    head, left, right = images(seed)
    return {"observation": {"head_camera": {"rgb": head}, "left_camera": {"rgb": left},
                            "right_camera": {"rgb": right}}}


@pytest.fixture
def args(tmp_path, demo):
    n = lewam.inspect(demo)["config"]["predictor"]["num_tasks"]
    tasks = tmp_path / "task_name_to_id.json"
    tasks.write_text(json.dumps({f"task{i}_name": i for i in range(n)}))
    return {"ckpt_setting": demo, "task_name": "task1_name", "task_name_to_id_path": str(tasks),
            "replan_steps": 24, "diffusion_shift": 1.0, "generator_seed": 42, "backend": "cpu", "threads": 2}


def drive(model, env, steps, seed0=100):
    """The worker's loop: an observation only when the policy asks for one."""
    asked = []
    for k in range(steps):
        obs = observation(seed0 + k) if model.should_request_observation() else None
        asked.append(obs is not None)
        robotwin.eval(env, model, obs)
    return asked


def test_chunks_of_replan_steps_as_float64_qpos(args, demo):
    model = robotwin.get_model(args)
    env = FakeTaskEnv()
    asked = drive(model, env, 50)
    assert [i for i, a in enumerate(asked) if a] == [0, 24, 48]
    assert len(env.actions) == 50
    for action, dtype, shape, kind in env.actions:
        assert dtype == np.float64 and shape == (14,) and kind == "qpos"
    # Exactly the runtime's chunk rows, in order: the first observation (seed 100) with the seed-42 noise stream.
    ref = lewam.Policy(demo, backend="cpu", noise_seed=42)
    first = ref.infer(*images(100), 1)
    second = ref.infer(*images(124), 1)
    got = np.stack([a for a, *_ in env.actions])
    assert np.array_equal(got[:24], first[:24].astype(np.float64))
    assert np.array_equal(got[24:48], second[:24].astype(np.float64))


def test_reset_model_restarts_the_noise_stream(args):
    model = robotwin.get_model(args)
    env1, env2 = FakeTaskEnv(), FakeTaskEnv()
    drive(model, env1, 30)
    robotwin.reset_model(model)
    assert model.should_request_observation()
    drive(model, env2, 30)
    a1 = np.stack([a for a, *_ in env1.actions])
    a2 = np.stack([a for a, *_ in env2.actions])
    assert np.array_equal(a1, a2)
    # Without the reset the stream goes on: the second episode's first chunk differs.
    env3 = FakeTaskEnv()
    drive(model, env3, 24)
    assert not np.array_equal(np.stack([a for a, *_ in env3.actions]), a1[:24])


def test_observation_required_when_replanning(args):
    model = robotwin.get_model(args)
    with pytest.raises(ValueError, match="new observation is required"):
        model.step(FakeTaskEnv(), None)


def test_configuration_mismatches_are_refused(args, tmp_path, demo):
    with pytest.raises(ValueError, match="replan_steps must be within"):
        robotwin.get_model({**args, "replan_steps": 33})
    with pytest.raises(ValueError, match="re-export with lewam-export --shift 3.0"):
        robotwin.get_model({**args, "diffusion_shift": 3.0})
    with pytest.raises(ValueError, match="not in"):
        robotwin.get_model({**args, "task_name": "unknown_task"})
    stats = lewam.inspect(demo)["action_stats"]
    good = tmp_path / "stats.json"
    good.write_text(json.dumps({"action": {"default": {"global_mean": stats["mean"], "global_std": stats["std"]}}}))
    robotwin.get_model({**args, "dataset_stats_path": str(good)})
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps({"action": {"default": {"global_mean": [0.0] * 14, "global_std": stats["std"]}}}))
    with pytest.raises(ValueError, match="re-export with lewam-export --stats"):
        robotwin.get_model({**args, "dataset_stats_path": str(bad)})
