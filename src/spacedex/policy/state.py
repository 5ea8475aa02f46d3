"""StatePolicy: behaviour cloning from the simulator's exact target state (a diagnostic).

The learned controllers of docs/reproduce.md fail closed loop even on seen scenes. This policy
separates the two possible causes. It gets, instead of images and masks, the exact pose, size
and shelf layer of the current goal, read from the simulator at ``reset`` (privileged, like the
scripted expert), with the joints and the fingertip forces. An MLP regresses the whole chunk,
as joint targets or, with ``action_frame="site"``, as grasp-site poses from the target that
the expert's IK turns into joint targets (``spacedex.policy.site_frame``). If it grasps, the
images are what the vision controllers fail to read; if it does not, cloning these
demonstrations closed loop is the gap, whatever the encoder.

It is not the paper's controller and has no place on a real robot. Train it with
``spacedex train-state`` (below) and evaluate it like any checkpoint:
``spacedex eval --policy DIR``. What it found: docs/policy.md, "A privileged state reference".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from spacedex.config import Config, check, check_range
from spacedex.data.schema import ACTION_DIM, CATEGORIES, PROPRIO_DIM, TACTILE_DIM
from spacedex.errors import InputError, SpaceDexError
from spacedex.io import atomic_directory, atomic_write_json
from spacedex.outputs import check_replaceable, check_writable
from spacedex.perception.goal import GOAL_DIM
from spacedex.policy.site_frame import SITE_STEP_DIM, SiteFrame

STATE_TYPE = "spacedex-state"
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
# centre xyz, footprint half sizes x/y, height, board top, ceiling, lip height, divider,
# grasp side, category one-hot
TARGET_DIM = 11 + len(CATEGORIES)
HAND_DIM = 6  # grasp site position, and the target's centre in the grasp site's frame
ACTION_FRAMES = ("joint", "site")
# "state": the simulator's exact goal (target_state); "centre": its exact centre alone;
# "depth_point": only the 3-D point that a head camera's depth and the goal's mask give
# (depth_target), what a robot would have; "depth_state": the state with that point for its
# centre (how far the depth point's offset from the centre matters); "perceived": the goal
# vector of perception.goal (depth point and visible size, category from the name), all a
# robot has without the simulator's state.
TARGET_INPUTS = {
    "state": TARGET_DIM,
    "centre": 3,
    "depth_point": 3,
    "depth_state": TARGET_DIM,
    "perceived": GOAL_DIM,
}
DEPTH_SIZE = 64  # px: the depth and mask the point is measured on, at every reset


def target_state(env: Any) -> np.ndarray:
    """What the expert plans from, for the env's current goal: (TARGET_DIM,) float32."""
    from spacedex.expert.side_grasp import half_extents
    from spacedex.sim.scene import grasp_side
    from spacedex.sim.shelf import get_variant

    env = getattr(env, "unwrapped", env)
    w, d = env.world, env.data
    goal = w.scene.objects[env.goal_index]
    centre = d.xipos[w.object_body_ids[env.goal_index]]
    half_x, half_y = half_extents(goal.category, goal.extents, goal.yaw)
    layer = w.shelf.layer(goal.layer)
    variant = get_variant(w.scene.shelf_variant)
    return np.array(
        [
            *centre,
            half_x,
            half_y,
            goal.extents[2],
            layer.board_top_z,
            layer.ceiling_bottom_z,
            variant.lip_height,
            float(variant.divider),
            grasp_side(goal.category, goal.extents[2]),
            *(float(goal.category == c) for c in CATEGORIES),
        ],
        np.float32,
    )


def perceived_goal(env: Any, size: int = DEPTH_SIZE) -> np.ndarray:
    """(GOAL_DIM,) float32: the goal's ``perception.goal.goal_vector`` in the head view where
    its mask is largest, on a ``size``-pixel depth image and the segmentation mask."""
    from spacedex.data.goals import measure_goal

    return measure_goal(env, None, size)


def depth_target(env: Any, size: int = DEPTH_SIZE) -> np.ndarray:
    """(3,) float32: the goal's point (``perception.depth.mask_point``) of ``perceived_goal``."""
    return perceived_goal(env, size)[:3]


def hand_features(frame: SiteFrame, proprio: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(T, HAND_DIM): where the grasp site is, and where the target is seen from it, for each
    row of joints (``SiteFrame.poses``)."""
    pos, rot = frame.poses(np.asarray(proprio).reshape(-1, PROPRIO_DIM))
    seen = np.einsum("tji,tj->ti", rot, centre - pos)  # rot.T @ (centre - pos), per row
    return np.concatenate([pos, seen], 1).astype(np.float32)


def goal_inputs(env: Any, cfg: StatePolicyConfig) -> np.ndarray:
    """What the policy is told about its goal; its first three values are the point the
    hand features and the site frame are taken from (the centre, or the depth point)."""
    if cfg.target_inputs == "depth_point":
        return depth_target(env)
    if cfg.target_inputs == "perceived":
        return perceived_goal(env)
    state = target_state(env)
    if cfg.target_inputs == "depth_state":
        state[:3] = depth_target(env)
    return state[:3] if cfg.target_inputs == "centre" else state


@dataclasses.dataclass(frozen=True)
class StatePolicyConfig(Config):
    horizon: int = 32
    n_action_steps: int = 16
    hidden: int = 512
    layers: int = 3
    # Also give the grasp site's position and the target seen from it (wrist-centric, as the
    # paper's cross-attention): the MLP need not learn the arm's kinematics from the joints.
    hand_relative: bool = False
    # "joint": the chunk is the 22 joint targets minus the joints. "site": the grasp site's
    # pose from the target (SITE_STEP_DIM), turned into joint targets by the expert's own
    # differential IK with its shelf-clearance limit: the expert's waypoints are offsets from
    # the target, simple in that frame, while its joints are a path-dependent IK branch.
    action_frame: str = "joint"
    target_inputs: str = "state"  # TARGET_INPUTS
    n_obs_steps: int = 1  # the agent reads it; this policy sees the latest frame only

    def validate(self) -> None:
        check_range("horizon", self.horizon, 1)
        check_range("n_action_steps", self.n_action_steps, 1, self.horizon)
        check_range("hidden", self.hidden, 1)
        check_range("layers", self.layers, 1)
        check(self.n_obs_steps == 1, f"n_obs_steps={self.n_obs_steps}; this policy takes 1")
        check(
            self.action_frame in ACTION_FRAMES,
            f"action_frame={self.action_frame!r}: expected one of {ACTION_FRAMES}",
        )
        check(
            self.target_inputs in TARGET_INPUTS,
            f"target_inputs={self.target_inputs!r}: expected one of {sorted(TARGET_INPUTS)}",
        )

    @property
    def in_dim(self) -> int:
        target = TARGET_INPUTS[self.target_inputs]
        return target + PROPRIO_DIM + TACTILE_DIM + HAND_DIM * self.hand_relative

    @property
    def step_dim(self) -> int:
        return ACTION_DIM if self.action_frame == "joint" else SITE_STEP_DIM


class StatePolicy(nn.Module):
    """MLP from (target state, joints, tactile) to the chunk: joint targets relative to the
    joints, or grasp-site poses from the target (``action_frame``)."""

    def __init__(self, cfg: StatePolicyConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or StatePolicyConfig()
        dims = [cfg.in_dim] + [cfg.hidden] * cfg.layers
        blocks: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            blocks += [nn.Linear(a, b), nn.GELU()]
        self.net = nn.Sequential(*blocks, nn.Linear(dims[-1], cfg.horizon * cfg.step_dim))
        # Gaussian normalisation of inputs and outputs, fitted by train_state_policy.
        for name, n in (("x", cfg.in_dim), ("y", cfg.horizon * cfg.step_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_std", torch.ones(n))
        self._target: np.ndarray | None = None
        self._frame: SiteFrame | None = None  # the scene's kinematics, one per reset
        self._command: np.ndarray | None = None  # "site" frame: the last command executed

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, cfg.in_dim) raw inputs -> (B, horizon, step_dim) chunk: joint targets minus the
        joints ("joint"), or site rows minus the hand joints in the hand columns ("site")."""
        y = self.net((x - self.x_mean) / self.x_std) * self.y_std + self.y_mean
        return y.view(len(x), self.cfg.horizon, self.cfg.step_dim)

    # -- the agent's controller interface ----------------------------------------------------
    def reset(self, env: Any) -> None:
        """Read the current goal's state from the simulator (the agent's ``policy_context``)."""
        u = getattr(env, "unwrapped", env)
        if not hasattr(u, "world"):
            raise InputError(
                f"StatePolicy.reset needs the simulator env (privileged), got {type(env).__name__}"
            )
        self._target, self._command = goal_inputs(u, self.cfg), None
        if self.cfg.hand_relative or self.cfg.action_frame == "site":
            self._frame = SiteFrame(u.cfg, u.world.scene.shelf_variant)

    @torch.no_grad()
    def predict_chunk(self, obs: dict) -> np.ndarray:
        if self._target is None:
            raise InputError("call StatePolicy.reset(env) before predict_chunk(obs)")
        proprio = np.asarray(obs["proprio"], np.float32).reshape(-1, PROPRIO_DIM)[-1]
        tactile = np.asarray(obs["tactile"], np.float32).reshape(-1, TACTILE_DIM)[-1]
        parts = [self._target, proprio, tactile]
        if self.cfg.hand_relative:
            parts.append(hand_features(self._frame, proprio, self._target[:3])[0])
        x = torch.from_numpy(np.concatenate(parts))[None]
        chunk = self(x)[0].numpy()
        if self.cfg.action_frame == "joint":
            return (chunk + proprio[:ACTION_DIM]).astype(np.float32)
        # Chain from the command the last chunk's executed part ended on: the measured joints
        # lag it, and restarting from them every chunk would slow the arm.
        out = self._frame.decode(chunk, proprio, self._target[:3], self._command)
        self._command = out[self.cfg.n_action_steps - 1].copy()
        return out

    # -- checkpoints ---------------------------------------------------------------------------
    def save_pretrained(self, path: str | Path, extra: dict | None = None) -> Path:
        from safetensors.torch import save_file

        with atomic_directory(path, owned={CONFIG_NAME, WEIGHTS_NAME}) as tmp:
            state = {k: v.contiguous() for k, v in self.state_dict().items()}
            save_file(state, str(tmp / WEIGHTS_NAME))
            meta = {"type": STATE_TYPE, "config": self.cfg.to_dict(), **(extra or {})}
            atomic_write_json(tmp / CONFIG_NAME, meta)
        return Path(path)

    @classmethod
    def from_pretrained(cls, path: str | Path) -> StatePolicy:
        from safetensors.torch import load_file

        path = Path(path)
        meta = read_state_config(path)
        if meta is None:
            raise InputError(f"{path} holds no {STATE_TYPE} checkpoint ({CONFIG_NAME})")
        policy = cls(StatePolicyConfig.from_dict(meta["config"]))
        policy.load_state_dict(load_file(str(path / WEIGHTS_NAME)))
        return policy.eval()


def read_state_config(path: str | Path) -> dict | None:
    """The saved meta of a StatePolicy directory, or None for any other directory."""
    f = Path(path) / CONFIG_NAME
    try:
        meta = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) and meta.get("type") == STATE_TYPE else None


# -- training ----------------------------------------------------------------------------------
def _episode_arrays(
    reader: Any, env: Any, frame: SiteFrame, i: int, cfg: StatePolicyConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Inputs (T, in_dim) and chunks (T, horizon * step_dim) of episode ``i``. The inputs are
    its goal state at the start, rebuilt from its seed, then the joints, the tactile forces and
    (optionally) the hand features of each frame; actions past its end repeat its last, as in
    SequenceDataset (the scene by ``spacedex.data.goals.rebuild_first_frame``).
    """
    from spacedex.data.goals import rebuild_first_frame
    from spacedex.data.sequence import window_indices

    rebuild_first_frame(env, reader, i)
    u = env.unwrapped

    s, e = reader.episode_range(i)
    proprio = reader.low_dim["proprio"][s:e]
    action = np.asarray(reader.low_dim["action"][s:e])
    target = goal_inputs(u, cfg)
    parts = [np.tile(target, (e - s, 1)), proprio, reader.low_dim["tactile"][s:e]]
    if cfg.hand_relative:
        parts.append(hand_features(frame, proprio, target[:3]))
    rows = np.stack([window_indices(t, 0, e - s, 1, cfg.horizon)[1] for t in range(e - s)])
    if cfg.action_frame == "joint":
        y = action[rows] - proprio[:, None, :ACTION_DIM]
    else:
        y = frame.encode_windows(action, proprio, rows, target[:3])
    return np.concatenate(parts, 1), y.reshape(e - s, -1)


def training_arrays(
    data: str | Path | list,
    cfg: StatePolicyConfig,
    include_failures: bool = False,
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """(inputs (N, in_dim), chunks (N, horizon * step_dim)) of every frame of the successful
    demos of one or several datasets (and the failed ones, if asked)."""
    from tqdm import tqdm

    from spacedex.data.reader import DatasetReader
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    readers = [DatasetReader(d) for d in (data if isinstance(data, list | tuple) else [data])]
    jobs = [
        (r, i)
        for r in readers
        for i, m in enumerate(r.episodes)
        if m["success"] or include_failures
    ]
    if not jobs:
        what = "episode" if include_failures else "successful demonstration"
        raise InputError(f"{data} holds no {what} to train on")
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    frame = SiteFrame(env.unwrapped.cfg)  # the site pose does not depend on the shelf
    xs, ys = [], []
    try:
        for r, i in tqdm(jobs, desc="scenes", unit="ep", leave=False, disable=not progress):
            x, y = _episode_arrays(r, env, frame, i, cfg)
            xs.append(x)
            ys.append(y)
    finally:
        env.close()
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)


RESUME_EVERY = 1000  # training steps between saves of the resume state


def _work_dir(out: Path) -> Path:
    # Beside the checkpoint, which is swapped in whole at the end (io.atomic_directory).
    return out.with_name(f".{out.name}.train-state")


# Beside them: safetensors + JSON (spacedex.policy.training_state). The pickles of older
# versions (arrays.pt, resume.pt) are never opened.
ARRAYS_NAME, RESUME_NAME, OLD_RESUME_NAME = "arrays.safetensors", "resume.safetensors", "resume.pt"


def _cached_arrays(
    work: Path, key: dict, build: Callable[[], tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray]:
    """The training arrays, from ``work/arrays.safetensors`` when it was built for ``key``:
    rebuilding every demo's scene is most of a run's time (159 s of 593 s for 600 demos). A
    damaged or foreign cache is rebuilt."""
    from spacedex.policy.training_state import load_tree, save_tree

    path, text = work / ARRAYS_NAME, json.dumps(key, sort_keys=True)
    if path.is_file():
        try:
            saved = load_tree(path, what="the scene arrays")
        except InputError:
            saved = None
        if isinstance(saved, dict) and saved.get("key") == text and _arrays_ok(saved):
            return saved["x"].numpy(), saved["y"].numpy()
    x, y = build()
    save_tree(path, {"key": text, "x": torch.from_numpy(x), "y": torch.from_numpy(y)})
    return x, y


def _arrays_ok(saved: dict) -> bool:
    x, y = saved.get("x"), saved.get("y")
    return (
        set(saved) == {"key", "x", "y"}
        and all(isinstance(a, torch.Tensor) and a.dim() == 2 for a in (x, y))
        and x.dtype == y.dtype == torch.float32
        and len(x) == len(y) > 0
    )


def _load_resume(path: Path, run_key: str, policy: StatePolicy, opt: Any, sched: Any,
                 gen: torch.Generator, steps: int) -> tuple[list[float], int]:  # fmt: skip
    """Load the resume file of ``train_state_policy`` into the live objects, checked against
    them first; (losses, step) to go on from."""
    from spacedex.policy import training_state as ts

    saved = ts.load_tree(path, what="a train-state resume state")
    keys = {"key", "step", "losses", "net", "opt", "sched", "gen"}
    if not isinstance(saved, dict) or set(saved) != keys:
        got = sorted(saved) if isinstance(saved, dict) else type(saved).__name__
        raise InputError(f"{path} holds {got}; expected the keys {sorted(keys)}")
    if saved["key"] != run_key:
        raise InputError(
            f"{path} holds a run with other settings ({saved['key']}); rerun with those, "
            f"or remove {path.parent} to start again"
        )
    step, losses = saved["step"], saved["losses"]
    if not isinstance(step, int) or not 0 < step <= steps or not isinstance(losses, list):
        raise InputError(f"{path}: step {step!r} is not in 1..{steps}, or no loss list")
    if len(losses) != step or not all(isinstance(v, float) for v in losses):
        raise InputError(f"{path}: expected {step} losses (floats), one per step")
    ts.restore_module(policy.net, saved["net"], path)
    ts.restore_optimizer(opt, saved["opt"], path)
    ts.restore_like(sched, saved["sched"], path)
    ts.check_like(saved["gen"], gen.get_state(), path, "gen")
    gen.set_state(saved["gen"])
    return list(losses), step


def train_state_policy(
    data: str | Path | list,
    out: str | Path,
    steps: int = 20_000,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    cfg: StatePolicyConfig | None = None,
    include_failures: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Fit a StatePolicy by MSE on normalised chunks (AdamW, cosine decay); writes ``out``.

    Resumable: the scene arrays and, every ``RESUME_EVERY`` steps, the optimiser state are kept
    beside ``out`` until it is written, so a rerun with the same arguments after a kill
    continues where the last save left off, to the same weights as an uninterrupted run."""
    from tqdm import tqdm

    from spacedex.data.reader import DatasetReader
    from spacedex.policy.training_state import save_tree

    check_range("steps", steps, 1)
    check_range("batch_size", batch_size, 1)
    torch.manual_seed(seed)
    policy = StatePolicy(cfg)
    out = Path(out)
    # Refused now, not after an hour of training: the checkpoint replaces ``out`` whole.
    check_replaceable(out, {CONFIG_NAME, WEIGHTS_NAME})
    check_writable(out.parent, f"--out {out}")
    work = _work_dir(out)
    paths = [str(d) for d in data] if isinstance(data, list | tuple) else [str(data)]
    data_key = {"data": paths, "episodes": [len(DatasetReader(d).episodes) for d in paths],
                "cfg": policy.cfg.to_dict(), "include_failures": include_failures}  # fmt: skip
    run_key = json.dumps({**data_key, "steps": steps, "batch_size": batch_size, "lr": lr,
                          "seed": seed}, sort_keys=True)  # fmt: skip
    t0 = time.perf_counter()
    x, y = _cached_arrays(
        work, data_key, lambda: training_arrays(data, policy.cfg, include_failures, progress)
    )
    build_s = time.perf_counter() - t0
    x_t, y_t = torch.from_numpy(x), torch.from_numpy(y)
    for name, a in (("x", x_t), ("y", y_t)):
        getattr(policy, f"{name}_mean").copy_(a.mean(0))
        getattr(policy, f"{name}_std").copy_(a.std(0).clamp_min(1e-4))
    y_n = (y_t - policy.y_mean) / policy.y_std
    opt = torch.optim.AdamW(policy.net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gen = torch.Generator().manual_seed(seed)
    losses: list[float] = []
    start = 0
    resume = work / RESUME_NAME
    if (work / OLD_RESUME_NAME).is_file():
        raise InputError(
            f"{work / OLD_RESUME_NAME} is a pickle-format resume state from an older SpaceDex, "
            f"no longer loaded for safety; remove {work} to start this run again"
        )
    if resume.is_file():
        losses, start = _load_resume(resume, run_key, policy, opt, sched, gen, steps)
    t1 = time.perf_counter()
    for step in tqdm(range(start, steps), desc="train-state", initial=start, total=steps,
                     disable=not progress):  # fmt: skip
        idx = torch.randint(len(x_t), (batch_size,), generator=gen)
        pred = policy.net((x_t[idx] - policy.x_mean) / policy.x_std)
        loss = nn.functional.mse_loss(pred, y_n[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        if (step + 1) % RESUME_EVERY == 0 and step + 1 < steps:
            save_tree(resume, {"key": run_key, "step": step + 1, "losses": losses,
                               "net": policy.net.state_dict(), "opt": opt.state_dict(),
                               "sched": sched.state_dict(), "gen": gen.get_state()})  # fmt: skip
    summary = {
        "data": [str(d) for d in data] if isinstance(data, list | tuple) else str(data),
        "frames": len(x),
        "steps": steps,
        "batch_size": batch_size,
        "lr": lr,
        "seed": seed,
        "first_loss": round(losses[0], 6),
        "final_loss": round(float(np.mean(losses[-200:])), 6),
        "scene_rebuild_s": round(build_s, 1),
        "train_s": round(time.perf_counter() - t1, 1),
        "resumed_at_step": start,
    }
    policy.eval().save_pretrained(out, extra={"training": summary})
    shutil.rmtree(work, ignore_errors=True)
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="spacedex train-state",
        description="Fit the privileged state-based reference policy (spacedex.policy.state).",
    )
    p.add_argument("--data", required=True, nargs="+", help="datasets of `spacedex collect`")
    p.add_argument("--out", required=True, help="checkpoint directory (written atomically)")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--hidden", type=int, default=512)
    p.add_argument("--layers", type=int, default=3)
    p.add_argument("--hand-relative", action="store_true", help="add the hand features")
    p.add_argument(
        "--action-frame", choices=ACTION_FRAMES, default="joint",
        help="joint targets, or grasp-site poses from the target run through the expert's IK",
    )  # fmt: skip
    p.add_argument(
        "--target-inputs", choices=sorted(TARGET_INPUTS), default="state",
        help="the exact goal state, its centre alone, its point from head depth and mask, "
        "the state with that point for its centre, or the perceived goal vector",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--include-failures", action="store_true", help="also fit failed episodes")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        summary = train_state_policy(
            a.data,
            a.out,
            a.steps,
            a.batch_size,
            a.lr,
            a.seed,
            StatePolicyConfig(
                hidden=a.hidden,
                layers=a.layers,
                hand_relative=a.hand_relative,
                action_frame=a.action_frame,
                target_inputs=a.target_inputs,
            ),
            a.include_failures,
            progress=not a.no_progress,
        )
    except SpaceDexError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0
