"""Masked-image pretraining of the policy's backbone: it learns, it loads as the policy's
backbone, and a killed run resumes to the same weights."""

from __future__ import annotations

import pytest
import torch

from spacedex.config import get_preset
from spacedex.errors import ConfigError, InputError
from spacedex.io import read_jsonl
from spacedex.policy import encoder_pretrain as E
from spacedex.policy.vision import build_backbone

TINY = {
    "image_size": 32,
    "patch_size": 8,
    "vision_width": 32,
    "vision_layers": 1,
    "vision_heads": 2,
}


def _cfg(data, **kw) -> E.EncoderPretrainConfig:
    policy = get_preset("policy", "cpu").override(**TINY)
    base = dict(data=str(data), policy=policy, steps=40, batch_size=8, lr=3e-3, warmup_steps=2,
                held_out=0.5, save_every=5, log_every=5, threads=1, frame_stride=2)  # fmt: skip
    return E.EncoderPretrainConfig(**{**base, **kw})


def test_masks_hide_the_asked_share_of_patches() -> None:
    m = E.random_masks(5, 16, 0.6, torch.Generator().manual_seed(0))
    assert m.shape == (5, 16) and m.sum(1).tolist() == [10] * 5
    assert not torch.equal(m[0], m[1])  # a new draw per image


def test_patches_follow_the_backbones_patch_order() -> None:
    model = E.MaskedImageModel(get_preset("policy", "cpu").override(**TINY))
    x = torch.zeros(1, 3, 32, 32)
    x[0, :, 8:16, 0:8] = torch.arange(64.0).view(8, 8)  # patch (row 1, col 0): index 4
    t = model.patches(x)
    assert t.shape == (1, 16, 192)
    assert t[0, 4].abs().sum() > 0 and t[0, [i for i in range(16) if i != 4]].abs().sum() == 0


def test_pretraining_learns_loads_as_the_backbone_and_resumes(demos, tmp_path, monkeypatch) -> None:
    cfg = _cfg(demos)
    straight = E.pretrain(cfg, tmp_path / "a", progress=False)
    assert straight["train_images"] > 0 and straight["held_out_images"] > 0
    assert straight["held_out_loss"] < straight["held_out_loss_at_init"]
    assert "policy.backbone=" in (tmp_path / "a" / "model" / "README.md").read_text()
    logged = [r["held_out_loss"] for r in read_jsonl(tmp_path / "a" / "log.jsonl")]
    assert len(logged) == 8 and logged[-1] < logged[0]

    # The saved model is the policy's backbone once named as such.
    policy = cfg.policy.override(backbone=str(tmp_path / "a" / "model"))
    loaded = build_backbone(policy)
    model = E.MaskedImageModel(cfg.policy)
    model.load_state_dict(
        {k[6:]: v for k, v in _state(tmp_path / "a").items() if k.startswith("model.")}
    )
    for (k, v), w in zip(
        model.backbone.state_dict().items(), loaded.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(v, w, msg=k)
    with pytest.raises(ConfigError, match="vision_width"):
        build_backbone(policy.override(vision_width=64, vision_heads=2))

    # Killed after step 7, rerun: it resumes from step 5 and ends where the straight run did.
    real = E.lr_at

    def dies(c, step):
        if step == 7 and not dies.fired:
            dies.fired = True
            raise KeyboardInterrupt
        return real(c, step)

    dies.fired = False
    monkeypatch.setattr(E, "lr_at", dies)
    with pytest.raises(KeyboardInterrupt):
        E.pretrain(cfg, tmp_path / "b", progress=False)
    resumed = E.pretrain(cfg, tmp_path / "b", progress=False)
    assert resumed["resumed_from"] == 5
    a, b = _state(tmp_path / "a"), _state(tmp_path / "b")
    for k in a:
        torch.testing.assert_close(a[k], b[k], msg=k)


def _state(out) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    from spacedex.perception.learned.training import latest_state

    step, name = latest_state(out)
    return load_file(str(out / "state" / name / "state.safetensors"))


def test_bad_settings_are_named(tmp_path) -> None:
    with pytest.raises(ConfigError, match="views=\\('top',\\)"):
        _cfg(tmp_path, views=("top",))
    with pytest.raises(ConfigError, match="mask_ratio"):
        _cfg(tmp_path, mask_ratio=1.0)
    with pytest.raises(InputError, match="holds no dataset"):
        E.load_images(_cfg(tmp_path))
    rc = E.main(["--data", str(tmp_path), "--out", str(tmp_path / "o"), "--views", "top"])
    assert rc == 2
