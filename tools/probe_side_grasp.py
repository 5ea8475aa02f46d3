"""Diagnostic probe (not the expert): a side grasp driven by online differential IK.

Each control step moves a Cartesian target for ``grasp_site`` at a capped speed and runs a few
mink iterations of ``ArmIK`` from the last command; then per-joint tactile/stall closing and a
lift. It exists to measure where scripted grasping in this world breaks (reach, thumb, palm
size); docs/expert.md reports what it found. Usage:

    python tools/probe_side_grasp.py FIRST LAST ['{"param": value}'] ['{"layer": 2}']

prints one dict per scene seed in [FIRST, LAST) and the success count.
"""

import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from spacedex.expert.ik import ArmIK  # noqa: E402
from spacedex.sim.config import SimConfig  # noqa: E402
from spacedex.sim.env import TieredShelfGraspEnv  # noqa: E402
from spacedex.sim.robot import N_ARM, home_qpos  # noqa: E402

R = np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).astype(float)
FING = {
    "thumb": [8, 9],
    "index": [10, 11, 12],
    "middle": [13, 14, 15],
    "ring": [16, 17, 18],
    "little": [19, 20, 21],
}


def run(seed, p, verbose=False, opts=None):
    cfg = SimConfig(image_size=32, render_depth=False)
    env = TieredShelfGraspEnv(cfg)
    obs, info = env.reset(seed=seed, options=opts or {})
    w = env.world
    tgt = w.scene.objects[0]
    lay = w.shelf.layer(tgt.layer)
    c = env.data.xipos[w.object_body_ids[0]].copy()
    ex, ey, ez = tgt.extents
    board = lay.board_top_z
    zg = max(c[2] + p["dzc"], board + p["zmin"])
    yaw = tgt.yaw
    hy = (
        abs(np.sin(yaw)) * ex / 2 + abs(np.cos(yaw)) * ey / 2
        if tgt.category in ("cuboid", "deformable")
        else max(ex, ey) / 2
    )
    # grasp_site is 4.5 cm from the palm's mid-plane, 3.1 cm from its face
    hx = (
        abs(np.cos(yaw)) * ex / 2 + abs(np.sin(yaw)) * ey / 2
        if tgt.category in ("cuboid", "deformable")
        else max(ex, ey) / 2
    )
    along = p["along"] if p.get("along_fixed") else -(hx - p["mcp_gap"])
    gs = np.array([c[0] - along, c[1] - (hy + p["gap"]) + 0.031, zg])
    ik = ArmIK(w.scene.shelf_variant, cfg, posture_cost=p["posture"])
    hand = home_qpos()[N_ARM:].copy()
    hand[0] = p["thumb0"]
    q_nom = home_qpos()
    q_nom[:N_ARM] = p["nominal"]
    pre_gs = gs - np.array([0, p["lat"], 0])
    free = ArmIK(None, cfg)
    q_nom = home_qpos()
    q_nom[:N_ARM] = p["nominal"]
    pitch0 = p["entry_pitch"][tgt.layer - 1]  # rad, + = fingers up

    def rot_at(x: float) -> np.ndarray:
        # Fingers tilted at the shelf front, level once `level_m` inside: keeps the wrist far
        # enough from the shoulder for the elbow (j4 stops at 135 deg).
        u = np.clip((cfg.shelf_front_x + p["level_m"] - x) / (p["level_m"] + p["outx"]), 0.0, 1.0)
        th = pitch0 * u
        c, s_ = np.cos(th), np.sin(th)
        ry = np.array([[c, 0, -s_], [0, 1, 0], [s_, 0, c]])  # +x towards +z for th > 0
        return ry @ R

    for ox in np.arange(p["outx"], 0.035, -0.02):
        out = np.array([cfg.shelf_front_x - ox, pre_gs[1], zg])
        r_out = free.solve(q_nom, out, rot_at(out[0]), iterations=200)
        if r_out.position_error < 0.01:
            break
    if verbose:
        print("  out x", round(out[0], 3), "err", round(r_out.position_error, 3))
    lift_gs = gs + np.array([0, 0, p["lift"]])

    def site():
        return env.data.site_xpos[w.robot.grasp_site].copy()

    q_cmd = obs["proprio"].astype(float).copy()
    target = site()
    term = trunc = False
    log = []

    def follow(goal, max_steps, speed, hand_cmd, tol=0.01, posture=None):
        nonlocal q_cmd, target, obs, term, trunc, info
        for _k in range(max_steps):
            d = goal - target
            n = np.linalg.norm(d)
            step = speed / cfg.control_hz
            target = goal.copy() if n <= step else target + d / n * step
            res = ik.solve(
                q_cmd if posture is None else posture,
                target,
                rot_at(target[0]),
                iterations=p["iters"],
            )
            q_cmd = res.q.copy()
            q_cmd[N_ARM:] = hand_cmd
            obs, r, term, trunc, info = env.step(q_cmd.astype(np.float32))
            if term or trunc:
                return False
            if np.linalg.norm(goal - target) < 1e-6 and np.linalg.norm(site() - goal) < tol:
                return True
        return False

    t0 = time.time()
    ok1 = follow(out, 120, p["v_transit"], hand, tol=0.03)
    log.append(("out", ok1, np.round(site(), 3).tolist(), info["failure"]))
    ok2 = not term and follow(pre_gs, 80, p["v_entry"], hand, tol=0.012)
    log.append(("pre", ok2, np.round(site(), 3).tolist(), info["failure"]))
    ok3 = not term and follow(gs, 30, p["v_entry"], hand, tol=0.012)
    log.append(("gs", ok3, np.round(site(), 3).tolist(), info["failure"]))
    cmd = q_cmd.copy()
    done = {f: False for f in FING}
    thr = p["thr_def"] if tgt.category == "deformable" else p["thr"]
    sq = p["squeeze_def"] if tgt.category == "deformable" else p["squeeze"]
    hi = env.action_space.high
    for _k in range(p["close_steps"]):
        if term:
            break
        cmd[7] = min(cmd[7] + 0.12, p["thumb1"])
        q = obs["proprio"]
        for fi, (f, idx) in enumerate(FING.items()):
            if done[f]:
                continue
            if obs["tactile"][fi] > thr:
                done[f] = True
                cmd[idx] = np.minimum(q[idx] + sq, hi[idx])
                continue
            moving = [j for j in idx if (cmd[j] - q[j]) < sq and cmd[j] < hi[j] - 1e-3]
            if not moving:
                done[f] = True
                continue
            for j in moving:
                cmd[j] = min(cmd[j] + p["rate"], hi[j])
        obs, r, term, trunc, info = env.step(cmd.astype(np.float32))
        if all(done.values()):
            break
    for _ in range(6):
        if term:
            break
        obs, r, term, trunc, info = env.step(cmd.astype(np.float32))
    touched = obs["tactile"].round(1).tolist()
    if p.get("snap"):
        import imageio.v3 as iio

        rr = mujoco.Renderer(env.model, 360, 360)
        env.model.geom_rgba[w.shelf_geoms, 3] = 0.15
        imgs = []
        for az, el in ((0, -20), (90, -89), (300, -15)):
            cam = mujoco.MjvCamera()
            cam.lookat[:] = c
            cam.distance = 0.32
            cam.azimuth = az
            cam.elevation = el
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = 1
            rr.update_scene(env.data, camera=cam)
            imgs.append(rr.render())
        iio.imwrite(f"probe_snap_{seed}.png", np.concatenate(imgs, axis=1))
    q_cmd = cmd.copy()
    if not term:
        follow(lift_gs, 40, 0.08, cmd[N_ARM:], tol=0.01)
        for _ in range(30):
            if term or trunc:
                break
            obs, r, term, trunc, info = env.step(q_cmd.astype(np.float32))
    res = dict(
        blk=[b[1][:5] for b in w.scene.blockers],
        seed=seed,
        cat=tgt.category,
        layer=tgt.layer,
        name=tgt.name,
        ok=info["is_success"],
        fail=info["failure"],
        lift=round(info["goal_lift"], 3),
        touch=touched,
        done=[k for k, v in done.items() if v],
        steps=info["steps"],
        t=round(time.time() - t0, 1),
    )
    if verbose or not res["ok"]:
        res["log"] = log
    env.close()
    return res


P = dict(
    dzc=0.0,
    zmin=0.056,
    along=-0.015,
    along_fixed=True,
    gap=0.006,
    lat=0.04,
    outx=0.12,
    thumb0=0.0,
    thumb1=0.0,
    thr=0.6,
    thr_def=0.3,
    squeeze=0.3,
    rate=0.1,
    mcp_gap=0.005,
    close_steps=40,
    squeeze_def=0.12,
    lift=0.06,
    iters=6,
    posture=1e-2,
    v_transit=0.35,
    v_entry=0.15,
    nominal=[-0.7, 0.97, 0.51, 2.31, -0.36, -1.48, 1.15],
    entry_pitch=[0.0, 0.0, 0.0],  # per layer; e.g. [0, 0.8, -0.45] tilts the entry
    level_m=0.12,
)
if __name__ == "__main__":
    a, b = int(sys.argv[1]), int(sys.argv[2])
    extra = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    opts = json.loads(sys.argv[4]) if len(sys.argv) > 4 else None
    P.update(extra)
    n = 0
    for s in range(a, b):
        try:
            r = run(s, P, opts=opts, verbose=(b - a == 1))
            n += r["ok"]
            print(r, flush=True)
        except Exception as e:
            import traceback

            traceback.print_exc()
            print(s, "ERR", repr(e)[:300], flush=True)
    print("success", n, "/", b - a)
