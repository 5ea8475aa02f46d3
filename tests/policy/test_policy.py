from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_helpers import fake_stats, make_batch, make_obs, make_tiny_policy, tiny_config

from spacedex.config import get_preset, list_presets
from spacedex.errors import ConfigError, InputError
from spacedex.policy import SpaceDexPolicy, load_policy, make_policy
from spacedex.policy.normalizer import Normalizer


def test_predict_chunk_shapes(tiny_policy: SpaceDexPolicy) -> None:
    cfg = tiny_policy.cfg
    a = tiny_policy.predict_chunk(make_obs(cfg), seed=0)
    assert a.shape == (cfg.horizon, cfg.action_dim) and a.dtype == np.float32
    ab = tiny_policy.predict_chunk(make_obs(cfg, batch=3), seed=0)
    assert ab.shape == (3, cfg.horizon, cfg.action_dim)
    assert np.isfinite(ab).all()


def test_token_counts_follow_config(tiny_policy: SpaceDexPolicy) -> None:
    cfg = tiny_policy.cfg
    batch = make_batch(cfg, b=2)
    enc = tiny_policy.encode(batch)
    # wrist + head patch tokens, one proprio and one tactile token
    assert enc.tokens.shape == (2, 2 * cfg.n_patches + 2, cfg.d_model)
    assert enc.bias.shape == enc.tokens.shape[:2]
    assert tiny_policy.obs_encoder.geometry_proj is None
    # + the mask geometry token
    geometric = make_tiny_policy(mask_geometry_token=True)
    assert geometric.encode(batch).tokens.shape[1] == 2 * cfg.n_patches + 3


def test_mask_geometry_reads_position_and_size_at_any_resolution() -> None:
    from spacedex.policy.vision import mask_geometry

    m = torch.zeros(2, 20, 40, dtype=torch.uint8)
    m[0, 5:10, 10:30] = 1  # rows 5-9, cols 10-29; m[1] is empty
    g = mask_geometry(m)
    xs, ys = torch.linspace(-1, 1, 40), torch.linspace(-1, 1, 20)
    want = [
        1.0,
        (100 / 800) ** 0.5,
        xs[10:30].mean(),
        ys[5:10].mean(),
        xs[10],
        ys[5],
        xs[29],
        ys[9],
    ]
    assert torch.allclose(g[0], torch.tensor(want), atol=1e-6)
    assert torch.equal(g[1], torch.zeros(8))
    big = m.repeat_interleave(2, 1).repeat_interleave(2, 2)  # the same masks at 2x resolution
    assert torch.allclose(mask_geometry(big), g, atol=2 / 40)


def test_paper_preset_dimensions_on_meta_device() -> None:
    cfg = get_preset("policy", "paper").override(allow_random_init=True)
    assert cfg.n_patches == 1369 and cfg.vision_width == 768 and cfg.d_model == 768
    with torch.device("meta"):
        policy = SpaceDexPolicy(cfg)
        px = torch.zeros(1, 3, cfg.image_size, cfg.image_size)
        out = policy.obs_encoder.vision.head_backbone(pixel_values=px).last_hidden_state
    assert tuple(out.shape) == (1, 1369 + 1, 768)  # patch tokens + CLS
    head = policy.head
    assert head.phi_arm[-1].out_features == 384 and head.phi_hand[-1].out_features == 384
    assert head.psi.in_features == 1536 and head.psi.out_features == 22
    assert head.aux_arm.out_features == 7 and head.aux_hand.out_features == 15


def test_paper_preset_refuses_random_backbone() -> None:
    with pytest.raises(ConfigError, match="pretrained DINOv2"):
        make_policy("paper")


def test_pretrained_backbone_loads_from_local_path(tmp_path) -> None:
    from transformers import Dinov2Config, Dinov2Model

    cfg = tiny_config()
    dino = Dinov2Model(
        Dinov2Config(
            hidden_size=32, num_hidden_layers=1, num_attention_heads=2, image_size=28, patch_size=14
        )
    )
    dino.save_pretrained(tmp_path / "dino")
    policy = SpaceDexPolicy(
        cfg.override(backbone=str(tmp_path / "dino"), require_pretrained_backbone=True)
    )
    got = policy.obs_encoder.vision.head_backbone.embeddings.cls_token
    assert torch.equal(got, dino.embeddings.cls_token)
    with pytest.raises(ConfigError, match="vision_width"):
        SpaceDexPolicy(
            cfg.override(backbone=str(tmp_path / "dino"), vision_width=64, vision_heads=2)
        )
    with pytest.raises(ConfigError, match="could not load"):
        SpaceDexPolicy(cfg.override(backbone=str(tmp_path / "missing")))


def test_presets_exist_and_switch_one_class() -> None:
    names = list_presets("policy")
    for n in (
        "paper",
        "cpu",
        "dexgraspvla",
        "no_separation",
        "single_camera",
        "no_tactile",
        "no_wrist_xattn",
        "cpu_dexgraspvla",
        "cpu_no_separation",
        "cpu_single_camera",
        "cpu_no_tactile",
        "cpu_no_wrist_xattn",
        "no_recovery",
        "cpu_no_recovery",
    ):
        assert n in names
    assert get_preset("policy", "cpu_no_recovery").include_recovery is False
    with pytest.raises(ConfigError, match="expected one of"):
        get_preset("policy", "nope")


def test_no_separation_has_no_arm_params() -> None:
    p = make_tiny_policy(arm_hand_separation=False)
    names = [n for n, _ in p.named_parameters()]
    assert not any("phi_arm" in n or "phi_hand" in n for n in names)
    losses = p.train().compute_loss(make_batch(p.cfg))
    assert "loss_arm" not in losses
    full = make_tiny_policy()
    assert any("phi_arm" in n for n, _ in full.named_parameters())
    assert {"loss_arm", "loss_hand"} <= set(full.train().compute_loss(make_batch(full.cfg)))


def test_arm_hand_loss_weighting() -> None:
    p = make_tiny_policy().train()
    torch.manual_seed(1)
    losses = p.compute_loss(make_batch(p.cfg))
    expect = losses["loss_main"] + 0.5 * (losses["loss_arm"] + losses["loss_hand"])
    assert torch.allclose(losses["loss"], expect)


def test_no_tactile_ignores_tactile() -> None:
    p = make_tiny_policy(use_tactile=False)
    obs = make_obs(p.cfg)
    a = p.predict_chunk(obs, seed=3)
    obs["tactile"] = obs["tactile"] + 5.0
    assert np.array_equal(a, p.predict_chunk(obs, seed=3))
    del obs["tactile"]  # not even required
    assert np.array_equal(a, p.predict_chunk(obs, seed=3))
    # The full model does use it.
    full = make_tiny_policy()
    obs = make_obs(full.cfg)
    a = full.predict_chunk(obs, seed=3)
    obs["tactile"] = obs["tactile"] + 5.0
    assert not np.array_equal(a, full.predict_chunk(obs, seed=3))


def test_single_camera_ignores_view_and_uses_front() -> None:
    p = make_tiny_policy(head_view="front")
    obs = make_obs(p.cfg)
    a = p.predict_chunk(obs, seed=0)
    obs["view"] = 2
    assert np.array_equal(a, p.predict_chunk(obs, seed=0))
    obs["head_rgb"][2] = 0  # right view changes: no effect
    assert np.array_equal(a, p.predict_chunk(obs, seed=0))
    obs["head_rgb"][1] = 255 - obs["head_rgb"][1]
    assert not np.array_equal(a, p.predict_chunk(obs, seed=0))


def test_selected_view_is_used(tiny_policy: SpaceDexPolicy) -> None:
    obs = make_obs(tiny_policy.cfg)
    a = tiny_policy.predict_chunk(obs, seed=0)
    obs["head_rgb"][0] = 0  # a view that is not selected
    assert np.array_equal(a, tiny_policy.predict_chunk(obs, seed=0))
    obs["view"] = 0
    assert not np.array_equal(a, tiny_policy.predict_chunk(obs, seed=0))


def test_wrist_xattn_switch_changes_graph() -> None:
    with_x = make_tiny_policy()
    without = make_tiny_policy(conditioning="concat")
    assert with_x.obs_encoder.wrist_xattn is not None
    assert without.obs_encoder.wrist_xattn is None


def test_camera_dropout_masks_head_tokens() -> None:
    p = make_tiny_policy(camera_dropout=1.0, mask_geometry_token=True).train()
    batch = make_batch(p.cfg)
    keep = p._head_dropout(4, torch.device("cpu"))
    assert not keep.any()
    enc = p.encode(batch, keep)
    n = p.cfg.n_patches
    head = slice(n, 2 * n + 1)  # head patches and the mask geometry token
    assert torch.isinf(enc.bias[:, head]).all()
    assert torch.isfinite(enc.bias[:, :n]).all() and torch.isfinite(enc.bias[:, head.stop :]).all()
    # With the head dropped, neither the head image nor its mask can influence the encoding.
    batch2 = dict(batch, head_rgb=255 - batch["head_rgb"], head_mask=1 - batch["head_mask"])
    e2 = p.encode(batch2, keep)
    wrist = slice(0, n)
    assert torch.allclose(enc.tokens[:, wrist], e2.tokens[:, wrist], atol=1e-6)
    # Camera weights: log(w) on wrist and head tokens.
    p0 = make_tiny_policy(mask_geometry_token=True).eval()
    bias = p0.encode(batch).bias
    assert torch.allclose(bias[:, :n], torch.full_like(bias[:, :n], np.log(2.0)))
    assert torch.allclose(bias[:, n : 2 * n], torch.zeros_like(bias[:, n : 2 * n]))
    assert p0._head_dropout(4, torch.device("cpu")).all()  # never at inference


def test_kv_cache_matches_recompute(tiny_policy: SpaceDexPolicy) -> None:
    batch = make_batch(tiny_policy.cfg)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    a = tiny_policy.sample_actions(batch, g1, cache_kv=True)
    b = tiny_policy.sample_actions(batch, g2, cache_kv=False)
    assert torch.allclose(a, b, atol=1e-5)


def test_seed_determinism(tiny_policy: SpaceDexPolicy) -> None:
    obs = make_obs(tiny_policy.cfg)
    a = tiny_policy.predict_chunk(obs, seed=7)
    assert np.array_equal(a, tiny_policy.predict_chunk(obs, seed=7))
    assert not np.array_equal(a, tiny_policy.predict_chunk(obs, seed=8))
    g = torch.Generator().manual_seed(7)
    assert np.array_equal(a, tiny_policy.predict_chunk(obs, generator=g))


def test_save_load_round_trip(tmp_path, tiny_policy: SpaceDexPolicy) -> None:
    obs = make_obs(tiny_policy.cfg)
    a = tiny_policy.predict_chunk(obs, seed=11)
    tiny_policy.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "model.safetensors").is_file()
    assert (tmp_path / "ckpt" / "config.json").is_file()
    loaded = load_policy(tmp_path / "ckpt")
    assert loaded.cfg == tiny_policy.cfg
    assert np.array_equal(a, loaded.predict_chunk(obs, seed=11))
    # Normalisation statistics travel inside the weights.
    for k, v in tiny_policy.normalizer.stats().items():
        assert torch.equal(v, loaded.normalizer.stats()[k])
    # Saving again over an existing checkpoint replaces it.
    tiny_policy.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in (tmp_path).iterdir()) == ["ckpt"]


def test_separate_wrist_backbone_round_trip(tmp_path) -> None:
    p = make_tiny_policy(share_wrist_backbone=False)
    assert p.obs_encoder.vision.wrist_backbone is not None
    obs = make_obs(p.cfg)
    a = p.predict_chunk(obs, seed=0)
    p.save_pretrained(tmp_path / "c")
    assert np.array_equal(a, load_policy(tmp_path / "c").predict_chunk(obs, seed=0))


def test_load_rejects_non_checkpoint(tmp_path) -> None:
    with pytest.raises(InputError, match="not a policy checkpoint"):
        load_policy(tmp_path)


def test_freeze_backbone() -> None:
    p = make_tiny_policy(freeze_backbone=True).train()
    p.compute_loss(make_batch(p.cfg))["loss"].backward()
    for prm in p.obs_encoder.vision.backbone_parameters():
        assert not prm.requires_grad and prm.grad is None
    assert p.dit.in_proj.weight.grad is not None


def test_normalizer_round_trip() -> None:
    for mode in ("minmax", "gaussian"):
        n = Normalizer({"action": 3}, mode)
        stats = {
            "action.min": torch.tensor([0.0, -2.0, 5.0]),
            "action.max": torch.tensor([1.0, 2.0, 5.0]),
            "action.mean": torch.tensor([0.5, 0.0, 5.0]),
            "action.std": torch.tensor([0.3, 1.0, 0.0]),
        }
        n.load_stats(stats)
        x = torch.tensor([[0.2, 1.5, 5.0], [1.0, -2.0, 5.0]])
        y = n.normalize("action", x)
        assert torch.allclose(n.unnormalize("action", y), x, atol=1e-6)
        assert torch.all(y[:, 2] == 0)  # constant dimension
        if mode == "minmax":
            assert torch.allclose(y[1, :2], torch.tensor([1.0, -1.0]))


def test_unfitted_normalizer_is_an_error() -> None:
    p = SpaceDexPolicy(tiny_config())
    with pytest.raises(InputError, match="normalisation statistics"):
        p.predict_chunk(make_obs(p.cfg), seed=0)
    with pytest.raises(InputError, match="action_delta"):  # the relative frame's chunk stats
        p.set_normalization({"action.min": torch.zeros(22)})
    absolute = SpaceDexPolicy(tiny_config(action_frame="absolute"))
    with pytest.raises(InputError, match="action.max"):
        absolute.set_normalization({"action.min": torch.zeros(22)})


def test_relative_chunks_are_the_absolute_model_plus_the_current_joints() -> None:
    """Same weights: the relative policy decodes its chunk with the delta statistics and adds
    the joints it stands at; nothing else differs."""
    stats = fake_stats(tiny_config())
    relative = make_tiny_policy(action_frame="relative")
    absolute = SpaceDexPolicy(tiny_config(action_frame="absolute"))
    absolute.load_state_dict(relative.state_dict())
    delta = {k: v for k, v in stats.items() if k.startswith("action_delta.")}
    absolute.set_normalization({**stats, **{k.replace("_delta", ""): v for k, v in delta.items()}})
    obs = make_obs(relative.cfg)
    a = relative.predict_chunk(obs, seed=5)
    b = absolute.predict_chunk(obs, seed=5)
    assert np.allclose(a, b + obs["proprio"][None, :22], atol=1e-5)


def test_site_frame_policy_denoises_site_rows_and_returns_joint_targets(tmp_path) -> None:
    """A site-frame policy's model is 24 values wide; it trains on FK rows of the batch's joint
    chunk, samples rows, and hands back joint targets through IK, near the joints it stands at
    (the IK is rate-limited to the expert's joint speed), then round-trips its checkpoint."""
    from spacedex.policy.site_frame import SITE_STEP_DIM

    policy = make_tiny_policy(action_frame="site")
    assert policy.cfg.chunk_dim == SITE_STEP_DIM and policy.head.psi.out_features == SITE_STEP_DIM
    batch = make_batch(policy.cfg, 2)
    rows = policy.target_chunk(batch)
    assert rows.shape == (2, policy.cfg.horizon, SITE_STEP_DIM)
    loss = policy.compute_loss(batch)["loss"]
    assert torch.isfinite(loss)
    loss.backward()
    obs = make_obs(policy.cfg)
    chunk = policy.predict_chunk(obs, seed=3)
    assert chunk.shape == (policy.cfg.horizon, 22) and np.isfinite(chunk).all()
    steps = np.arange(1, policy.cfg.horizon + 1)[:, None]
    assert (np.abs(chunk[:, :7] - obs["proprio"][None, :7]) <= 0.1 * steps + 1e-5).all()
    policy.save_pretrained(tmp_path / "site")
    again = load_policy(tmp_path / "site")
    assert np.allclose(again.predict_chunk(obs, seed=3), chunk, atol=1e-5)
    with pytest.raises(InputError, match="action_site"):
        SpaceDexPolicy(tiny_config(action_frame="site")).set_normalization({})
    with pytest.raises(ValueError, match="n_arm=7"):
        tiny_config(action_frame="site", n_arm=6, action_dim=21, proprio_dim=21)


def test_checkpoints_without_an_action_frame_load_as_absolute(tmp_path) -> None:
    import json

    make_tiny_policy(action_frame="absolute").save_pretrained(tmp_path / "old")
    meta = json.loads((tmp_path / "old" / "config.json").read_text())
    del meta["config"]["action_frame"]  # as written before the field existed
    (tmp_path / "old" / "config.json").write_text(json.dumps(meta))
    assert load_policy(tmp_path / "old").cfg.action_frame == "absolute"


def test_checkpoints_written_before_the_lowdim_fields_load_unchanged(tmp_path) -> None:
    import json

    old = make_tiny_policy()
    old.save_pretrained(tmp_path / "old")
    meta = json.loads((tmp_path / "old" / "config.json").read_text())
    del meta["config"]["mask_geometry_token"], meta["config"]["adaln_lowdim"]  # older fields
    (tmp_path / "old" / "config.json").write_text(json.dumps(meta))
    loaded = load_policy(tmp_path / "old")
    assert not loaded.cfg.mask_geometry_token and not loaded.cfg.adaln_lowdim
    obs = make_obs(old.cfg)
    assert np.array_equal(old.predict_chunk(obs, seed=1), loaded.predict_chunk(obs, seed=1))


def test_bad_observations_raise_clear_errors(tiny_policy: SpaceDexPolicy) -> None:
    cfg = tiny_policy.cfg
    good = make_obs(cfg)
    cases = [
        ({k: v for k, v in good.items() if k != "wrist_rgb"}, "missing \\['wrist_rgb'\\]"),
        (dict(good, proprio=np.zeros(21)), "proprio"),
        (dict(good, proprio=np.full(22, np.nan)), "NaN"),
        (dict(good, head_rgb=good["head_rgb"][:2]), "head_rgb"),
        (dict(good, head_rgb=good["head_rgb"].astype(np.float32)), "uint8"),
        (dict(good, head_mask=good["head_mask"][:, :10]), "head_mask"),
        (dict(good, view=3), "view"),
        (dict(good, view=1.5), "view"),
        ("not a dict", "dict"),
    ]
    for obs, msg in cases:
        with pytest.raises(InputError, match=msg):
            tiny_policy.predict_chunk(obs, seed=0)


def test_multi_obs_steps() -> None:
    p = make_tiny_policy(n_obs_steps=2)
    a = p.predict_chunk(make_obs(p.cfg), seed=0)
    assert a.shape == (p.cfg.horizon, 22)
    enc = p.encode(make_batch(p.cfg, b=2))
    assert enc.tokens.shape[1] == 2 * (2 * p.cfg.n_patches + 2)
    with pytest.raises(InputError, match="proprio"):
        p.predict_chunk(make_obs(tiny_config()), seed=0)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="n_arm"):
        tiny_config(n_arm=6)
    with pytest.raises(ConfigError, match="multiple of patch_size"):
        tiny_config(image_size=30)
    with pytest.raises(ConfigError, match="unknown key"):
        tiny_config().override(d_modle=3)
    with pytest.raises(ConfigError, match="n_action_steps"):
        tiny_config(n_action_steps=9)
    with pytest.raises(ConfigError, match="mask_geometry_token=true needs use_mask"):
        tiny_config(mask_geometry_token=True, use_mask=False)


def test_fake_stats_shape() -> None:
    assert fake_stats(tiny_config())["action.min"].shape == (22,)


def test_adaln_lowdim_starts_as_the_model_without_it_and_respects_camera_dropout() -> None:
    plain = make_tiny_policy(mask_geometry_token=True)
    film = make_tiny_policy(mask_geometry_token=True, adaln_lowdim=True)
    missing = film.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("dit.lowdim_embed.") for k in missing)
    obs = make_obs(plain.cfg)
    # The zero-initialised output layer: no change until training moves it.
    assert np.allclose(plain.predict_chunk(obs, seed=2), film.predict_chunk(obs, seed=2), atol=1e-6)
    batch = make_batch(film.cfg, b=2)
    enc = film.encode(batch)
    assert enc.lowdim.shape == (2, film.cfg.lowdim_dim) == (2, 22 + 5 + 8)
    moved = dict(batch, head_mask=torch.zeros_like(batch["head_mask"]))
    assert not torch.equal(film.encode(moved).lowdim, enc.lowdim)
    keep = torch.zeros(2, dtype=torch.bool)  # camera dropped: its mask geometry is hidden too
    assert torch.equal(film.encode(moved, keep).lowdim, film.encode(batch, keep).lowdim)
    assert plain.encode(batch).lowdim is None
