"""spacedex export: float16 weights, float32 statistics, same config, near-identical chunks."""

import numpy as np
import pytest
import torch
from policy_helpers import make_obs
from safetensors import safe_open

from spacedex.errors import InputError
from spacedex.policy import SpaceDexPolicy, load_policy
from spacedex.policy.export import export_checkpoint, main


def test_export_halves_the_weights_and_keeps_the_policy(tmp_path, tiny_policy: SpaceDexPolicy):
    tiny_policy.save_pretrained(tmp_path / "full")
    summary = export_checkpoint(tmp_path / "full", tmp_path / "small", card="# card\n")
    full = (tmp_path / "full" / "model.safetensors").stat().st_size
    assert summary["bytes"] < 0.6 * full
    assert (tmp_path / "small" / "README.md").read_text() == "# card\n"
    with safe_open(str(tmp_path / "small" / "model.safetensors"), "pt") as f:
        dtypes = {k: f.get_tensor(k).dtype for k in f.keys()}  # noqa: SIM118
    stats = [d for k, d in dtypes.items() if k.startswith("normalizer.") and d.is_floating_point]
    assert stats and all(d == torch.float32 for d in stats)
    assert dtypes["dit.in_proj.weight"] == torch.float16
    small = load_policy(tmp_path / "small")
    assert small.cfg == tiny_policy.cfg
    assert next(small.parameters()).dtype == torch.float32
    obs = make_obs(tiny_policy.cfg)
    a, b = tiny_policy.predict_chunk(obs, seed=3), small.predict_chunk(obs, seed=3)
    assert np.abs(a - b).max() < 0.05  # float16 rounding of the weights only


def test_export_refuses_a_missing_source_and_a_bad_dtype(tmp_path, tiny_policy, capsys):
    with pytest.raises(InputError, match="neither 'expert'"):
        export_checkpoint(tmp_path / "nope", tmp_path / "out")
    tiny_policy.save_pretrained(tmp_path / "full")
    with pytest.raises(InputError, match="dtype='int4'"):
        export_checkpoint(tmp_path / "full", tmp_path / "out", dtype="int4")
    assert main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "spacedex export: error" in capsys.readouterr().err
