"""SpaceDexPolicy: observation encoder + DiT denoiser + action head + DDIM, with its normaliser.

Training batch (what ``spacedex.data.SequenceDataset`` yields, stacked): head_rgb (B, T, H, W, 3)
uint8 of the selected view, head_mask (B, T, H, W) uint8, wrist_rgb (B, T, h, w, 3) uint8,
proprio (B, T, 22), tactile (B, T, 5), view (B,) long, action (B, H_a, 22), all in physical units
(normalisation happens here).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from safetensors import SafetensorError
from safetensors.torch import load_model, save_model
from torch import nn

from spacedex.errors import InputError
from spacedex.io import atomic_directory, atomic_write_json
from spacedex.policy import fused
from spacedex.policy.conditioning import ObsEncoding, ObservationEncoder
from spacedex.policy.config import PolicyConfig
from spacedex.policy.dit import DiT
from spacedex.policy.heads import make_head
from spacedex.policy.inputs import prepare_observation
from spacedex.policy.normalizer import Normalizer
from spacedex.policy.sampling import ddim_coefficients, ddim_update
from spacedex.policy.site_frame import SiteFrame

POLICY_TYPE = "spacedex"
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


def saved_config(fields: dict[str, Any]) -> PolicyConfig:
    """The PolicyConfig of a checkpoint's config.json; those written before the action_frame
    field existed were trained on absolute joint targets."""
    return PolicyConfig.from_dict({"action_frame": "absolute", **fields})


class SpaceDexPolicy(nn.Module):
    def __init__(self, cfg: PolicyConfig, load_pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.obs_encoder = ObservationEncoder(cfg, load_pretrained)
        self.dit = DiT(cfg)
        self.head = make_head(cfg)
        dims = {"action": cfg.chunk_dim, "proprio": cfg.proprio_dim, "tactile": cfg.tactile_dim}
        if cfg.goal_vector:
            dims["goal"] = cfg.goal_dim
        self.normalizer = Normalizer(dims, cfg.normalization)
        self.scheduler = self.make_scheduler(cfg)
        # "site" frame: the robot's grasp-site kinematics, built on first use. Free IK: the
        # policy has no shelf model (set one, SiteFrame(sim_cfg, variant), to add its limit).
        self.site_frame: SiteFrame | None = None
        self.reference_site_labels = False  # True: the row-by-row FK labels (benchmarks)

    @staticmethod
    def make_scheduler(cfg: PolicyConfig) -> DDIMScheduler:
        """The one noise schedule of training (add_noise) and sampling (step)."""
        return DDIMScheduler(
            num_train_timesteps=cfg.num_train_timesteps,
            beta_schedule=cfg.beta_schedule,
            clip_sample=cfg.clip_sample,
            prediction_type=cfg.prediction_type,
            timestep_spacing=cfg.timestep_spacing,
        )

    # -- statistics -----------------------------------------------------------------------
    def set_normalization(self, stats: dict[str, torch.Tensor]) -> None:
        """Dataset statistics (``spacedex.data.load_stats``); a relative-frame policy normalises
        its chunks with the ``action_delta`` entries, a site-frame one with ``action_site``, or
        ``action_goal_site`` with a goal vector (``spacedex.data.stats.goal_stats`` adds those
        and the ``goal`` entries)."""
        cfg = self.cfg
        site = "action_goal_site" if cfg.goal_vector else "action_site"
        key = {"relative": "action_delta", "site": site}.get(cfg.action_frame)
        if cfg.goal_vector and not any(n.startswith("goal.") for n in stats):
            raise InputError(
                "goal_vector=true needs 'goal.*' statistics (spacedex.data.stats.goal_stats); "
                f"have {sorted(stats)}"
            )
        if key is not None:
            names = [n for n in stats if n.startswith(key + ".")]
            if not names:
                raise InputError(
                    f"action_frame={cfg.action_frame!r} needs '{key}.*' statistics "
                    f"(spacedex.data.load_stats computes them); have {sorted(stats)}"
                )
            stats = {**stats, **{"action." + n.split(".", 1)[1]: stats[n] for n in names}}
        self.normalizer.load_stats(stats)

    def _frame(self) -> SiteFrame:
        if self.site_frame is None:
            self.site_frame = SiteFrame()
        return self.site_frame

    def target_chunk(self, batch: dict[str, torch.Tensor], reference: bool = False) -> torch.Tensor:
        """(B, H_a, chunk_dim) what the model denoises, in physical units, from the batch's
        joint-target chunk: relative to the joints, absolute, or site rows (forward kinematics
        of the whole batch at once on its device; ``reference=True``: MuJoCo's, row by row on
        the CPU, as before; ``reference_site_labels`` sets that for ``compute_loss``)."""
        action = batch["action"].float()
        if self.cfg.action_frame != "site":
            return action - self._anchor(batch)
        if not (reference or self.reference_site_labels):
            origin = batch["goal"][:, -1, :3] if self.cfg.goal_vector else None
            return self._frame().encode_batch(action.detach(), batch["proprio"][:, -1], origin)
        proprio = batch["proprio"][:, -1].detach().cpu().numpy()
        actions = action.detach().cpu().numpy()
        rows = self._frame().encode(actions, proprio, self._origin(batch), reference=True)
        return torch.from_numpy(rows).to(action.device)

    def _origin(self, batch: dict[str, torch.Tensor]) -> np.ndarray | None:
        """(B, 3) where site rows' positions are taken from: the goal point, or None (the grasp
        site now)."""
        if not self.cfg.goal_vector:
            return None
        return batch["goal"][:, -1, :3].detach().cpu().double().numpy()

    def _anchor(self, batch: dict[str, torch.Tensor]) -> torch.Tensor | float:
        """What the chunk is relative to: (B, 1, A) joints of the latest frame, or 0 (site rows
        carry their own origin)."""
        if self.cfg.action_frame in ("absolute", "site"):
            return 0.0
        return batch["proprio"][:, -1:, : self.cfg.action_dim].float()

    # -- encoding -------------------------------------------------------------------------
    def encode(
        self, batch: dict[str, torch.Tensor], head_keep: torch.Tensor | None = None
    ) -> ObsEncoding:
        """Observation tokens C_obs; ``head_keep`` (B,) bool, default all True."""
        n = self.normalizer
        b = batch["proprio"].shape[0]
        if head_keep is None:
            head_keep = torch.ones(b, dtype=torch.bool, device=batch["proprio"].device)
        images = ("head_tokens", "wrist_tokens") if "head_tokens" in batch else ("head_rgb", "wrist_rgb")  # fmt: skip
        obs = {
            **{k: batch[k] for k in images},
            "head_mask": batch["head_mask"],
            "view": batch["view"],
            "proprio": n.normalize("proprio", batch["proprio"].float()),
            "tactile": n.normalize("tactile", batch["tactile"].float()),
        }
        if self.cfg.goal_vector:
            obs["goal"] = n.normalize("goal", batch["goal"].float())
        return self.obs_encoder(obs, head_keep)

    def _head_dropout(self, b: int, device: torch.device) -> torch.Tensor:
        if not self.training or self.cfg.camera_dropout <= 0:
            return torch.ones(b, dtype=torch.bool, device=device)
        return torch.rand(b, device=device) >= self.cfg.camera_dropout

    # -- training -------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Diffusion loss (+ lambda_ah * (arm aux + hand aux) with separation)."""
        cfg = self.cfg
        actions = self.normalizer.normalize("action", self.target_chunk(batch))
        b, device = actions.shape[0], actions.device
        cond = self.encode(batch, self._head_dropout(b, device))
        noise = torch.randn_like(actions)
        t = torch.randint(0, cfg.num_train_timesteps, (b,), device=device)
        noisy = self.scheduler.add_noise(actions, noise, t)
        out = self.head(self.dit(noisy, t, cond))
        target = noise if cfg.prediction_type == "epsilon" else actions
        main = F.mse_loss(out.pred, target)
        losses = {"loss_main": main}
        loss = main
        if out.aux_arm is not None:
            arm = F.mse_loss(out.aux_arm, target[..., : cfg.chunk_arm])
            hand = F.mse_loss(out.aux_hand, target[..., cfg.chunk_arm :])
            loss = loss + cfg.lambda_ah * (arm + hand)
            losses.update(loss_arm=arm, loss_hand=hand)
        losses["loss"] = loss
        return losses

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.compute_loss(batch)

    # -- sampling -------------------------------------------------------------------------
    def sample_actions(
        self,
        batch: dict[str, torch.Tensor],
        generator: torch.Generator | None = None,
        cache_kv: bool = True,
        fast: bool = True,
    ) -> torch.Tensor:
        """DDIM sampling of (B, H_a, chunk_dim) chunks in physical units (site rows in the site
        frame; ``predict_chunk`` turns them into joint targets).

        The observation is encoded and each block's cross-attention K/V projected once per
        chunk (``cache_kv=False`` recomputes them every step; same result, slower). In eval
        mode the steps' adaLN modulations are computed together and each step runs the
        modules' ``infer`` paths with the DDIM update in closed form (``fast=False``: the
        step-by-step modules and diffusers' scheduler, as before; the same chunk up to float
        rounding, tests/policy/test_chunk_speed.py).
        """
        if fast and not self.training:
            with torch.inference_mode(), fused.session():
                return self._sample_fast(batch, generator, cache_kv)
        with torch.no_grad():
            return self._sample_reference(batch, generator, cache_kv)

    def _initial_noise(
        self, b: int, device: torch.device, generator: torch.Generator | None
    ) -> torch.Tensor:
        gen_device = generator.device if generator is not None else device
        shape = (b, self.cfg.horizon, self.cfg.chunk_dim)
        noise = torch.randn(shape, generator=generator, device=gen_device).to(device)
        return noise * self.cfg.init_noise_scale  # x 1.0 is exact: the default is unchanged

    def _sample_reference(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None, cache_kv: bool
    ) -> torch.Tensor:
        cfg = self.cfg
        cond = self.encode(batch)
        kv = self.dit.project_condition(cond) if cache_kv else None
        device = cond.tokens.device
        x = self._initial_noise(cond.tokens.shape[0], device, generator)
        sched = DDIMScheduler.from_config(self.scheduler.config)
        sched.set_timesteps(cfg.num_inference_steps, device=device)
        for t in sched.timesteps:
            pred = self.head(self.dit(x, t.to(device), cond, kv), with_aux=False).pred
            x = sched.step(pred, t, x).prev_sample
        return self.normalizer.unnormalize("action", x) + self._anchor(batch)

    def _sample_fast(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None, cache_kv: bool
    ) -> torch.Tensor:
        cond = self.encode(batch)
        device = cond.tokens.device
        x = self._initial_noise(cond.tokens.shape[0], device, generator)
        steps = ddim_coefficients(self.scheduler, self.cfg.num_inference_steps)
        timesteps = torch.tensor([s[0] for s in steps], device=device)
        block_mod, final_mod = self.dit.step_modulation(timesteps, cond)
        mask = cond.bias[:, None, None, :].to(x.dtype)
        kv = self.dit.project_condition(cond) if cache_kv else None
        clip = self.scheduler.config.clip_sample_range if self.cfg.clip_sample else None
        for (_, a, b, a_prev, b_prev), bm, fm in zip(steps, block_mod, final_mod, strict=True):
            kv_step = kv if kv is not None else self.dit.project_condition(cond)
            out = self.head.infer(self.dit.infer(x, bm, fm, kv_step, mask))
            x = ddim_update(out, x, a, b, a_prev, b_prev, self.cfg.prediction_type, clip)
        return self.normalizer.unnormalize("action", x) + self._anchor(batch)

    def predict_chunk(
        self,
        obs: dict[str, Any],
        generator: torch.Generator | None = None,
        seed: int | None = None,
        fast: bool = True,
    ) -> np.ndarray:
        """Action chunk (H_a, action_dim) float32 in physical units, (B, H_a, A) when batched.

        Execute the first ``cfg.n_action_steps`` actions, then call again (receding horizon).
        ``seed`` (or ``generator``) makes the sampling noise, hence the chunk, reproducible.
        ``fast=False`` samples and decodes by the reference paths (``sample_actions``,
        ``SiteFrame.decode``): the previous implementation, kept for comparison.
        """
        if generator is not None and seed is not None:
            raise InputError("pass either generator or seed, not both")
        batch, batched = prepare_observation(obs, self.cfg)
        device = next(self.parameters()).device
        batch = {k: v.to(device) for k, v in batch.items()}
        if seed is not None:
            generator = torch.Generator(device="cpu").manual_seed(int(seed))
        was_training = self.training
        if was_training:  # train()/eval() walk every module: only when the mode changes
            self.eval()
        try:
            actions = self.sample_actions(batch, generator, fast=fast)
        finally:
            if was_training:
                self.train()
        out = actions.float().cpu().numpy()
        if self.cfg.action_frame == "site":
            proprio = batch["proprio"][:, -1].cpu().numpy()
            origin = self._origin(batch)
            origins = [None] * len(out) if origin is None else list(origin)
            out = np.stack(
                [
                    self._frame().decode(r, p, o, reference=not fast)
                    for r, p, o in zip(out, proprio, origins, strict=True)
                ]
            )
        return out if batched else out[0]

    # -- checkpoints ----------------------------------------------------------------------
    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        """Write config.json + model.safetensors (normaliser included) atomically to ``directory``."""
        directory = Path(directory)
        # An interrupted save leaves the old directory intact.
        with atomic_directory(directory, owned={CONFIG_NAME, WEIGHTS_NAME}) as tmp:
            atomic_write_json(
                tmp / CONFIG_NAME, {"type": POLICY_TYPE, "config": self.cfg.to_dict()}
            )
            save_model(
                self, str(tmp / WEIGHTS_NAME), metadata={"format": "pt", "type": POLICY_TYPE}
            )
        return directory

    @classmethod
    def from_pretrained(
        cls,
        directory: str | os.PathLike,
        map_location: str | torch.device = "cpu",
        *,
        revision: str | None = None,
        allow_download: bool | None = None,
        cache_dir: str | os.PathLike | None = None,
        **overrides: Any,
    ) -> SpaceDexPolicy:
        """Load a directory written by :meth:`save_pretrained` (no pickle involved), or a
        Hugging Face Hub id ``OWNER/NAME[@REVISION]`` of one (spacedex.hub.resolve_pretrained:
        from the local cache unless ``allow_download`` or SPACEDEX_ALLOW_DOWNLOAD=1).

        ``overrides`` change run-time fields only (e.g. ``num_inference_steps``); a change to a
        shape field fails when the weights are loaded.
        """
        from spacedex.hub import resolve_pretrained

        directory = resolve_pretrained(
            directory,
            revision=revision,
            allow_download=allow_download,
            cache_dir=cache_dir,
            what="policy checkpoint",
        )
        cfg_path, w_path = directory / CONFIG_NAME, directory / WEIGHTS_NAME
        if not cfg_path.is_file() or not w_path.is_file():
            raise InputError(
                f"{directory} is not a policy checkpoint: expected {CONFIG_NAME} and {WEIGHTS_NAME}"
            )
        try:
            meta = json.loads(cfg_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(
                f"{cfg_path} cannot be read as JSON ({e}); the checkpoint is damaged"
            ) from None
        if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
            raise InputError(f"{cfg_path} holds no policy config ({{'type', 'config'}} expected)")
        if meta.get("type") != POLICY_TYPE:
            raise InputError(f"{cfg_path} has type {meta.get('type')!r}; expected {POLICY_TYPE!r}")
        cfg = saved_config(meta["config"])
        if overrides:
            cfg = cfg.override(**overrides)
        policy = cls(cfg, load_pretrained=False)
        try:
            missing, unexpected = load_model(
                policy, str(w_path), strict=False, device=str(map_location)
            )
        except (OSError, SafetensorError) as e:
            # A truncated or overwritten file: safetensors reads its header length first.
            raise InputError(
                f"{w_path} cannot be read ({e}); the checkpoint is truncated or damaged"
            ) from None
        if missing or unexpected:
            raise InputError(
                f"{w_path} does not match the config: missing {sorted(missing)[:8]}, "
                f"unexpected {sorted(unexpected)[:8]}"
            )
        return policy.to(map_location).eval()

    def push_to_hub(
        self,
        repo_id: str,
        *,
        card: str | None = None,
        private: bool | None = None,
        token: str | None = None,
        revision: str | None = None,
        commit_message: str | None = None,
        api: Any = None,
    ) -> Any:
        """Upload this policy to Hub model repo ``repo_id`` (created if missing): the
        :meth:`save_pretrained` files and a model card (``card``, else one from the config;
        with the Hub metadata header either way). Returns the commit info; ``api`` is an
        ``HfApi`` (default: a new one with ``token``). A checkpoint folder with its own card
        and agent.json (``spacedex export``) is pushed whole by spacedex.hub.push_checkpoint."""
        import tempfile

        from spacedex.hub import CARD_NAME, card_with_metadata, push_checkpoint
        from spacedex.policy.card import policy_card

        with tempfile.TemporaryDirectory(prefix="spacedex-policy-") as tmp:
            folder = self.save_pretrained(Path(tmp) / repo_id.rpartition("/")[2])
            n_values = sum(v.numel() for v in self.state_dict().values())
            dtype = str(next(self.parameters()).dtype).removeprefix("torch.")
            text = (
                card_with_metadata(card)
                if card is not None
                else policy_card(
                    self.cfg, title=repo_id, n_values=n_values, dtype=dtype, load_as=repo_id
                )
            )
            (folder / CARD_NAME).write_text(text, encoding="utf-8")
            return push_checkpoint(
                folder,
                repo_id,
                private=private,
                token=token,
                revision=revision,
                commit_message=commit_message,
                api=api,
            )
