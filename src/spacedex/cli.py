"""The single ``spacedex`` command.

Each sub-command lives in the module that owns it; this file only routes. Errors that SpaceDex
raises on purpose (bad config, bad input) print as one clear line, not a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from spacedex.errors import InputError, SpaceDexError, describe_os_error
from spacedex.log import DEFAULT_LEVEL, ENV_VAR, LEVELS
from spacedex.log import configure as configure_logging

# Sub-commands whose argument parsing lives in their own module: name -> (module, help).
_DELEGATED = {
    "train": (
        "spacedex.train",
        "train a controller: spacedex train --preset cpu --data DIR --out DIR",
    ),
    "collect": ("spacedex.expert.collect", "collect expert demonstrations into a dataset"),
    "train-state": (
        "spacedex.policy.state",
        "fit the privileged state-based reference policy (a diagnostic, not the paper's)",
    ),
    "dagger": (
        "spacedex.expert.dagger",
        "the expert takes over from a trained policy's failing states: more training data",
    ),
    "replay": ("spacedex.data.replay", "write one stored episode as an mp4 (views + tactile)"),
    "dataset-info": ("spacedex.data.info", "what a dataset holds: counts, flags, shapes"),
    "merge-datasets": (
        "spacedex.data.merge",
        "datasets collected on different machines (disjoint seeds) as one: A B ... --out C",
    ),
    "export-lerobot": (
        "spacedex.data.lerobot_export",
        "write a dataset as a LeRobot v3.0 dataset (parquet, mp4 per camera, meta/)",
    ),
    "import-lerobot": (
        "spacedex.data.lerobot_import",
        "read a LeRobot v3.0 dataset back into a SpaceDex (zarr) dataset",
    ),
    "plan": ("spacedex.perception.cli", "run the tier-aware planner on a simulated scene"),
    "train-perception": (
        "spacedex.perception.train_cli",
        "train the learned segmenter and tracker on train-split renders (resumable)",
    ),
    "pretrain-encoder": (
        "spacedex.policy.encoder_pretrain",
        "pretrain the policy's vision backbone on a dataset's renders (masked images, resumable)",
    ),
    "eval": (
        "spacedex.evaluation.cli",
        "evaluate a policy on paired trials: report, plots, videos",
    ),
    "planner-curve": (
        "spacedex.evaluation.planner_curve",
        "plan scores (and evaluations' success) against the planner's fault rate",
    ),
    "compare": ("spacedex.evaluation.compare", "compare evaluations on their paired trials"),
    "merge-evals": (
        "spacedex.evaluation.merge_evals",
        "shards of one evaluation (eval --trial-range) as its results.json and report",
    ),
    "leaderboard": (
        "spacedex.evaluation.leaderboard",
        "results-submission entries and a ranked markdown table of evaluations on the same trials",
    ),
    "diff-runs": (
        "spacedex.rundiff",
        "where two reproduce runs (or datasets, checkpoints, evaluations) differ, stage by stage",
    ),
    "ablate": (
        "spacedex.evaluation.ablate",
        "train and evaluate the full model, the Table IV variants and the baseline",
    ),
    "export": ("spacedex.policy.export", "a compact float16 inference checkpoint + model card"),
    "reproduce": (
        "spacedex.reproduce",
        "collect, train SpaceDex and the baseline, evaluate, report Table II (resumable)",
    ),
}


def _sim_config(args: argparse.Namespace):
    from spacedex.config import get_preset, parse_overrides

    cfg = get_preset("sim", args.preset)
    overrides = parse_overrides(args.set or [])
    if args.image_size is not None:
        overrides["image_size"] = args.image_size
    return cfg.override(**overrides) if overrides else cfg


def _add_sim_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="cpu", help="sim preset: cpu (128 px) or paper (518 px)")
    p.add_argument("--image-size", type=int, default=None, help="override the camera resolution")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a SimConfig field")


def _cmd_info(args: argparse.Namespace) -> int:
    from spacedex.sim.inspect import world_info

    info = world_info(_sim_config(args))
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        from rich.console import Console
        from rich.pretty import Pretty

        Console().print(Pretty(info))
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from spacedex.outputs import claim_directory
    from spacedex.sim.inspect import render_scene

    if args.seed < 0:
        raise InputError(f"--seed {args.seed}: expected a scene seed >= 0")
    cfg = _sim_config(args)
    claim_directory(args.out, "render", legacy=("contact_sheet.png",))
    summary = render_scene(args.seed, args.out, split=args.split, cfg=cfg)
    print(
        f"wrote {len(summary['files'])} images to {args.out} (contact sheet: {args.out}/contact_sheet.png)"
    )
    print(f"instruction: {summary['instruction']}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from spacedex import demo

    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed {args.seed}: expected a scene seed >= 0")
    if args.trial is not None and args.trial < 0:
        raise InputError(f"--trial {args.trial}: expected a trial index >= 0")
    if args.scripted_reach:
        summary = demo.run_scripted_reach(
            args.out,
            seed=3 if args.seed is None else args.seed,
            layer=args.layer,
            cfg=_sim_config(args),
            steps=args.steps,
        )
    else:
        from spacedex.config import parse_overrides

        kwargs = dict(
            policy=args.policy or demo.SHIPPED_CHECKPOINT,
            trial=demo.DEMO_TRIAL if args.trial is None else args.trial,
            cfg=_sim_config(args),
            agent_overrides=parse_overrides(args.agent_set or []),
            video=not args.no_video,
            planner_overrides=parse_overrides(args.planner_set or []),
            device=args.device,
        )
        if args.policy_seeds:
            from spacedex.evaluation.seeds import parse_range

            a, b = parse_range(args.policy_seeds, "--policy-seeds")
            summary = demo.run_demo_seeds(args.out, list(range(a, b)), **kwargs)
        else:
            summary = demo.run_agent_demo(args.out, **kwargs)
    print(json.dumps(summary, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="spacedex", description=__doc__.splitlines()[0])
    # Read by main before routing (delegated commands parse their own arguments); here for --help.
    parser.add_argument(
        "--log-level",
        default=None,
        choices=LEVELS,
        help=f"before the command: how much SpaceDex logs to stderr (default: ${ENV_VAR} or "
        f"{DEFAULT_LEVEL})",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "info", help="print the world as data (robot, shelves, cameras, tactile, objects)"
    )
    p.add_argument("--json", action="store_true", help="machine-readable JSON")
    _add_sim_args(p)
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser(
        "render", help="render every camera of one scene to PNG with a contact sheet"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split", default="train", choices=["train", "unseen"])
    p.add_argument("--out", required=True)
    _add_sim_args(p)
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser(
        "demo", help="the agent with the shipped checkpoint on one scene: mp4, overlay, summary"
    )
    p.add_argument(
        "--policy", default=None, help="checkpoint dir or 'expert' (default: the shipped one)"
    )
    p.add_argument("--trial", type=int, default=None, help="val-100 trial (default: the demo's)")
    p.add_argument("--seed", type=int, default=None, help="--scripted-reach: scene seed")
    p.add_argument("--out", default="outputs/demo")
    p.add_argument("--scripted-reach", action="store_true", help="the open-loop IK reach only")
    p.add_argument("--layer", type=int, default=1, help="--scripted-reach: target layer (1-3)")
    p.add_argument("--steps", type=int, default=None, help="--scripted-reach: control steps")
    p.add_argument(
        "--agent-set",
        action="append",
        metavar="KEY=VALUE",
        help="override an AgentConfig field on top of the checkpoint's agent.json, e.g. policy_seed=1",
    )
    p.add_argument(
        "--planner-set",
        action="append",
        metavar="KEY=VALUE",
        help="override a PlannerConfig field of the sim planner, dotted, e.g. faults.rate=0.2",
    )
    p.add_argument(
        "--no-video", action="store_true", help="skip the mp4 and its rendering (for seed sweeps)"
    )
    p.add_argument(
        "--device", default="cpu", help="where the policy runs: cpu, cuda, cuda:N or mps"
    )
    p.add_argument(
        "--policy-seeds",
        metavar="A:B",
        default=None,
        help="run the scene at sampling seeds A..B-1 into OUT/seed_K/ and count the successes "
        "in OUT/seeds.json (resumable; the mp4 for seed A only)",
    )
    _add_sim_args(p)
    p.set_defaults(func=_cmd_demo)

    for name, (_, help_text) in _DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _global_options(argv: list[str]) -> tuple[str | None, list[str]]:
    """``--log-level LEVEL`` (or ``=LEVEL``) given before the command, and the rest."""
    level = None
    while argv and argv[0].startswith("--log-level"):
        head, sep, value = argv[0].partition("=")
        if head != "--log-level":
            break
        if not sep:
            if len(argv) < 2:
                raise InputError(f"--log-level needs a level: one of {', '.join(LEVELS)}")
            value, argv = argv[1], argv[1:]
        level, argv = value, argv[1:]
    return level, argv


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        level, argv = _global_options(argv)
        configure_logging(level)
        if argv and argv[0] in _DELEGATED:
            module = importlib.import_module(_DELEGATED[argv[0]][0])
            return int(module.main(argv[1:]) or 0)
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except SpaceDexError as e:
        print(f"spacedex: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk, a read-only mount, a path that is a file
        print(f"spacedex: error: {describe_os_error(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
