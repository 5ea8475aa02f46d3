"""One simulator + agent running trials one after another (:class:`TrialWorker`), in this
process or in each worker process of a parallel evaluation (``_init_worker``,
``_run_in_worker``), and the agent settings an evaluation gives its controller.
"""

from __future__ import annotations

from typing import Any

from spacedex.evaluation.config import EvalConfig
from spacedex.evaluation.policies import check_loaded_policy, load_eval_policy
from spacedex.evaluation.run_records import method_name
from spacedex.evaluation.seeds import TrialSpec
from spacedex.log import configure_worker
from spacedex.perception.errors import BackendUnavailable


class TrialWorker:
    """One simulator + agent; runs trials one after another."""

    def __init__(
        self,
        cfg: EvalConfig,
        threads: int | None = None,
        lazy_images: bool = True,
        device: str = "cpu",
    ) -> None:
        import torch

        from spacedex.agent import SpaceDexAgent
        from spacedex.devices import place_policy
        from spacedex.sim.env import TieredShelfGraspEnv

        if threads:
            torch.set_num_threads(threads)
        self.cfg = cfg
        # Lazy: the agent's images are rendered only when it reads them (the same records).
        self.env = TieredShelfGraspEnv(
            cfg.sim_config(), render_mode="rgb_array", lazy_images=lazy_images
        )
        try:
            policy = load_eval_policy(cfg.policy, cfg.policy_overrides, self.env)
            check_loaded_policy(cfg.policy, policy, self.env)
            policy = place_policy(policy, device, cfg.policy)
        except BaseException:
            self.env.close()
            raise
        self.method = method_name(cfg)
        # A planner back-end that cannot load (transformers weights) is kept and met by every
        # trial, so a worker process reports it the way it reports an outage mid-trial.
        self.down: BackendUnavailable | None = None
        try:
            self.agent = SpaceDexAgent(
                policy, agent_config(cfg, policy), planner_cfg=cfg.planner_config()
            )
            self.agent.check_oracles()
        except BackendUnavailable as e:
            self.agent, self.down = None, e

    def run(
        self, spec: TrialSpec, video_path: str | None, rerun_path: str | None = None
    ) -> dict[str, Any]:
        """The trial's record; a trial that raises gives an ``error`` record (with traceback).
        A back-end outage raises BackendUnavailable unless ``on_backend_error="record"``.
        ``rerun_path``: where to write the trial's rerun.io recording (None: no recording)."""
        import time
        import traceback

        from spacedex.evaluation.trial import error_record, run_trial

        t0 = time.perf_counter()
        try:
            if self.down is not None:
                raise self.down.with_traceback(None)
            return run_trial(spec, self.env, self.agent, self.method, video_path, rerun_path)
        except BackendUnavailable as e:
            if self.cfg.on_backend_error == "stop":
                raise
            tb, dt = traceback.format_exc(), time.perf_counter() - t0
            return error_record(spec, self.method, e, tb, dt, kind="backend_unavailable")
        except Exception as e:
            return error_record(
                spec, self.method, e, traceback.format_exc(), time.perf_counter() - t0
            )

    def close(self) -> None:
        self.env.close()


def agent_config(cfg: EvalConfig, policy: Any) -> Any:
    """The evaluation's agent settings for ``policy``."""
    return agent_config_for(cfg, callable(getattr(policy, "reset", None)))


def agent_config_for(cfg: EvalConfig, privileged: bool) -> Any:
    """The evaluation's agent settings, with oracle ``policy`` for a privileged controller."""
    from spacedex.agent import with_policy_oracle

    return with_policy_oracle(cfg.agent.override(planner=cfg.planner), privileged)


_WORKER: TrialWorker | None = None


def _init_worker(
    cfg_dict: dict, threads: int, device: str = "cpu", log_level: int | None = None
) -> None:
    global _WORKER
    import spacedex  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

    configure_worker(log_level)  # the command line's logging, when it set one up
    _WORKER = TrialWorker(EvalConfig.from_dict(cfg_dict), threads, device=device)


def _run_in_worker(spec: TrialSpec, *paths: str | None) -> dict[str, Any]:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.run(spec, *paths)
