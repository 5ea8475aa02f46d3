"""``spacedex train-perception``: train the learned segmenter and tracker on the project's own
renders (train-split scenes only), resumably.

    spacedex train-perception --out outputs/perception --episodes 48 --steps 2500

Frames are rendered first (2 worker processes by default), then the network is fitted; a
killed run resumes from its last saved state when rerun with the same arguments. The run ends
by printing one JSON line; the network is ``OUT/model`` (ship it with ``cp -r``).
"""

from __future__ import annotations

import argparse
import sys

from spacedex.errors import ConfigError, InputError, run_json_job

COMMAND = "train-perception"


def build_parser() -> argparse.ArgumentParser:
    from spacedex.perception.learned.training import PerceptionTrainConfig

    d = PerceptionTrainConfig()
    p = argparse.ArgumentParser(prog=f"spacedex {COMMAND}", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory (a rerun resumes)")
    p.add_argument("--episodes", type=int, default=d.episodes, help="expert episodes to render")
    p.add_argument("--render-every", type=int, default=d.render_every, help="steps per frame")
    p.add_argument("--workers", type=int, default=d.render_workers, help="render processes")
    p.add_argument("--steps", type=int, default=d.steps, help="optimiser steps")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--save-every", type=int, default=d.save_every, help="steps between states")
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="network setting, e.g. --set crop_size=64 (spacedex.perception.learned.MaskNetConfig)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def parse_args(argv: list[str]):
    from spacedex.config import parse_overrides
    from spacedex.perception.learned.net import MaskNetConfig
    from spacedex.perception.learned.training import PerceptionTrainConfig
    from spacedex.workers import check_workers

    a = build_parser().parse_args(argv)
    check_workers(a.workers)
    try:
        net = MaskNetConfig().override(**parse_overrides(a.set))
        cfg = PerceptionTrainConfig(
            episodes=a.episodes, render_every=a.render_every, render_workers=a.workers,
            steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
            save_every=a.save_every, threads=a.threads, net=net,
        )  # fmt: skip
    except ConfigError as e:
        raise InputError(str(e)) from e
    return cfg, a.out, not a.no_progress


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)

    def work():
        from spacedex.outputs import output_directory
        from spacedex.perception.learned.training import train

        cfg, out, progress = parse_args(argv)
        with output_directory(out, COMMAND, legacy=("train_config.json",)) as path:
            return train(cfg, path, progress=progress)

    return run_json_job(f"spacedex {COMMAND}", work)


if __name__ == "__main__":
    raise SystemExit(main())
