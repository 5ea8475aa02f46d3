"""Calibrate the agent's own-sensing detectors against the simulator's truth, and measure how
much of the shelf guard's protection survives with the shipped nominal shelf description
instead of the scene's exact shelf. Prints one JSON object.

An offline tool: it reads the simulator's truth through ``env.unwrapped`` (the ``goal_held``
event, the goal's lift, the robot-shelf contact force, the scene's objects and shelf) as the
reference the detectors are scored against; the detectors themselves see only what a robot
senses (tactile, joints, velocities, efforts) and the commands sent. Rollouts are on TRAIN
scenes only, apart from the guard's geometric check, which also runs on scenes of the held-out
shelf variant ('graphite_compact'); no default is chosen from those.

* removal: the scripted expert removes the blocker of blocked train scenes (``set_goal``,
  run until 30 steps after ``goal_held``), then grasps the target; a checkpoint (``--policy``)
  attempts the same removals; ``RemovalDetector`` is replayed on the logs for a grid of
  settings and scored against ``goal_held``.
* collision: those runs (free motion, grasps, lifts, the policy's pushes and strikes) and
  straight-line arm presses into boards, walls, dividers and the back panel (``strikes``);
  ``EffortCollisionDetector`` is scored per step against ``info['shelf_contact_force'] >
  10 N``, next to the oracle.
* guard: the same straight lines into the boards through ``ShelfGuard`` on the exact variant
  and on the nominal description, and the expert's removals through each.

    MUJOCO_GL=egl python tools/calibrate_detectors.py                # about 16 min on 2 cores
    MUJOCO_GL=egl python tools/calibrate_detectors.py --scenes 4 --strike-scenes 2 --guard-scenes 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from itertools import product
from pathlib import Path

import numpy as np

from spacedex.detectors import EffortCollisionDetector, OracleCollisionDetector, RemovalDetector
from spacedex.expert.ik import ArmIK, ShelfGuard, ready_pose, solve_path
from spacedex.expert.side_grasp import SIDE_ROTATION, SideGrasp
from spacedex.sim.robot import N_ARM, home_qpos
from spacedex.sim.shelf import load_shelf_description

CONTACT_N = 10.0  # the truth a back-off is for: robot-shelf contact over this (the oracle's)
NOT_LIFTED_M = 0.02  # a fire with the goal lifted less than this (half the success lift) is false
HELD_OUT = "graphite_compact"  # the unseen split's shelf: only the guard's geometric check
ASIDE = (0.0, -0.75, 0.1)  # where a removed blocker is dropped, off the shelf
GUARD = {"clearance": 0.006, "max_step": 0.1}  # the agent's shelf_guard_* defaults


# -- rollouts ------------------------------------------------------------------------------------
def make_env():
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    cfg = SimConfig(image_size=64, render_depth=False, max_steps=800)
    return TieredShelfGraspEnv(cfg, lazy_images=True)  # no image is ever read


def blocked_train_seeds(n: int) -> list[int]:
    from spacedex.sim.scene import sample_scene

    seeds, s = [], 0
    while len(seeds) < n:
        seeds += [s] if sample_scene(s, "train").blockers else []
        s += 1
    return seeds


class Log:
    """Per step: what the robot senses and was sent, and the simulator's truth."""

    KEYS = (
        "tactile",
        "proprio",
        "qvel",
        "command",
        "effort",
        "held",
        "lift",
        "touched",
        "shelf_force",
        "touch",
        "object_force",
    )

    def __init__(self, **meta) -> None:
        self.meta, self.rows = {"guarded": 0, **meta}, {k: [] for k in self.KEYS}
        self.first_held: int | None = None

    def step(self, env, action: np.ndarray):
        obs, _, term, trunc, info = env.step(np.asarray(action, np.float32))
        u = env.unwrapped
        # A scene with a deformable runs another integrator than the detector's model.
        self.meta["discrete"] = bool(u.world.scene.needs_discrete_integrator)
        act = u.world.robot.actuators
        effort = obs["effort"] if "effort" in obs else u.data.actuator_force[act]
        held = "goal_held" in info["events"]
        if info["shelf_contact"] and info["shelf_contact_force"] > CONTACT_N:
            parts = self.meta.setdefault("struck", [])
            part = "/".join(info["shelf_contact"]) + f"@{len(self.rows['held'])}"
            if len(parts) < 3:
                parts.append(part)
        if held and self.first_held is None:
            self.first_held = len(self.rows["held"])
        for k, v in (
            ("tactile", obs["tactile"]),
            ("proprio", obs["proprio"]),
            ("qvel", obs["qvel"]),
            ("command", u.data.ctrl[act]),
            ("effort", effort),
            ("held", held),
            ("lift", info["goal_lift"]),
            ("touched", info["goal_touched"]),
            ("shelf_force", info["shelf_contact_force"]),
            ("touch", float(np.max(obs["tactile"])) > 0.05),
            ("object_force", object_force(u)),
        ):
            self.rows[k].append(np.array(v, np.float64))
        return obs, term or trunc, info

    def guarded_step(self, env, action: np.ndarray, obs, guard: ShelfGuard | None):
        """``step`` with the command through ``guard``; counts the steps it changed."""
        if guard is not None:
            g = guard.filter(np.asarray(action, float), np.asarray(obs["proprio"], float))
            self.meta["guarded"] += int(np.abs(g[:N_ARM] - np.asarray(action)[:N_ARM]).max() > 1e-3)
            action = g
        return self.step(env, action)

    def done(self, fk: ArmIK | None = None) -> dict:
        out = {k: np.array(v) for k, v in self.rows.items()}
        out.update(self.meta, first_held=self.first_held)
        if fk is not None and len(out["proprio"]):
            out["site_z"] = fk.site_poses(out["proprio"])[0][:, 2]
        return out


def object_force(u) -> float:
    """Largest robot-object contact normal force now (N): truth, to tell a false alarm from a
    push on an object."""
    import mujoco

    m, d, best, f6 = u.model, u.data, 0.0, np.zeros(6)
    robot = set(int(g) for g in u.world.robot.geoms)
    objects = {int(m.body_rootid[b]) for b in u.world.object_body_ids}
    for i in range(d.ncon):
        a, b = int(d.contact.geom1[i]), int(d.contact.geom2[i])
        if min(a, b) < 0:
            continue
        ra, rb = int(m.body_rootid[m.geom_bodyid[a]]), int(m.body_rootid[m.geom_bodyid[b]])
        if (a in robot and rb in objects) or (b in robot and ra in objects):
            mujoco.mj_contactForce(m, d, i, f6)
            best = max(best, abs(float(f6[0])))
    return best


def expert_run(env, log: Log, guard: ShelfGuard | None = None, after_held: int = 30) -> dict:
    """The side-grasp expert on the current goal until ``after_held`` steps past goal_held, the
    episode's end, 20 steps after the script finished, or 400 steps."""
    expert, u = SideGrasp(), env.unwrapped
    expert.reset(env)
    obs, idle = u.observe(), 0
    if guard is not None:
        guard.reset(np.asarray(obs["proprio"], float))
    for t in range(400):
        obs, over, info = log.guarded_step(env, expert.act(obs), obs, guard)
        idle += expert.phase == "done"
        if over or idle > 20 or (log.first_held is not None and t >= log.first_held + after_held):
            break
    log.meta["failure"] = info["failure"]
    return log.done(_fk())


_FK: list[ArmIK] = []


def _fk() -> ArmIK:
    if not _FK:
        _FK.append(ArmIK(None))
    return _FK[0]


def removal_rollouts(env, seeds: list[int]) -> list[dict]:
    """Each scene's first blocker removed by the expert, then (if held) the target grasped
    from home with the blocker taken out of the scene."""
    runs, u = [], env.unwrapped
    for seed in seeds:
        env.reset(seed=seed, options={"split": "train"})
        blocker, target = u.world.scene.subtasks[0], u.world.scene.subtasks[-1]
        u.set_goal(blocker, terminate_on_success=False)
        runs.append(expert_run(env, Log(kind="removal", seed=seed)))
        if runs[-1]["first_held"] is None or runs[-1]["failure"] is not None:
            continue
        u.set_goal(target, terminate_on_success=False)
        u.put_aside(blocker, ASIDE)
        u.put_robot_home()
        runs.append(expert_run(env, Log(kind="grasp", seed=seed)))
    return runs


def policy_removals(seeds: list[int], spec: str) -> list[dict]:
    """A trained policy removing each scene's first blocker, driven as the agent drives it
    (receding horizon on the goal's mask in its best view, the goal vector from depth), but
    with the simulator's own mask, so no agent code is needed; 200 steps, or 30 past goal_held."""
    from collections import deque

    from spacedex.data.schema import HEAD_VIEWS
    from spacedex.evaluation.config import EvalConfig
    from spacedex.evaluation.policies import load_eval_policy
    from spacedex.perception.goal import goal_vector
    from spacedex.sim.env import TieredShelfGraspEnv

    env = TieredShelfGraspEnv(EvalConfig().sim_config(), lazy_images=True)
    u, policy = env.unwrapped, load_eval_policy(spec, {}, env)
    pcfg, runs = policy.cfg, []
    for seed in seeds:
        env.reset(seed=seed, options={"split": "train"})
        blocker = u.world.scene.subtasks[0]
        u.set_goal(blocker, terminate_on_success=False)
        name = u.world.scene.objects[u.goal_index].name
        obs = u.observe()
        view = int(np.argmax(np.asarray(obs["head_mask"]).reshape(len(HEAD_VIEWS), -1).sum(1)))
        goal = None
        if pcfg.goal_vector:
            shelf = (u.world.scene.shelf_variant, u.cfg.shelf_front_x) if pcfg.goal_shelf else None
            goal = goal_vector(
                obs["head_depth"][view],
                obs["head_mask"][view],
                u.head_camera(HEAD_VIEWS[view]),
                name,
                shelf=shelf,
            )
        log, frames, chunks, over = Log(kind="policy_removal", seed=seed), deque(), 0, False
        while not over and len(log.rows["held"]) < 200:
            obs = u.observe()
            mask = np.zeros(np.asarray(obs["head_rgb"]).shape[:3], np.uint8)
            mask[view] = obs["head_mask"][view]
            frame = {
                "head_rgb": obs["head_rgb"],
                "head_mask": mask,
                "wrist_rgb": obs["wrist_rgb"],
                "tactile": np.asarray(obs["tactile"], np.float32),
                "proprio": np.asarray(obs["proprio"], np.float32),
            }
            if goal is not None:
                frame["goal"] = goal
            frames.append(frame)
            while len(frames) > pcfg.n_obs_steps:
                frames.popleft()
            seq = [frames[0]] * (pcfg.n_obs_steps - len(frames)) + list(frames)
            pobs = (
                {k: np.stack([f[k] for f in seq]) for k in frame}
                if pcfg.n_obs_steps > 1
                else dict(frame)
            )
            pobs.update(view=view, instruction=f"remove the {name} and place it aside")
            chunk = policy.predict_chunk(pobs, seed=seed * 7919 + chunks)
            chunks += 1
            for a in chunk[: pcfg.n_action_steps]:
                obs, over, info = log.step(env, a)
                held = log.first_held
                if over or (held is not None and len(log.rows["held"]) >= held + 30):
                    over = True
                    break
        log.meta["failure"] = info["failure"]
        runs.append(log.done(_fk()))
    env.close()
    return runs


def clear_shelf(env) -> None:
    """Every object off the shelf, so a press meets only the shelf."""
    u = env.unwrapped
    names = list(u.world.object_bodies)
    for k, name in enumerate(names[1:], start=1):
        u.put_aside(name, (-0.45, -0.9 + 0.12 * k, 0.1))
    if len(names) > 1:
        u.set_goal(names[1])
        u.put_aside(names[0], (-0.45, 0.9, 0.1))


def press_line(shelf, kind: str, lane: tuple[float, float, float]) -> list[np.ndarray]:
    """Grasp-site points: in front of the shelf at ``lane`` (y, layer's board top, ceiling),
    into it, then pressing on a board (down), the ceiling (up), a wall or divider (side) or
    the back panel (forward). Returns (start, inside, end)."""
    y, top, ceiling = lane
    fx, z = shelf.front_x, top + 0.07
    inside = np.array([fx + (0.22 if kind == "forward" else 0.12), y, z])
    ends = {
        "down": inside + [0, 0, -0.1],
        "up": np.array([inside[0], y, ceiling + 0.05]),
        "side": inside + [0, -0.15 if y < 0 else 0.15, 0],
        "forward": np.array([shelf.back_x + 0.05, y, z]),
    }
    return [np.array([fx - 0.1, y, z]), inside, ends[kind]]


_GUARDS: dict = {}


def guard_for(env, which: str | None) -> ShelfGuard | None:
    """The agent's guard on the scene's exact shelf ("exact") or the nominal description."""
    if which is None:
        return None
    shelf = env.unwrapped.world.scene.shelf_variant if which == "exact" else "nominal"
    if shelf not in _GUARDS:
        model = shelf if which == "exact" else load_shelf_description("nominal")
        _GUARDS[shelf] = ShelfGuard(model, **GUARD)
    return _GUARDS[shelf]


def line_run(env, seed: int, split: str, kind: str, speed: float, guard=None, variant=None):
    """One press from home: a 30-step blend to a ready pose, in at 1 cm/step, then ``kind``
    at ``speed`` m/step, the last point held 10 steps; every command through ``guard``
    (None, "exact" or "nominal")."""
    u = env.unwrapped
    env.reset(seed=seed, options={"split": split, "shelf_variant": variant})
    clear_shelf(env)
    guard = guard_for(env, guard)
    shelf, rng = u.world.shelf, np.random.default_rng(seed)
    layer = shelf.layer(int(rng.integers(1, 4)))
    comp = layer.compartments[int(rng.integers(len(layer.compartments)))]
    y = (
        comp.y_min + 0.15
        if kind == "side"
        else float(rng.uniform(comp.y_min + 0.12, comp.y_max - 0.12))
    )
    start, inside, end = press_line(shelf, kind, (y, layer.board_top_z, layer.ceiling_bottom_z))
    q0 = ready_pose(_fk(), start, SIDE_ROTATION)
    pts = [
        *np.linspace(start, inside, 1 + int(np.ceil(np.linalg.norm(inside - start) / 0.01)))[1:],
        *np.linspace(inside, end, 1 + int(np.ceil(np.linalg.norm(end - inside) / speed)))[1:],
    ]
    path, _ = solve_path(_fk(), q0, np.array(pts), SIDE_ROTATION, iterations=30)
    blend = [
        (1 - w) * home_qpos() + w * q0
        for w in 0.5 - 0.5 * np.cos(np.pi * np.linspace(0, 1, 31)[1:])
    ]
    log = Log(
        kind=f"press_{kind}", seed=seed, layer=layer.index, variant=u.world.scene.shelf_variant
    )
    obs = u.observe()
    if guard is not None:
        guard.reset(np.asarray(obs["proprio"], float))
    for a in [*blend, *path, *[path[-1]] * 10]:
        obs, over, info = log.guarded_step(env, a, obs, guard)
        if over:
            break
    log.meta["failure"] = info["failure"]
    return log.done()


def strike_rollouts(env, seeds: list[int]) -> list[dict]:
    return [
        line_run(env, s, "train", k, v)
        for s in seeds
        for k in ("down", "up", "side", "forward")
        for v in (0.002, 0.005)
    ]


def guard_summary(runs: list[dict]) -> dict:
    peak = [float(r["shelf_force"].max()) for r in runs]
    return {
        "runs": len(runs),
        "runs_touching_shelf": sum(p > 0 for p in peak),
        "runs_over_10n": sum(p > CONTACT_N for p in peak),
        "shelf_collisions": sum(r["failure"] == "shelf_collision" for r in runs),
        "contact_steps": int(sum((r["shelf_force"] > 0).sum() for r in runs)),
        "guarded_steps": int(sum(r.get("guarded", 0) for r in runs)),
        "struck_parts": sorted({p.split("@")[0] for r in runs for p in r.get("struck", [])}),
        "steps": int(sum(len(r["shelf_force"]) for r in runs)),
    }


def guard_lines(env, seeds: list[int], heldout: int) -> dict:
    """Presses of every kind at 5 mm/step with no guard, the exact-shelf guard and the nominal
    one, on train scenes and held-out-shelf scenes; the expert's removals through each guard."""
    out: dict = {"guard_settings": GUARD, "press_speed_m_per_step": 0.005}
    u = env.unwrapped
    for name, split, scene_seeds, variant in (
        ("train", "train", seeds, None),
        (HELD_OUT, "unseen", range(heldout), HELD_OUT),
    ):
        for which in (None, "exact", "nominal"):
            runs = [
                line_run(env, s, split, k, 0.005, which, variant)
                for s in scene_seeds
                for k in ("down", "up", "side", "forward")
            ]
            summary = guard_summary(runs)
            summary["by_kind"] = {
                k: guard_summary([r for r in runs if r["kind"] == f"press_{k}"])
                for k in ("down", "up", "side", "forward")
            }
            out[f"press_{name}_{which or 'no_guard'}"] = summary
    for which in ("exact", "nominal"):
        runs = []
        for seed in seeds:
            env.reset(seed=seed, options={"split": "train"})
            u.set_goal(u.world.scene.subtasks[0], terminate_on_success=False)
            log = Log(kind="removal", seed=seed)
            runs.append(expert_run(env, log, guard_for(env, which), after_held=0))
        summary = guard_summary(runs)
        summary["removals_held"] = sum(r["first_held"] is not None for r in runs)
        out[f"expert_removal_train_{which}"] = summary
    return out


# -- removal -------------------------------------------------------------------------------------
def replay_removal(run: dict, settings: dict) -> int | None:
    """First step the detector fires on ``run``'s log, or None."""
    zmap = {q.tobytes(): z for q, z in zip(run["proprio"], run["site_z"], strict=True)}
    det = RemovalDetector(
        site_height=lambda q: zmap[np.asarray(q, np.float64).tobytes()], **settings
    )
    for t in range(len(run["proprio"])):
        effort = run["effort"][t] if settings.get("grip_effort_nm") else None
        if det.update(run["tactile"][t], run["proprio"][t], effort):
            return t
    return None


def score_removal(runs: list[dict], settings: dict) -> dict:
    lags, missed, false, early, lift_at_fire = [], 0, [], 0, []
    held_runs = [r for r in runs if r["first_held"] is not None]
    for r in runs:
        fire = replay_removal(r, settings)
        if fire is not None:
            lift_at_fire.append(float(r["lift"][fire]))
            if r["lift"][fire] < NOT_LIFTED_M or not r["touched"][fire]:
                false.append(f"{r['kind']}:{r['seed']}@{fire}")
        if r["first_held"] is None:
            continue
        if fire is None:
            missed += 1
            continue
        lags.append(fire - r["first_held"])
        early += int(fire < r["first_held"])
    return {
        **settings,
        "goal_held_runs": len(held_runs),
        "detected": len(lags),
        "detected_fraction": round(len(lags) / max(len(held_runs), 1), 3),
        "median_lag_steps": float(np.median(lags)) if lags else None,
        "lag_range": [int(min(lags)), int(max(lags))] if lags else None,
        "fired_before_goal_held": early,
        "false_fires": len(false),
        "min_goal_lift_at_fire_m": round(min(lift_at_fire), 4) if lift_at_fire else None,
        "false_fire_runs": false,
        "runs": len(runs),
    }


def calibrate_removal(runs: list[dict]) -> dict:
    """A grid of settings; the chosen one fires on no run whose goal was not lifted, finds the
    most goal_held removals, then fires nearest goal_held. Also the best without efforts
    (tactile and joints only) and with the agent's two-fingertip hold."""
    keys = ("lift_m", "hold_steps", "min_fingers", "grip_effort_nm", "gap_steps")
    values = ((0.01, 0.02, 0.03, 0.04, 0.05), (1, 5, 10, 15, 20), (1, 2), (None, 1.5, 2.0), (0, 2))
    grid = [score_removal(runs, dict(zip(keys, v, strict=True))) for v in product(*values)]

    def rank(g: dict) -> tuple:  # ties: the stricter, simpler settings
        lag = abs(g["median_lag_steps"]) if g["detected"] else 1e9
        strict = (g["gap_steps"], g["grip_effort_nm"] is not None, -g["min_fingers"])
        return (g["false_fires"] > 0, -g["detected"], lag, *strict, -g["lift_m"])

    def best(pred) -> dict:
        return min((g for g in grid if pred(g)), key=rank)

    chosen = best(lambda g: True)
    notions = list(product(*values[2:]))
    settings = {k: chosen[k] for k in keys}
    return {
        "chosen": chosen,
        "chosen_by_source": {
            src: score_removal([r for r in runs if _source(r) == src], settings)
            for src in sorted({_source(r) for r in runs})
        },
        "chosen_without_efforts": score_removal(runs, {**settings, "grip_effort_nm": None}),
        "best_without_efforts": best(lambda g: g["grip_effort_nm"] is None),
        "best_two_fingertips_no_gap": best(
            lambda g: g["grip_effort_nm"] is None and g["min_fingers"] == 2 and not g["gap_steps"]
        ),
        # lift_m/hold_steps/min_fingers/grip_effort_nm/gap_steps: detected of goal_held, lag
        "best_per_hold_notion": [
            "{lift_m}/{hold_steps}/{min_fingers}/{grip_effort_nm}/{gap_steps}: {detected} of "
            "{goal_held_runs}, median lag {median_lag_steps}, {false_fires} false".format(**b)
            for b in (best(lambda g, n=n: tuple(g[k] for k in keys[2:]) == n) for n in notions)
        ],
        "grid_size": len(grid),
    }


def _source(run: dict) -> str:
    return {"policy": "policy", "press": "strikes"}.get(run["kind"].split("_")[0], "expert")


# -- collision -----------------------------------------------------------------------------------
def estimate_forces(run: dict, use_qvel: bool = True) -> np.ndarray:
    """The detector's estimated push at the hand (N) on every step of ``run``."""
    det = EffortCollisionDetector()
    out = np.zeros(len(run["proprio"]))
    for t in range(len(out)):
        qvel = run["qvel"][t] if use_qvel else None
        out[t] = det.measure(run["effort"][t], run["command"][t], run["proprio"][t], qvel)
    return out


def alarms(force: np.ndarray, touch: np.ndarray, threshold, persist, touch_threshold):
    """Per step: the force has been over its threshold for ``persist`` steps (the detector's
    firing condition, without the start-over after each firing)."""
    limit = np.where(touch, touch_threshold, threshold) if touch_threshold else threshold
    over = force >= limit
    run = np.zeros(len(force), int)
    for t in range(len(force)):
        run[t] = run[t - 1] + 1 if over[t] and t else int(over[t])
    return run >= persist


def score_collision(runs: list[dict], threshold: float, persist: int, touch_threshold) -> dict:
    tp = fp = fn = fp_near = fp_object = 0
    lags, missed, free_runs_alarmed, free_steps = [], 0, 0, 0
    for r in runs:
        a = alarms(r["force_est"], r["touch"], threshold, persist, touch_threshold)
        truth = r["shelf_force"] > CONTACT_N
        near = np.convolve(r["shelf_force"] > 0, np.ones(3), "same") > 0  # any contact +-1 step
        tp += int((a & truth).sum())
        fp += int((a & ~truth).sum())
        fp_near += int((a & ~truth & near).sum())
        fp_object += int((a & ~near & (r["object_force"] > 5.0)).sum())
        fn += int((~a & truth).sum())
        free_steps += int((~near).sum())
        if not (r["shelf_force"] > 0).any():
            free_runs_alarmed += int(a.any())
        for start in np.flatnonzero(truth & ~np.r_[False, truth[:-1]]):  # each >10 N episode
            hit = np.flatnonzero(a[start : start + 4])
            if len(hit):
                lags.append(int(hit[0]))
            else:
                missed += 1
    free_runs = sum(not (r["shelf_force"] > 0).any() for r in runs)
    return {
        "threshold_n": threshold,
        "persist_steps": persist,
        "touch_threshold_n": touch_threshold,
        "precision": round(tp / max(tp + fp, 1), 3),
        "precision_any_contact": round((tp + fp_near) / max(tp + fp, 1), 3),
        "recall": round(tp / max(tp + fn, 1), 3),
        "contacts_over_10n": len(lags) + missed,
        "contacts_detected": len(lags),
        "median_lag_steps": float(np.median(lags)) if lags else None,
        "false_alarm_steps_per_1000_free": round(1000 * (fp - fp_near) / max(free_steps, 1), 2),
        # of those, steps the robot pushed an object with over 5 N (truth): not the shelf, but
        # an arm pressing on something
        "false_alarms_pushing_an_object": f"{fp_object}/{fp - fp_near}",
        "contact_free_runs_with_an_alarm": f"{free_runs_alarmed}/{free_runs}",
    }


def oracle_score(runs: list[dict]) -> dict:
    fired = tp = 0
    for r in runs:
        det = OracleCollisionDetector(CONTACT_N, 4)
        for f in r["shelf_force"]:
            if det.update(float(f)):
                fired += 1
                tp += int(f > CONTACT_N)
    return {"fires": fired, "fires_over_10n": tp, "lag_steps": 0}


def calibrate_collision(runs: list[dict]) -> dict:
    """Thresholds on the estimated push at the hand; the chosen one has the best F1 of per-step
    precision (an alarm within a step of any shelf contact) and recall (contact over 10 N)."""
    for r in runs:
        r["force_est"] = estimate_forces(r)
    free = np.concatenate(
        [r["force_est"][1:][r["shelf_force"][1:] == 0] for r in runs if _source(r) == "expert"]
    )
    baseline = {
        "p50": float(np.percentile(free, 50)),
        "p99": float(np.percentile(free, 99)),
        "max": float(free.max()),
    }
    grid = [
        score_collision(runs, th, p, tt)
        for th in (4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0)
        for p in (1, 2, 3)
        for tt in (None, 20.0, 30.0)
        if tt is None or tt > th
    ]

    def f1(g: dict) -> float:
        p, r = g["precision_any_contact"], g["recall"]
        return 2 * p * r / max(p + r, 1e-9)

    best = max(grid, key=f1)
    chosen = dict(best, f1_any_contact=round(f1(best), 3))
    setting = (best["threshold_n"], best["persist_steps"], best["touch_threshold_n"])
    chosen_runs = {
        src: score_collision([r for r in runs if _source(r) == src], *setting)
        for src in sorted({_source(r) for r in runs})
    }
    for name, discrete in (("scenes_implicitfast", False), ("scenes_discrete", True)):
        chosen_runs[name] = score_collision(
            [r for r in runs if r["discrete"] == discrete], *setting
        )
    no_qvel = [dict(r, force_est=estimate_forces(r, use_qvel=False)) for r in runs]
    return {
        "free_motion_force_estimate_n": {k: round(v, 2) for k, v in baseline.items()},
        "chosen": chosen,
        "chosen_by_source": chosen_runs,
        "chosen_without_qvel": score_collision(no_qvel, *setting),
        "oracle_CollisionDetector_10n_4steps": oracle_score(runs),
        "grid": grid,
        "steps": int(sum(len(r["shelf_force"]) for r in runs)),
        "steps_over_10n": int(sum((r["shelf_force"] > CONTACT_N).sum() for r in runs)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=16, help="blocked train scenes for removals")
    p.add_argument("--strike-scenes", type=int, default=6, help="train scenes for presses")
    p.add_argument("--guard-scenes", type=int, default=10, help="train scenes for the guard")
    p.add_argument("--heldout-guard-scenes", type=int, default=3, help="guard check only")
    p.add_argument("--policy", default="checkpoints/spacedex-cpu", help="its removals join")
    p.add_argument("--policy-scenes", type=int, default=8, help="0: no policy rollouts")
    p.add_argument("--out", help="also write the JSON here")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    env = make_env()
    seeds = blocked_train_seeds(a.scenes)
    expert = removal_rollouts(env, seeds)
    strikes = strike_rollouts(env, seeds[: a.strike_scenes])
    policy = policy_removals(seeds[: a.policy_scenes], a.policy) if a.policy_scenes else []
    report = {
        "command": "python tools/calibrate_detectors.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "train_seeds": seeds,
        "removal": calibrate_removal(expert + policy),
        "collision": calibrate_collision(expert + policy + strikes),
        "guard": guard_lines(env, seeds[: a.guard_scenes], a.heldout_guard_scenes),
    }
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    text = json.dumps(report, indent=1, default=float)
    if a.out:
        Path(a.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
