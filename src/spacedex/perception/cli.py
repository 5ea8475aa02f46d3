"""``spacedex plan``: run the tier-aware planner on one simulated scene and save what it decided.

    spacedex plan --seed 7 --out outputs/plan7 [--instruction "grasp the red soda can"]
                  [--vlm sim|openai|transformers] [--preset cpu|sim|paper] [--set key=value ...]
                  [--image-size 256]

Writes plan.json (every view's answer, the chosen view, the dependency graph, the sub-tasks and
timings), overlay.png (boxes and confidences per view, the chosen view framed) and scene.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from spacedex.config import get_preset, parse_overrides
from spacedex.io import atomic_write_json


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="spacedex plan", description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--split", default="train", choices=["train", "unseen"])
    p.add_argument("--instruction", default=None, help="default: the scene's own instruction")
    p.add_argument("--preset", default="cpu", help="planner preset (cpu, sim, paper)")
    p.add_argument(
        "--vlm",
        choices=["sim", "openai", "transformers"],
        default=None,
        help="VLM back-end (default: the preset's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a PlannerConfig field",
    )
    p.add_argument("--image-size", type=int, default=256, help="camera resolution for the scene")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from spacedex.errors import InputError
    from spacedex.outputs import claim_directory
    from spacedex.perception.overlay import draw_overlay
    from spacedex.perception.planner import TierAwarePlanner
    from spacedex.sim.config import HEAD_CAMERAS, SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    cfg = get_preset("planner", args.preset)
    overrides = parse_overrides(args.set)
    if args.vlm is not None:
        overrides["backend"] = args.vlm
    if overrides:
        cfg = cfg.override(**overrides)
    if args.seed < 0:
        raise InputError(f"--seed {args.seed}: expected a scene seed >= 0")
    claim_directory(args.out, "plan", legacy=("plan.json",))
    env = TieredShelfGraspEnv(SimConfig(image_size=args.image_size), split=args.split)
    try:
        obs, info = env.reset(seed=args.seed)
        instruction = args.instruction or obs["instruction"]
        images = {v: obs["head_rgb"][i] for i, v in enumerate(HEAD_CAMERAS)}
        planner = TierAwarePlanner(cfg)
        planner.reseed(args.seed)
        truth = env.scene_truth() if cfg.backend == "sim" else None
        result = planner.plan(instruction, images, truth)
        out = Path(args.out)
        atomic_write_json(out / "plan.json", result.to_dict())
        atomic_write_json(
            out / "scene.json", {"info": _jsonable(info), "scene": env.world.scene.to_dict()}
        )
        draw_overlay(images, result, out / "overlay.png")
    finally:
        env.close()
    summary = {
        "instruction": instruction,
        "result": type(result).__name__,
        "view": getattr(result, "view", None),
        "views": {v: a.to_dict() for v, a in result.answers.items()},
        "graph": [
            f"{e.blocker} -> {e.blocked} ({e.relation})"
            for e in getattr(result, "graph", None).edges
        ]
        if hasattr(result, "graph")
        else [],
        "subtasks": [f"{s.kind} {s.object}" for s in getattr(result, "subtasks", ())],
        "scene_blockers": info["blockers"],
        "target_visibility": info["target_visibility"],
        "out": str(out),
    }
    print(json.dumps(summary, indent=2))
    return 0


def _jsonable(info: dict) -> dict:
    return json.loads(
        json.dumps(info, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    )
