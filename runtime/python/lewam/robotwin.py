"""RoboTwin policy module for an exported .lwm file (docs/python.md, "RoboTwin").

The interface RoboTwin's evaluation worker drives: get_model(args) returns a policy object on which it calls
reset() per episode, should_request_observation() before each step and step(task_env, observation), with
observation None while queued actions remain; eval() and reset_model() are the module-level spellings. The three
cameras go to the runtime in head, left, right order; the runtime composes the triplet canvas itself. Each
observation yields one chunk, of which the first replan_steps actions are executed, one per step, as absolute qpos.
"""
from collections import deque
import json
from pathlib import Path

import numpy as np

import lewam

CAMERAS = ("head_camera", "left_camera", "right_camera")


def load_action_stats(stats_path):
    """(mean, std) as float32, std clipped below at 1e-6: what the file stores for the same statistics."""
    path = Path(stats_path)
    if not path.exists():
        raise FileNotFoundError(f"Missing RoboTwin stats file: {path}")
    if path.suffix == ".npz":
        stats = np.load(path)
        mean, std = stats["action_mean"], stats["action_std"]
    elif path.suffix == ".json":
        stats = json.loads(path.read_text())["action"]["default"]
        mean, std = stats["global_mean"], stats["global_std"]
    else:
        raise ValueError(f"Unsupported RoboTwin stats format: {path}")
    mean = np.asarray(mean, dtype=np.float64).astype(np.float32)
    std = np.clip(np.asarray(std, dtype=np.float64), 1e-6, None).astype(np.float32)
    return mean, std


def _check_stats(path, stats_path):
    """The file's de-normalisation is baked in at export; different statistics need a re-export, not a silent mix."""
    stored = lewam.inspect(path, verify_checksums=False)["action_stats"]
    mean, std = load_action_stats(stats_path)
    same = (mean.shape == (len(stored["mean"]),) and std.shape == (len(stored["std"]),)
            and np.array_equal(mean, np.asarray(stored["mean"], dtype=np.float32))
            and np.array_equal(std, np.asarray(stored["std"], dtype=np.float32)))
    if not same:
        raise ValueError(f"{stats_path}: these action statistics differ from the ones {path} was exported with; "
                         f"re-export with lewam-export --stats {stats_path}")


class LeWAMRobotWinPolicy:
    def __init__(self, policy, task_id, replan_steps=24, generator_seed=42):
        self.policy = policy
        self.task_id = task_id
        self.replan_steps = int(replan_steps)
        if not 1 <= self.replan_steps <= policy.horizon:
            raise ValueError(f"replan_steps must be within [1, {policy.horizon}].")
        self.generator_seed = int(generator_seed)
        self.pending_actions = deque()
        self.reset()

    def reset(self):
        # The same noise stream every episode, independent of what ran before.
        self.pending_actions.clear()
        self.policy.reseed_noise(self.generator_seed)

    def should_request_observation(self):
        return not self.pending_actions

    def step(self, task_env, observation):
        if not self.pending_actions:
            if observation is None:
                raise ValueError("A new observation is required when replanning.")
            cameras = observation["observation"]
            head, left, right = (cameras[name]["rgb"] for name in CAMERAS)
            actions = self.policy.infer(head, left, right, self.task_id)
            self.pending_actions.extend(actions[:self.replan_steps].astype(np.float64))
        task_env.take_action(self.pending_actions.popleft(), action_type="qpos")


def get_model(args):
    """args: ckpt_setting (the .lwm), task_name, task_name_to_id_path, and optionally dataset_stats_path,
    replan_steps (24), diffusion_shift (1.0), generator_seed (42), backend ("auto"), threads (0: one per core)."""
    path = str(args["ckpt_setting"])
    seed = int(args.get("generator_seed", 42))
    policy = lewam.Policy(path, backend=args.get("backend", "auto"), threads=int(args.get("threads", 0)),
                          noise_seed=seed)
    task_ids = json.loads(Path(args["task_name_to_id_path"]).read_text())
    task_name = args["task_name"]
    if task_name not in task_ids:
        raise ValueError(f"task {task_name!r} is not in {args['task_name_to_id_path']}")
    task_id = int(task_ids[task_name])
    if policy.task_names and policy.task_id(task_name) != task_id:
        raise ValueError(f"{path} names task {policy.task_id(task_name)} {task_name!r}, but "
                         f"{args['task_name_to_id_path']} gives it id {task_id}")
    shift = np.float32(args.get("diffusion_shift", 1.0))
    if shift != np.float32(policy.config["schedule"]["shift"]):
        raise ValueError(f"diffusion_shift {float(shift)}: {path} was exported with shift "
                         f"{policy.config['schedule']['shift']}; re-export with lewam-export --shift {float(shift)}")
    if args.get("dataset_stats_path"):
        _check_stats(path, args["dataset_stats_path"])
    return LeWAMRobotWinPolicy(policy, task_id, replan_steps=args.get("replan_steps", 24), generator_seed=seed)


def eval(task_env, model, observation):  # noqa: A001 - the name RoboTwin's harness calls
    model.step(task_env, observation)


def reset_model(model):
    model.reset()
