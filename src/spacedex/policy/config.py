"""PolicyConfig: every dimension and switch of the low-level controller, plus its named presets.

One model class serves SpaceDex, the DexGraspVLA-style baseline and every ablation; a preset
is only a set of field values. Paper values are in the "paper" preset; "cpu" is sized from the
CPU budget table in DESIGN.md.
"""

from __future__ import annotations

import dataclasses

from spacedex.config import Config, check, check_choice, check_range, register_preset
from spacedex.data.schema import FRONT_VIEW, HEAD_VIEWS
from spacedex.perception.goal import goal_dim
from spacedex.policy.site_frame import N_ARM, N_HAND, SITE_ARM_DIM, SITE_STEP_DIM

# Numbers per mask in spacedex.policy.vision.mask_geometry.
MASK_GEOMETRY_DIM = 8

__all__ = ["FRONT_VIEW", "HEAD_VIEWS", "PolicyConfig", "cpu_config", "paper_config"]


@dataclasses.dataclass(frozen=True)
class PolicyConfig(Config):
    name: str = "spacedex"

    # -- robot / data dimensions ----------------------------------------------------------
    action_dim: int = 22
    proprio_dim: int = 22
    tactile_dim: int = 5
    n_arm: int = 7  # action[:n_arm] is the arm, action[n_arm:n_arm + n_hand] the hand
    n_hand: int = 15
    n_head_views: int = 3

    # -- shape parameters (diffusion_policy naming) ---------------------------------------
    horizon: int = 32  # H_a: actions predicted per chunk
    n_obs_steps: int = 1  # observation frames the chunk is conditioned on
    n_action_steps: int = 16  # actions executed before re-planning (receding horizon)

    # -- vision ---------------------------------------------------------------------------
    image_size: int = 518  # images are resized to this inside the policy
    patch_size: int = 14
    vision_width: int = 768
    vision_layers: int = 12
    vision_heads: int = 12
    vision_mlp_ratio: int = 4
    # Local path or hub id of a Dinov2Model checkpoint; None builds one from the sizes above.
    backbone: str | None = None
    backbone_local_files_only: bool = True  # never fetch weights at run time by default
    require_pretrained_backbone: bool = False
    allow_random_init: bool = False
    freeze_backbone: bool = False
    share_wrist_backbone: bool = False
    mask_channels: int = 64
    mask_layers: int = 4
    mask_fusion: str = "concat"  # "concat": cat per patch then project; "add": sum of projections
    use_mask: bool = True
    # One extra head token from the full-resolution mask's geometry (centroid, box, size), so
    # the target's image position reaches the policy at sub-patch precision. Off in both
    # presets: on the cpu preset it did not raise closed-loop success (docs/policy.md,
    # "Reading the target's position").
    mask_geometry_token: bool = False
    # Tell the controller its goal as numbers (spacedex.perception.goal): the masked object's
    # depth point, visible size and category, measured once per sub-task, as one low-dim
    # token; in the site frame the chunk's positions are then taken from that point. Not in
    # the paper; on in the cpu preset.
    goal_vector: bool = False
    # Append the shelf bay the goal point lies in, from the robot's shelf model
    # (``perception.goal.shelf_fields``: the floor the hand enters over, lip included, the
    # ceiling, the bay's side limits). The goal vector alone leaves the policy to guess them
    # from 56 px images; its strikes are on these surfaces. Off in both presets.
    goal_shelf: bool = False
    wrist_layers: int = 3  # extra transformer layers on the wrist DINOv2 tokens
    head_view: str = "selected"  # "selected": obs["view"]; "front": always the front camera
    view_embedding: bool = True

    # -- conditioning ---------------------------------------------------------------------
    d_model: int = 768  # D: common latent width of observation and action tokens
    use_tactile: bool = True
    conditioning: str = "wrist_xattn"  # or "concat": all tokens side by side (no wrist query)
    xattn_heads: int = 12
    w_wrist: float = 2.0  # camera importance, applied as log(w) attention-logit bias
    w_head: float = 1.0
    camera_dropout: float = 0.5  # P(drop all head tokens of a sample) during training

    # -- denoiser (DiT) -------------------------------------------------------------------
    # Also drive every block's adaLN with an MLP of the low-dimensional observation (proprio,
    # tactile, mask geometry), added to the timestep embedding: diffusion_policy's FiLM
    # "global conditioning". Off in the paper preset, where they reach the DiT by
    # cross-attention only; on in the cpu preset, with the goal vector.
    adaln_lowdim: bool = False
    dit_layers: int = 12
    dit_heads: int = 12
    dit_mlp_ratio: int = 4
    dropout: float = 0.0

    # -- arm-hand separation --------------------------------------------------------------
    arm_hand_separation: bool = True
    d_arm: int = 0  # 0 means d_model // 2 (paper: 384 for D = 768)
    d_hand: int = 0
    lambda_ah: float = 0.5

    # -- diffusion ------------------------------------------------------------------------
    num_train_timesteps: int = 50
    num_inference_steps: int = 16
    # Run time: the initial DDIM noise is drawn at this scale (1 = the trained distribution).
    # Below 1 the deterministic sampler starts nearer the chunk distribution's centre, a
    # lower-temperature sample; training never reads it.
    init_noise_scale: float = 1.0
    beta_schedule: str = "squaredcos_cap_v2"
    # "sample" (predict the clean chunk): a tiny overfit run samples its training chunks to
    # 0.01-0.02 normalised error where "epsilon" stays at ~0.5 (docs/policy.md, Sampling).
    prediction_type: str = "sample"
    clip_sample: bool = True
    # "trailing" starts DDIM at t = T-1, where x_t is pure noise as sampled; diffusers'
    # default "leading" starts at 45 of 50 (16 steps) or 36 (4 steps), where training never
    # saw pure noise.
    timestep_spacing: str = "trailing"

    # -- normalisation --------------------------------------------------------------------
    normalization: str = "minmax"  # "minmax" to [-1, 1] or "gaussian" (mean / std)
    # "relative": the chunk is denoised as action[t + k] - proprio[t] (joint targets relative
    # to the joints now), so "hold still" is the zero chunk; "absolute": raw joint targets.
    # On 100 demos, an absolute model trained 2,000 steps sampled chunks further from its own
    # training demos than holding still (0.399 vs 0.356 rad; docs/policy.md, Action frame).
    # "site": grasp-site poses from the site now and hand joints minus the joints now
    # (spacedex.policy.site_frame), run through IK: the model denoises chunk_dim = 24 values.
    action_frame: str = "relative"

    # -- data selection (applied by spacedex.data.SequenceDataset) ------------------------
    include_recovery: bool = True
    include_failures: bool = False
    train_view_rule: str = "largest_mask"  # which head view a demo episode trains on

    def validate(self) -> None:
        for f in ("action_dim", "proprio_dim", "tactile_dim", "n_arm", "n_hand", "horizon"):
            check_range(f, getattr(self, f), 1)
        check(
            self.n_arm + self.n_hand == self.action_dim,
            f"n_arm + n_hand = {self.n_arm + self.n_hand} must equal action_dim={self.action_dim}",
        )
        for f in ("n_head_views", "image_size", "vision_width", "d_model"):
            check_range(f, getattr(self, f), 1)
        for f in ("vision_mlp_ratio", "dit_mlp_ratio"):
            check_range(f, getattr(self, f), 1)
        check_range("n_obs_steps", self.n_obs_steps, 1, 16)
        check_range("n_action_steps", self.n_action_steps, 1, self.horizon)
        check_range("patch_size", self.patch_size, 1)
        check(
            self.image_size % self.patch_size == 0,
            f"image_size={self.image_size} must be a multiple of patch_size={self.patch_size}",
        )
        for f, heads in (
            ("vision_width", "vision_heads"),
            ("d_model", "dit_heads"),
            ("d_model", "xattn_heads"),
        ):
            check_range(heads, getattr(self, heads), 1)
            check(
                getattr(self, f) % getattr(self, heads) == 0,
                f"{f}={getattr(self, f)} must be divisible by {heads}={getattr(self, heads)}",
            )
        for f in ("vision_layers", "mask_layers", "dit_layers", "mask_channels"):
            check_range(f, getattr(self, f), 1)
        check_range("wrist_layers", self.wrist_layers, 0)
        check_choice("mask_fusion", self.mask_fusion, ["concat", "add"])
        check(
            self.use_mask or not self.mask_geometry_token,
            "mask_geometry_token=true needs use_mask=true (the token is computed from the mask)",
        )
        check(
            self.goal_vector or not self.goal_shelf,
            "goal_shelf=true needs goal_vector=true (the shelf fields extend the goal vector)",
        )
        check_choice("head_view", self.head_view, ["selected", "front"])
        check_choice("conditioning", self.conditioning, ["wrist_xattn", "concat"])
        check_range("w_wrist", self.w_wrist, 1e-3)
        check_range("w_head", self.w_head, 1e-3)
        check_range("camera_dropout", self.camera_dropout, 0.0, 1.0)
        check_range("dropout", self.dropout, 0.0, 0.9)
        check_range("d_arm", self.d_arm, 0)
        check_range("d_hand", self.d_hand, 0)
        check_range("lambda_ah", self.lambda_ah, 0.0)
        check_range("num_train_timesteps", self.num_train_timesteps, 2)
        check_range("num_inference_steps", self.num_inference_steps, 1, self.num_train_timesteps)
        check_range("init_noise_scale", self.init_noise_scale, 0.0, 1.0)
        check_choice(
            "beta_schedule", self.beta_schedule, ["linear", "scaled_linear", "squaredcos_cap_v2"]
        )
        check_choice("prediction_type", self.prediction_type, ["epsilon", "sample"])
        check_choice("timestep_spacing", self.timestep_spacing, ["trailing", "leading", "linspace"])
        check_choice("normalization", self.normalization, ["minmax", "gaussian"])
        check_choice("action_frame", self.action_frame, ["relative", "absolute", "site"])
        check(
            self.action_frame != "site" or (self.n_arm, self.n_hand) == (N_ARM, N_HAND),
            f"action_frame='site' needs the robot's own arm and hand (n_arm={N_ARM}, "
            f"n_hand={N_HAND}), got n_arm={self.n_arm}, n_hand={self.n_hand}",
        )
        check(
            self.action_frame == "absolute" or self.proprio_dim >= self.action_dim,
            f"action_frame='relative' needs proprio_dim={self.proprio_dim} >= "
            f"action_dim={self.action_dim} (the first action_dim proprio entries are the joints)",
        )
        check_choice("train_view_rule", self.train_view_rule, ["largest_mask", "front"])
        check(
            self.backbone is None or (isinstance(self.backbone, str) and self.backbone != ""),
            "backbone must be a local path or hub id string, or null",
        )

    # Derived sizes, so model code never repeats arithmetic on config fields.
    @property
    def n_patches(self) -> int:
        return (self.image_size // self.patch_size) ** 2

    @property
    def lowdim_dim(self) -> int:
        """Width of the low-dimensional observation vector (all n_obs_steps steps)."""
        per_step = self.proprio_dim + (self.tactile_dim if self.use_tactile else 0)
        if self.mask_geometry_token:
            per_step += MASK_GEOMETRY_DIM
        if self.goal_vector:
            per_step += self.goal_dim
        return self.n_obs_steps * per_step

    @property
    def goal_dim(self) -> int:
        """Values of the goal vector the policy is told (with goal_vector)."""
        return goal_dim(self.goal_shelf)

    @property
    def chunk_dim(self) -> int:
        """Values per step of the chunk the model denoises (action_dim but in the site frame)."""
        return SITE_STEP_DIM if self.action_frame == "site" else self.action_dim

    @property
    def chunk_arm(self) -> int:
        """The arm's share of chunk_dim: its joints, or the site pose's 9 values."""
        return SITE_ARM_DIM if self.action_frame == "site" else self.n_arm

    @property
    def arm_width(self) -> int:
        return self.d_arm or self.d_model // 2

    @property
    def hand_width(self) -> int:
        return self.d_hand or self.d_model // 2


# -- presets ---------------------------------------------------------------------------------

# Ablation name -> field changes, applied on top of the full model at either scale.
ABLATIONS: dict[str, dict] = {
    "no_separation": {"arm_hand_separation": False},
    "single_camera": {"head_view": "front", "train_view_rule": "front"},
    "no_tactile": {"use_tactile": False},
    "no_wrist_xattn": {"conditioning": "concat"},
    "no_recovery": {"include_recovery": False},
    # DexGraspVLA-style controller: head view with mask + wrist view through DINOv2, a DiT
    # that cross-attends to the plain concatenation of tokens; no tactile, no arm-hand split,
    # no wrist-centric attention, no camera weighting or dropout.
    "dexgraspvla": {
        "use_tactile": False,
        "arm_hand_separation": False,
        "conditioning": "concat",
        "w_wrist": 1.0,
        "w_head": 1.0,
        "camera_dropout": 0.0,
        "wrist_layers": 0,
    },
}


def paper_config(**kw) -> PolicyConfig:
    """DINOv2 ViT-B/14 at 518 px (1369 tokens x 768), D = 768; needs pretrained weights."""
    base = {"name": "paper", "require_pretrained_backbone": True}
    return PolicyConfig(**{**base, **kw})


def cpu_config(**kw) -> PolicyConfig:
    """Small enough to train on 2 CPU threads (see docs/policy.md for measured numbers)."""
    # 56 px and widths 96 / 128: 2.4 M values that train 3.6x faster per sample than the
    # 9.4 M-value 112 px / 192 / 256 sizing of the first runs, for about the same chunk error
    # per sample seen (docs/policy.md, "The cpu preset's sizes").
    base = dict(
        name="cpu",
        image_size=56,
        patch_size=14,
        vision_width=96,
        vision_layers=4,
        vision_heads=2,
        mask_channels=16,
        d_model=128,
        xattn_heads=4,
        dit_layers=4,
        dit_heads=4,
        # One wrist refiner layer instead of the paper's 3 buys ~15 % train throughput on CPU.
        wrist_layers=1,
        share_wrist_backbone=True,
        # The recipe of the shipped checkpoint: the goal as numbers, grasp-site chunks from
        # the goal point, low-dim adaLN. From scratch on 120 demos this took the DiT from 2/40
        # to 9/40 unseen-100 trials (docs/policy.md, "The goal as numbers").
        goal_vector=True,
        action_frame="site",
        adaln_lowdim=True,
    )
    return PolicyConfig(**{**base, **kw})


register_preset("policy", "paper", paper_config)
register_preset("policy", "cpu", cpu_config)
for _abl, _changes in ABLATIONS.items():
    register_preset("policy", _abl, lambda c=_changes, n=_abl: paper_config(**c, name=n))
    register_preset(
        "policy", f"cpu_{_abl}", lambda c=_changes, n=_abl: cpu_config(**c, name=f"cpu_{n}")
    )
