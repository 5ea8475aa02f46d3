"""Regression test against a committed golden artefact (see tests/policy/golden.py)."""

from __future__ import annotations

import pytest
import torch
from golden import ARTIFACT, REGENERATE, compute_golden
from safetensors import safe_open

ATOL, RTOL = 1e-5, 1e-5
# param_stats are float64 sums over ~1e5 weights: a changed initialisation moves them far more.
TOL = {"param_stats": (1e-6, 1e-9)}


def _load() -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    if not ARTIFACT.is_file():
        pytest.fail(f"golden artefact {ARTIFACT} is missing; create it with `{REGENERATE}`")
    with safe_open(str(ARTIFACT), framework="pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}, f.metadata() or {}  # noqa: SIM118


def test_golden_artifact_is_small() -> None:
    assert ARTIFACT.stat().st_size < 16_000


def test_policy_matches_golden_output() -> None:
    want, meta = _load()
    got = compute_golden()
    assert set(got) == set(want), f"artefact keys {sorted(want)} != {sorted(got)}; `{REGENERATE}`"
    hint = (
        "\nThe tiny policy's output changed. If this change of numerics is intended (a new layer, "
        f"a changed init or schedule), regenerate the artefact deliberately with `{REGENERATE}` "
        "and commit tests/policy/artifacts/golden_tiny.safetensors with a note why. "
        f"Artefact written with torch {meta.get('torch')}, running torch {torch.__version__}. "
        "Only 'param_stats' differing means the initialisation changed; 'loss' alone, the "
        "training path; 'actions' alone, sampling."
    )
    bad = []
    for k in sorted(want):
        atol, rtol = TOL.get(k, (ATOL, RTOL))
        w, g = want[k], got[k].to(want[k].dtype)
        if w.shape != g.shape or not torch.allclose(g, w, atol=atol, rtol=rtol):
            diff = (g.double() - w.double()).abs().max().item() if w.shape == g.shape else "shape"
            bad.append(f"{k}: max |diff| {diff} (atol {atol}, rtol {rtol})")
    assert not bad, "golden mismatch:\n  " + "\n  ".join(bad) + hint


def test_golden_is_deterministic_within_a_run() -> None:
    a, b = compute_golden(), compute_golden()
    for k in a:
        assert torch.equal(a[k], b[k]), k
