"""Golden output of a tiny, deterministically built policy (LeRobot-style regression artefact).

The artefact ``artifacts/golden_tiny.safetensors`` holds, for the policy of
:func:`build_golden_policy` and the observation / batch below:

    actions        predict_chunk(obs, seed=GOLDEN_SEED)           (H_a, 22)
    actions_batch  predict_chunk(batched obs, seed=GOLDEN_SEED)   (2, H_a, 22)
    loss           compute_loss(batch) after torch.manual_seed     (n_terms,)  training path
    param_stats    [sum, sum of squares, numel] of the weights     (3,)        initialisation

``test_golden.py`` recomputes them and compares with a tolerance. Regenerate it *deliberately*
(only when a change to the model's numerics is intended, and say so in the commit message)::

    .venv/bin/python tests/policy/golden.py

and commit the rewritten file. ``--check`` compares without writing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from policy_helpers import fake_stats, make_batch, make_obs, tiny_config  # noqa: E402

from spacedex.policy import SpaceDexPolicy  # noqa: E402

ARTIFACT = Path(__file__).resolve().parent / "artifacts" / "golden_tiny.safetensors"
REGENERATE = ".venv/bin/python tests/policy/golden.py"
GOLDEN_SEED = 1234
INIT_SEED = 0
LOSS_SEED = 7
LOSS_KEYS = ("loss", "loss_main", "loss_arm", "loss_hand")


def build_golden_policy() -> SpaceDexPolicy:
    """Tiny policy, float32, built from a fixed seed (the same sizes as the other unit tests)."""
    torch.manual_seed(INIT_SEED)
    cfg = tiny_config(name="golden")
    policy = SpaceDexPolicy(cfg).float()
    policy.set_normalization(fake_stats(cfg))
    return policy.eval()


def compute_golden() -> dict[str, torch.Tensor]:
    prev = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        policy = build_golden_policy()
        cfg = policy.cfg
        actions = policy.predict_chunk(make_obs(cfg, seed=3), seed=GOLDEN_SEED)
        batched = policy.predict_chunk(make_obs(cfg, batch=2, seed=4), seed=GOLDEN_SEED)
        policy.train()
        torch.manual_seed(LOSS_SEED)
        with torch.no_grad():
            losses = policy.compute_loss(make_batch(cfg, b=3, seed=5))
        flat = torch.cat([p.detach().flatten() for p in policy.state_dict().values()]).double()
    finally:
        torch.use_deterministic_algorithms(prev)
    return {
        "actions": torch.from_numpy(actions),
        "actions_batch": torch.from_numpy(batched),
        "loss": torch.stack([losses[k] for k in LOSS_KEYS]).float(),
        "param_stats": torch.stack([flat.sum(), flat.square().sum(), torch.tensor(flat.numel())]),
    }


def write_golden(path: Path = ARTIFACT) -> Path:
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "torch": torch.__version__,
        "regenerate": REGENERATE,
        "loss_keys": ",".join(LOSS_KEYS),
    }
    save_file({k: v.contiguous() for k, v in compute_golden().items()}, str(path), metadata=meta)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare only, do not write")
    args = parser.parse_args(argv)
    if args.check:
        from safetensors.torch import load_file

        want, got = load_file(str(ARTIFACT)), compute_golden()
        for k in want:
            diff = (want[k].double() - got[k].double()).abs().max().item()
            print(f"{k:14s} max |diff| = {diff:.3g}")
        return 0
    print(f"wrote {write_golden()} ({ARTIFACT.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
