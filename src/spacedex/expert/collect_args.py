"""The arguments of ``spacedex collect`` and the settings they pin: :class:`CollectConfig`, the
command line's parsing and checks (shared with ``spacedex reproduce`` and ``spacedex dagger``),
the expert and simulator configurations they resolve to, and a dataset's recorded settings.
See :mod:`spacedex.expert.collect` for what each flag does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spacedex.config import parse_overrides
from spacedex.errors import ConfigError, InputError
from spacedex.ray_backend import add_backend_arguments

DESCRIPTION = "``spacedex collect``: run the scripted side-grasp expert over scene seeds into a dataset."  # fmt: skip
CONFIG_NAME = "collect_config.json"
EXPERT_NAME = "side_grasp"
# Settings that change an episode's content: a resume must use the same values.
RESUME_KEYS = (
    "expert", "split", "resolution", "max_steps", "recovery_fraction", "keep_failures",
    "action_noise", "entry_rise", "expert_overrides", "sim_overrides",
)  # fmt: skip
# What a resume assumes for settings that datasets collected before them do not record.
RESUME_DEFAULTS = {"action_noise": 0.0, "entry_rise": 0.0, "expert_overrides": {}, "sim_overrides": {}}  # fmt: skip
# SimConfig fields that collect's own flags set (--resolution, --max-steps) or that it fixes.
SIM_FIELDS_OWNED = ("image_size", "max_steps", "render_depth")


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    out: Path
    episodes: int
    split: str = "train"
    seed_start: int = 0
    seed_stop: int | None = None
    recovery_fraction: float = 0.05
    resolution: int = 128
    workers: int = 1
    keep_failures: bool = False
    max_steps: int = 300
    action_noise: float = 0.0
    cleared_fraction: float = 0.0
    entry_rise: float = 0.0  # m, SideGraspConfig.entry_rise
    expert_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)  # SideGraspConfig
    removed_fraction: float = 0.0
    sim_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)  # SimConfig
    removed_from_seed: int = 0  # removed_fraction applies to seeds >= this one
    backend: str = "local"  # or "ray": one Ray task per attempt (spacedex.ray_backend)
    address: str | None = None  # a Ray cluster's; None starts Ray on this machine

    def removed_share(self, seed: int) -> float:
        return self.removed_fraction if seed >= self.removed_from_seed else 0.0

    def settings(self) -> dict[str, Any]:
        return {
            "expert": EXPERT_NAME,
            "split": self.split,
            "resolution": self.resolution,
            "max_steps": self.max_steps,
            "recovery_fraction": self.recovery_fraction,
            "keep_failures": self.keep_failures,
            "action_noise": self.action_noise,
            "entry_rise": self.entry_rise,
            "expert_overrides": dict(self.expert_overrides),
            "sim_overrides": dict(self.sim_overrides),
        }


def _parse_seeds(text: str) -> tuple[int, int | None]:
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a = int(parts[0]) if parts[0] else 0
        b = int(parts[1]) if parts[1] else None
    except ValueError:
        raise InputError(f"--seeds {text!r}: expected A:B with integers, e.g. 0:2000") from None
    if a < 0 or (b is not None and b <= a):
        raise InputError(f"--seeds {text!r}: expected 0 <= A < B")
    return a, b


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spacedex collect", description=DESCRIPTION)
    p.add_argument("--out", required=True, help="dataset directory (created; resumed if present)")
    p.add_argument("--episodes", type=int, required=True, help="episodes to store (see above)")
    p.add_argument("--split", default="train", help="object split: train or unseen")
    p.add_argument("--seeds", default="0:", help="scene seed range A:B (B exclusive, open)")
    p.add_argument("--recovery-fraction", type=float, default=0.05)
    p.add_argument("--resolution", "--image-size", dest="resolution", type=int, default=128,
                   help="camera resolution in pixels (square)")  # fmt: skip
    add_backend_arguments(p, "simulation")
    p.add_argument("--keep-failures", action="store_true", help="also store failed episodes")
    p.add_argument("--max-steps", type=int, default=300, help="control steps per episode")
    p.add_argument("--action-noise", type=float, default=0.0,
                   help="std (rad) of the noise on the executed arm targets (DART); 0: none")  # fmt: skip
    p.add_argument("--cleared-fraction", type=float, default=0.0,
                   help="share of blocked scenes demonstrated as the target's grasp after the "
                   "blockers were put aside, instead of the first blocker's removal")  # fmt: skip
    p.add_argument("--removed-fraction", type=float, default=0.0,
                   help="share of the other blocked scenes demonstrated as the target's grasp "
                   "after the expert removed the blockers for real")  # fmt: skip
    p.add_argument("--removed-from-seed", type=int, default=0, metavar="S",
                   help="--removed-fraction applies to scene seeds S and above only")  # fmt: skip
    p.add_argument("--entry-rise", type=float, default=0.0,
                   help="m the expert's hand crosses the shelf front above its grasp height, "
                   "descending once past the lip (SideGraspConfig.entry_rise); 0: level")  # fmt: skip
    p.add_argument("--expert-set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="SideGraspConfig fields for the expert, e.g. blocker_along=0.01 (see "
                   "spacedex.expert.side_grasp)")  # fmt: skip
    p.add_argument("--sim-set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="SimConfig fields of the simulator, e.g. shelf_paint=random")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def parse_args(argv: list[str]) -> tuple[CollectConfig, bool]:
    from spacedex.sim.config import SPLITS

    try:
        a = build_parser().parse_args(argv)
    except SystemExit as e:  # argparse already printed its message
        if e.code == 0:
            raise
        raise InputError("invalid arguments (see usage above)") from None
    if a.episodes < 1:
        raise InputError(f"--episodes {a.episodes}: expected a positive integer")
    if a.split not in SPLITS:
        raise InputError(f"--split {a.split!r}: expected one of {list(SPLITS)}")
    check_demo_mix(a)
    if not 16 <= a.resolution <= 2048:
        raise InputError(f"--resolution {a.resolution}: expected 16..2048 pixels")
    from spacedex.ray_backend import check_backend

    check_backend(a.backend, a.address, a.workers)
    if a.workers is None:  # a Ray run sizes itself from the cluster (0); a local one is serial
        a.workers = 0 if a.backend == "ray" else 1
    if a.max_steps < 1:
        raise InputError(f"--max-steps {a.max_steps}: expected a positive integer")
    if not 0.0 <= a.action_noise <= 0.2:
        raise InputError(f"--action-noise {a.action_noise}: expected 0 .. 0.2 rad")
    if a.cleared_fraction == 1.0:
        print("spacedex collect: warning: --cleared-fraction 1 demonstrates every blocked seed "
              "cleared, so the episodes collected now hold no blocker removal", file=sys.stderr)  # fmt: skip
    start, stop = _parse_seeds(a.seeds)
    overrides, sim_overrides = demo_overrides(a.entry_rise, a.expert_set, a.sim_set)
    cfg = CollectConfig(
        Path(a.out), a.episodes, a.split, start, stop, a.recovery_fraction, a.resolution,
        a.workers, a.keep_failures, a.max_steps, a.action_noise, a.cleared_fraction,
        a.entry_rise, overrides, a.removed_fraction, sim_overrides, a.removed_from_seed,
        a.backend, a.address,
    )  # fmt: skip
    return cfg, not a.no_progress


def expert_config(entry_rise: float = 0.0, overrides: dict[str, Any] | None = None):
    """The expert's SideGraspConfig; an unknown field or a bad value is named."""
    from spacedex.expert.side_grasp import SideGraspConfig

    overrides = dict(overrides or {})
    if "entry_rise" in overrides:
        raise InputError("--expert-set entry_rise: use --entry-rise")
    try:
        return SideGraspConfig(entry_rise=entry_rise).override(**overrides)
    except ConfigError as e:
        raise InputError(f"--expert-set: {e}") from e


def check_demo_mix(a: argparse.Namespace) -> None:
    """The flags that shape what the demos hold, as ``spacedex collect`` and ``spacedex
    reproduce`` both take them: --recovery-fraction, --cleared-fraction, --removed-fraction,
    --removed-from-seed, --entry-rise."""
    if not 0.0 <= a.recovery_fraction <= 1.0:
        raise InputError(f"--recovery-fraction {a.recovery_fraction}: expected a number in [0, 1]")
    if not 0.0 <= a.cleared_fraction <= 1.0:
        raise InputError(f"--cleared-fraction {a.cleared_fraction}: expected a number in [0, 1]")
    if not 0.0 <= a.removed_fraction <= 1.0:
        raise InputError(f"--removed-fraction {a.removed_fraction}: expected a number in [0, 1]")
    if a.removed_from_seed < 0:
        raise InputError(f"--removed-from-seed {a.removed_from_seed}: expected a seed >= 0")
    if not 0.0 <= a.entry_rise <= 0.1:
        raise InputError(f"--entry-rise {a.entry_rise}: expected 0 .. 0.1 m")


def demo_overrides(
    entry_rise: float, expert_set: Sequence[str], sim_set: Sequence[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``--expert-set`` and ``--sim-set`` (as ``spacedex collect`` and ``spacedex reproduce``
    take them) as SideGraspConfig and SimConfig overrides, each field and value checked before
    any attempt."""
    expert = parse_overrides(expert_set)
    expert_config(entry_rise, expert)
    return expert, parse_sim_set(sim_set)


def read_settings(directory: str | Path) -> dict[str, Any]:
    """The settings a dataset was collected with (its collect_config.json), {} for a dataset
    from before they were recorded; a damaged file is an InputError naming it."""
    path = Path(directory) / CONFIG_NAME
    if not path.is_file():
        return {}
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as e:
        raise InputError(f"{path} cannot be read ({e})") from e


def parse_sim_set(sim_set: Sequence[str], job: str = "collect") -> dict[str, Any]:
    """``--sim-set`` as SimConfig overrides, each field and value checked; the fields ``job``
    sets itself are refused."""
    sim = parse_overrides(sim_set)
    owned = sorted(set(sim) & set(SIM_FIELDS_OWNED))
    if owned:
        raise InputError(
            f"--sim-set {owned}: {job} sets these itself (--resolution and its step budget)"
        )
    sim_config(128, 300, sim)  # any size and length: only the overrides are being checked
    return sim


def sim_config(resolution: int, max_steps: int, overrides: dict[str, Any] | None = None):
    """The simulator collection runs; an unknown field or a bad value is named."""
    from spacedex.sim.config import SimConfig

    cfg = SimConfig(image_size=resolution, render_depth=False, max_steps=max_steps)
    return cfg.override(**overrides) if overrides else cfg
