"""Vision encoders: DINOv2 for head and wrist images, a conv mask encoder fused per patch."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from transformers import Dinov2Config, Dinov2Model

from spacedex.errors import ConfigError
from spacedex.policy.config import PolicyConfig

# DINOv2 was trained on ImageNet-normalised inputs.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def build_backbone(cfg: PolicyConfig, load_pretrained: bool = True) -> Dinov2Model:
    """A transformers ``Dinov2Model``: pretrained from ``cfg.backbone`` or built from the sizes.

    ``load_pretrained=False`` builds the architecture only (used when a whole-policy checkpoint
    will overwrite the weights right after), so it skips the random-init guard.
    """
    if cfg.backbone is not None and load_pretrained:
        try:
            model = Dinov2Model.from_pretrained(
                cfg.backbone,
                local_files_only=cfg.backbone_local_files_only,
                attn_implementation="sdpa",
            )
        except OSError as e:
            raise ConfigError(
                f"could not load DINOv2 weights from backbone={cfg.backbone!r}: {e}. Pass a local "
                "directory written by Dinov2Model.save_pretrained (or a hub id already in the local "
                "cache; set backbone_local_files_only=false to allow a download)."
            ) from e
        got = (model.config.hidden_size, model.config.patch_size, model.config.num_hidden_layers)
        want = (cfg.vision_width, cfg.patch_size, cfg.vision_layers)
        if got != want:
            raise ConfigError(
                f"backbone {cfg.backbone!r} has (hidden_size, patch_size, layers)={got} but the "
                f"policy config says (vision_width, patch_size, vision_layers)={want}; make them agree"
            )
        return _freeze_unused(model)
    if load_pretrained and cfg.require_pretrained_backbone and not cfg.allow_random_init:
        raise ConfigError(
            f"preset {cfg.name!r} needs pretrained DINOv2 weights but backbone is not set. Pass "
            "--set policy.backbone=/path/to/dinov2-base (a directory saved with "
            "Dinov2Model.save_pretrained, or a hub id in the local cache), or "
            "--set policy.allow_random_init=true to train the backbone from scratch on purpose."
        )
    dcfg = Dinov2Config(
        hidden_size=cfg.vision_width,
        num_hidden_layers=cfg.vision_layers,
        num_attention_heads=cfg.vision_heads,
        mlp_ratio=cfg.vision_mlp_ratio,
        image_size=cfg.image_size,
        patch_size=cfg.patch_size,
        num_channels=3,
    )
    dcfg._attn_implementation = "sdpa"
    return _freeze_unused(Dinov2Model(dcfg))


def _freeze_unused(model: Dinov2Model) -> Dinov2Model:
    """DINOv2's ``mask_token`` only enters with ``bool_masked_pos`` (masked-image pre-training),
    which the policy never passes. Left trainable it never gets a gradient, and DDP (multi-process
    training) refuses parameters that take no part in the loss."""
    model.embeddings.mask_token.requires_grad_(False)
    return model


def resize_uint8(x: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C, H, W) uint8 -> (N, C, size, size) uint8, antialiased bilinear (unchanged at size).

    Resizing in uint8 takes torch's vectorised uint8 path, an order of magnitude faster on CPU
    than resizing float images; the rounding error is below 1/255. The training image cache
    (``SequenceDataset.cache_images``) resizes with this too, so cached images are the same.
    """
    if x.shape[-2:] == (size, size):
        return x
    return F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)


def _resize_uint8(x: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C, H, W) uint8 -> (N, C, size, size) float in [0, 1]."""
    return resize_uint8(x, size).float().div_(255.0)


def resize_images(rgb: torch.Tensor, size: int) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, size, size) float, ImageNet-normalised."""
    x = _resize_uint8(rgb.permute(0, 3, 1, 2), size)  # a channels-last view, no copy
    mean = x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = x.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous()


def resize_masks(mask: torch.Tensor, size: int) -> torch.Tensor:
    """(N, H, W) uint8 0/1 -> (N, 1, size, size) float in [0, 1]; antialiasing keeps partial
    coverage at the mask's edge."""
    return _resize_uint8((mask * 255).unsqueeze(1), size)


def mask_geometry(mask: torch.Tensor) -> torch.Tensor:
    """(N, H, W) 0/1 -> (N, 8): present, sqrt(area fraction), centroid (x, y), box (x0, y0, x1,
    y1); 8 is ``config.MASK_GEOMETRY_DIM``.

    Coordinates are pixel centres mapped to [-1, 1] (x right, y down), so the features do not
    depend on the image size; an empty mask gives all zeros. Hand-written because it is a few
    reductions that no library exposes for batched tensors.
    """
    m = (mask > 0).float()
    _, h, w = m.shape
    xs = torch.linspace(-1.0, 1.0, w, device=m.device) if w > 1 else m.new_zeros(1)
    ys = torch.linspace(-1.0, 1.0, h, device=m.device) if h > 1 else m.new_zeros(1)
    cols, rows = m.sum(1), m.sum(2)  # (N, W), (N, H)
    area = cols.sum(1)
    present = area > 0
    safe = area.clamp_min(1.0)
    inf = torch.tensor(float("inf"), device=m.device)
    x0 = torch.where(cols > 0, xs, inf).amin(1)
    x1 = torch.where(cols > 0, xs, -inf).amax(1)
    y0 = torch.where(rows > 0, ys, inf).amin(1)
    y1 = torch.where(rows > 0, ys, -inf).amax(1)
    feats = torch.stack(
        [
            present.float(),
            (area / (h * w)).sqrt(),
            (cols * xs).sum(1) / safe,
            (rows * ys).sum(1) / safe,
            x0,
            y0,
            x1,
            y1,
        ],
        dim=1,
    )
    return torch.where(present[:, None], feats, 0.0)


class MaskEncoder(nn.Module):
    """Lightweight conv encoder: one token per DINOv2 patch, so fusion is patch by patch.

    The first conv patchifies (kernel = stride = patch size); the remaining ones are 3x3 convs
    that let each patch token see the mask's shape around it.
    """

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        c = cfg.mask_channels
        layers: list[nn.Module] = [nn.Conv2d(1, c, cfg.patch_size, stride=cfg.patch_size)]
        for _ in range(cfg.mask_layers - 1):
            layers += [nn.GroupNorm(1, c), nn.GELU(), nn.Conv2d(c, c, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        """(N, 1, S, S) -> (N, n_patches, mask_channels)."""
        return self.net(mask).flatten(2).transpose(1, 2)


class HeadFusion(nn.Module):
    """Fuses DINOv2 patch tokens of the head view with mask tokens into f_head (width D)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.use_mask = cfg.use_mask
        self.mode = cfg.mask_fusion
        self.mask_encoder = MaskEncoder(cfg) if cfg.use_mask else None
        if cfg.use_mask and cfg.mask_fusion == "concat":
            self.proj = nn.Linear(cfg.vision_width + cfg.mask_channels, cfg.d_model)
        else:
            self.proj = nn.Linear(cfg.vision_width, cfg.d_model)
            self.mask_proj = nn.Linear(cfg.mask_channels, cfg.d_model) if cfg.use_mask else None

    def forward(self, rgb_tokens: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if not self.use_mask:
            return self.proj(rgb_tokens)
        m = self.mask_encoder(mask)
        if self.mode == "concat":
            return self.proj(torch.cat([rgb_tokens, m], dim=-1))
        return self.proj(rgb_tokens) + self.mask_proj(m)


class WristRefiner(nn.Module):
    """Projects wrist DINOv2 tokens to D and refines them with extra transformer layers."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.proj = nn.Linear(cfg.vision_width, cfg.d_model)
        self.layers = (
            nn.TransformerEncoder(
                nn.TransformerEncoderLayer(
                    cfg.d_model,
                    cfg.xattn_heads,
                    dim_feedforward=cfg.dit_mlp_ratio * cfg.d_model,
                    dropout=cfg.dropout,
                    activation="gelu",
                    batch_first=True,
                    norm_first=True,
                ),
                num_layers=cfg.wrist_layers,
                enable_nested_tensor=False,
            )
            if cfg.wrist_layers > 0
            else None
        )

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        x = self.proj(tokens)
        return self.layers(x) if self.layers is not None else x


class VisionEncoder(nn.Module):
    """Head (RGB + mask) and wrist images -> f_head (N, P, D) and f_wrist (N, P, D)."""

    def __init__(self, cfg: PolicyConfig, load_pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.head_backbone = build_backbone(cfg, load_pretrained)
        # Shared weights register the backbone once, so the checkpoint holds one copy.
        self.wrist_backbone = (
            None if cfg.share_wrist_backbone else build_backbone(cfg, load_pretrained)
        )
        if cfg.freeze_backbone:
            for p in self.backbone_parameters():
                p.requires_grad_(False)
        self.head_fusion = HeadFusion(cfg)
        self.wrist_refiner = WristRefiner(cfg)

    def backbone_parameters(self) -> list[nn.Parameter]:
        return [p for m in self._backbones() for p in m.parameters()]

    def _backbones(self) -> list[Dinov2Model]:
        return [self.head_backbone] + (
            [self.wrist_backbone] if self.wrist_backbone is not None else []
        )

    def backbone_state(self) -> dict[str, torch.Tensor]:
        """The backbones' weights by name (what a feature cache's digest is taken of)."""
        return {f"{i}.{k}": v for i, m in enumerate(self._backbones()) for k, v in m.state_dict().items()}  # fmt: skip

    def train(self, mode: bool = True) -> VisionEncoder:
        super().train(mode)
        if self.cfg.freeze_backbone:
            # A frozen backbone is a fixed function of the image (what lets its tokens be
            # cached per frame), so it never runs in training mode.
            for m in self._backbones():
                m.eval()
        return self

    def _patch_tokens(self, backbone: Dinov2Model, x: torch.Tensor) -> torch.Tensor:
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cfg.freeze_backbone):
            out = backbone(pixel_values=x).last_hidden_state
        return out[:, 1:, :]  # drop CLS: one token per patch, aligned with the mask tokens

    def patch_tokens(
        self, head_rgb: torch.Tensor, wrist_rgb: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, H, W, 3) uint8 head and wrist images -> their (N, P, vision_width) patch tokens."""
        s = self.cfg.image_size
        h = resize_images(head_rgb, s)
        w = resize_images(wrist_rgb, s)
        if self.wrist_backbone is None:
            # One batched call is faster than two on CPU and identical in result.
            tokens = self._patch_tokens(self.head_backbone, torch.cat([h, w], dim=0))
            head_tok, wrist_tok = tokens.split([h.shape[0], w.shape[0]], dim=0)
            return head_tok, wrist_tok
        return self._patch_tokens(self.head_backbone, h), self._patch_tokens(self.wrist_backbone, w)

    def forward(
        self,
        head_rgb: torch.Tensor | None,
        head_mask: torch.Tensor | None,
        wrist_rgb: torch.Tensor | None,
        head_tokens: torch.Tensor | None = None,
        wrist_tokens: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """head_rgb, wrist_rgb: (N, H, W, 3) uint8; head_mask: (N, H, W) uint8 or None. Or,
        for a frozen backbone, its (N, P, vision_width) ``head_tokens`` and ``wrist_tokens``
        computed beforehand (``policy.feature_cache``) in place of the two images."""
        if head_tokens is None:
            head_tok, wrist_tok = self.patch_tokens(head_rgb, wrist_rgb)
        else:
            head_tok, wrist_tok = head_tokens.float(), wrist_tokens.float()
        mask = resize_masks(head_mask, self.cfg.image_size) if self.cfg.use_mask else None
        return self.head_fusion(head_tok, mask), self.wrist_refiner(wrist_tok)
