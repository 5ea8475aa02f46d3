"""Look at the world: ``spacedex info`` (the world as data) and ``spacedex render`` (PNGs)."""

from __future__ import annotations

import collections
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from spacedex.io import atomic_write_bytes, atomic_write_json
from spacedex.sim.config import CAMERAS, CATEGORIES, HEAD_CAMERAS, SPLITS, SimConfig
from spacedex.sim.objects import REGISTRY
from spacedex.sim.robot import ARM_JOINTS, FINGERS, HAND_JOINTS, TAXELS_PER_FINGER
from spacedex.sim.scene import sample_scene
from spacedex.sim.shelf import SHELF_VARIANTS


def _shelf_readback(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
    """Board top heights and depth measured on the compiled model, not copied from constants."""
    boards = {}
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith("shelf/board"):
            top = data.geom_xpos[g][2] + model.geom_size[g][2]
            boards[name] = round(float(top), 4)
    xs = [
        (data.geom_xpos[g][0] - model.geom_size[g][0], data.geom_xpos[g][0] + model.geom_size[g][0])
        for g in range(model.ngeom)
        if model.geom(g).name.startswith("shelf/board")
    ]
    depth = max(x[1] for x in xs) - min(x[0] for x in xs) if xs else float("nan")
    return {"board_tops_m": boards, "board_depth_m": round(float(depth), 4)}


def world_info(cfg: SimConfig | None = None) -> dict[str, Any]:
    from spacedex.sim.world import build_world

    cfg = cfg or SimConfig()
    shelves = {}
    for name, variant in SHELF_VARIANTS.items():
        scene = sample_scene(0, variant.split, shelf_variant=name, cfg=cfg)
        world = build_world(scene, cfg)
        data = mujoco.MjData(world.model)
        mujoco.mj_forward(world.model, data)
        shelves[name] = {
            **variant.to_dict(),
            "layout": world.shelf.to_dict(),
            "measured": _shelf_readback(world.model, data),
        }
    counts: dict[str, dict[str, int]] = {s: collections.Counter() for s in SPLITS}
    for obj in REGISTRY:
        counts[obj.split][obj.category] += 1
    model = world.model
    return {
        "robot": {
            "arm_dof": len(ARM_JOINTS),
            "hand_dof": len(HAND_JOINTS),
            "joints": list(ARM_JOINTS + HAND_JOINTS),
            "joint_ranges_rad": {
                j: [round(float(v), 4) for v in model.jnt_range[model.joint(j).id]]
                for j in ARM_JOINTS + HAND_JOINTS
            },
            "proprio_dim": len(ARM_JOINTS) + len(HAND_JOINTS),
            "action": "22 joint-position targets, same order as joints",
        },
        "shelves": shelves,
        "cameras": {
            c: {
                "fovy_deg": float(model.cam_fovy[model.camera(c).id]),
                "resolution": [cfg.image_size, cfg.image_size],
                "mount": "hand" if c == "wrist" else "fixed",
                "pos": world.camera_positions[c] if c in HEAD_CAMERAS else None,
            }
            for c in CAMERAS
        },
        "tactile": {
            "fingers": list(FINGERS),
            "taxels_per_finger": TAXELS_PER_FINGER,
            "axes": ["normal", "shear_along_finger", "shear_across_finger"],
            "raw_dim": len(FINGERS) * TAXELS_PER_FINGER * 3,
            "reduced_dim": len(FINGERS),
            "reduction": "L2 norm of each taxel's 3 axes, then mean of a finger's 4 taxels",
            "resolution_n": cfg.tactile_resolution_n,
            "saturation_n": cfg.tactile_saturation_n,
        },
        "objects": {s: {c: counts[s][c] for c in CATEGORIES} for s in SPLITS},
        "control_hz": cfg.control_hz,
        "physics_dt_s": cfg.physics_dt,
        "substeps_per_action": cfg.n_substeps,
    }


def _palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    colours = rng.integers(60, 255, size=(n + 1, 3), dtype=np.uint8)
    colours[0] = (20, 20, 20)  # background, robot and shelf
    return colours


def colour_segmentation(seg: np.ndarray) -> np.ndarray:
    return _palette(int(max(seg.max(), 0)) + 16)[seg + 1]


def render_scene(
    seed: int, out: str | Path, *, split: str = "train", cfg: SimConfig | None = None
) -> dict[str, Any]:
    """Write each camera's RGB and segmentation as PNG, plus a labelled contact sheet."""
    import imageio.v3 as iio

    from spacedex.sim.env import TieredShelfGraspEnv

    cfg = cfg or SimConfig()
    out = Path(out)
    env = TieredShelfGraspEnv(cfg, split=split)
    obs, info = env.reset(seed=seed)
    rig, data = env._rig, env.data
    tiles = []
    written = []
    for cam in CAMERAS:
        rgb = obs["head_rgb"][HEAD_CAMERAS.index(cam)] if cam in HEAD_CAMERAS else obs["wrist_rgb"]
        seg = rig.segmentation(data, cam)
        seg_rgb = colour_segmentation(seg)
        for kind, img in (("rgb", rgb), ("seg", seg_rgb)):
            path = out / f"{cam}_{kind}.png"
            atomic_write_bytes(path, iio.imwrite("<bytes>", img, extension=".png"))
            written.append(str(path))
        tiles.append((cam, rgb, seg_rgb))
    sheet = _contact_sheet(tiles, env.world.scene, info, env.target_visibility())
    atomic_write_bytes(out / "contact_sheet.png", sheet)
    scene = env.world.scene
    summary = {
        "seed": seed,
        "split": split,
        "instruction": obs["instruction"],
        "scene": scene.to_dict(),
        "target_visibility": env.target_visibility(),
        "files": [*written, str(out / "contact_sheet.png")],
    }
    atomic_write_json(out / "scene.json", summary)
    env.close()
    return summary


def _contact_sheet(tiles, scene, info, visibility) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(tiles), figsize=(3.2 * len(tiles), 6.6))
    for col, (cam, rgb, seg) in enumerate(tiles):
        vis = f" (target {visibility[cam]:.0%} visible)" if cam in visibility else ""
        axes[0, col].imshow(rgb)
        axes[0, col].set_title(cam + vis, fontsize=9)
        axes[1, col].imshow(seg)
        for ax in axes[:, col]:
            ax.axis("off")
    blockers = ", ".join(f"{b[0]} ({b[1]})" for b in scene.blockers) or "none"
    fig.suptitle(
        f"seed {scene.seed} | {scene.shelf_variant} | target: {scene.objects[0].name} on layer "
        f"{scene.objects[0].layer} | blockers: {blockers}",
        fontsize=10,
    )
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()
