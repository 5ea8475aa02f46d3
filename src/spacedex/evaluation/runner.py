"""Run an evaluation: a fixed trial set, one record per trial, resumable, optionally parallel.

``evaluate(cfg, out)`` writes into ``out``:

* ``config.json`` -- the resolved EvalConfig plus the trial list (ids), written first;
* ``trials.jsonl`` -- one record per finished trial, appended and fsync'ed as each finishes; a
  killed run loses at most the trial in flight, and a rerun with the same config skips every
  trial already recorded (a torn last line is dropped before appending). Workers finish out of
  order, so when the run ends the file is rewritten in trial order, one line per trial (the
  last record of each; tracebacks of retried trials stay in ``errors.log``): line k of two
  finished runs is then the same trial;
* ``results.json``, ``report.md``, ``plots/*.png`` and ``videos/*.mp4`` (see report.py);
* ``provenance.jsonl`` -- code commit, library versions and CPU of each start or resume;
* ``errors.log`` -- the traceback of every trial that raised. Such a trial is recorded with
  outcome ``error`` (in no success rate, counted apart) and the evaluation goes on; a rerun
  retries it.

A planner back-end that is down (``BackendUnavailable``: no server listening, HTTP 5xx/401/404,
every view timed out, weights that do not load) is not a trial's outcome. With
``on_backend_error="stop"`` (the default) it stops the evaluation with that error, from any
worker process; the trials already recorded stay, so a rerun resumes. With ``"record"`` each
such trial is recorded as an ``error`` of kind ``backend_unavailable`` and the run goes on.

Before any trial runs, the policy is checked against the simulator (``preflight``): a missing or
corrupt checkpoint, or one whose action / proprio / tactile dimensions, head-camera count or
(for a policy that cannot resize) image resolution differ from the environment's, is refused
with an error naming the checkpoint and each mismatch.

``workers > 1`` starts that many processes (spawn), each with its own simulator, planner and
policy; the parent alone writes records, so appends never interleave. ``device`` (cpu, cuda,
cuda:N, mps) is where each local worker puts the policy; ``rerun`` > 0 writes
``rerun/trial_NNNN.rrd``, a rerun.io recording of each of the first ``rerun`` trials
(``evaluation.rerun_log``). Neither changes a trial's record or the evaluation's identity.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import os
from pathlib import Path
from typing import Any

from tqdm import tqdm

from spacedex.errors import InputError
from spacedex.evaluation.config import EvalConfig
from spacedex.evaluation.policies import check_policy_fits, policy_config, sim_dims
from spacedex.evaluation.run_records import (
    CONFIG_FILE,
    ERRORS_FILE,
    TRIALS_FILE,
    _check_same_run,
    _identity_diff,
    _log_error,
    _perception_weights,
    _repair_jsonl,
    _write_config,
    _write_in_trial_order,
    adopt_evaluation,
    load_records,
    method_name,
    same_policy,
)
from spacedex.evaluation.seeds import TrialSpec, resolve_trials
from spacedex.evaluation.trial_worker import (
    TrialWorker,
    _init_worker,
    _run_in_worker,
    agent_config,
    agent_config_for,
)
from spacedex.io import append_jsonl
from spacedex.log import configured_level
from spacedex.outputs import output_directory
from spacedex.perception.errors import BackendUnavailable
from spacedex.provenance import log_provenance
from spacedex.workers import spawn_executor

# Re-exported: these names were defined here before the runner was split into modules
# (run_records: the directory's files; trial_worker: the simulator + agent), and are
# imported from here.
__all__ = [
    "CONFIG_FILE", "ERRORS_FILE", "TRIALS_FILE", "TrialWorker", "_check_same_run",
    "_identity_diff", "_perception_weights", "_warn_errors", "_write_config", "adopt_evaluation",
    "agent_config", "agent_config_for", "check_run_options", "evaluate", "load_records",
    "method_name", "preflight", "same_policy",
]  # fmt: skip

log = logging.getLogger(__name__)


def preflight(cfg: EvalConfig) -> None:
    """Refuse a policy that cannot run on ``cfg``'s simulator, before any trial (and before
    any worker starts): unreadable checkpoints and dimension mismatches, named."""
    pcfg = policy_config(cfg.policy, cfg.policy_overrides)
    check_policy_fits(cfg.policy, pcfg, sim_dims(cfg.sim_config()))
    from spacedex.agent.core import check_oracles, oracles_needed

    privileged = pcfg is None  # the scripted expert or a state policy
    enabled = agent_config_for(cfg, privileged).oracles
    check_oracles(oracles_needed(cfg.planner_config(), pcfg, privileged), enabled)


def evaluate(
    cfg: EvalConfig,
    out: str | Path,
    progress: bool = True,
    backend: Any = None,
    trial_range: tuple[int, int] | None = None,
    device: str = "cpu",
    rerun: int = 0,
) -> dict[str, Any]:
    """Run (or resume) an evaluation into ``out``; returns the summary written to results.json.
    One evaluation writes into ``out`` at a time (spacedex.outputs). ``device``: where the
    policy runs; ``rerun``: record the first N trials for rerun.io (``out/rerun/``). ``backend`` (a
    ``spacedex.ray_backend.Backend``) runs the trials as Ray tasks; ``trial_range`` (A, B)
    runs only the trials of index A..B-1, a shard (``spacedex.evaluation.shards``)."""
    from spacedex.evaluation.shards import select_trial_range

    check_run_options(device, rerun)
    out = Path(out)
    set_name, specs = resolve_trials(cfg.seed_set, cfg.seeds, cfg.split, cfg.trials)
    specs = select_trial_range(specs, trial_range, set_name)
    ids = [s.trial_id for s in specs]
    if len(set(ids)) != len(ids):
        raise InputError(f"trial set {set_name!r} has duplicate trials")
    preflight(cfg)
    with output_directory(out, "eval", legacy=(TRIALS_FILE, "config.json")):
        return _run_trials(
            cfg,
            out,
            set_name,
            specs,
            ids,
            progress,
            backend,
            trial_range,
            device=device,
            rerun=rerun,
        )


def _run_trials(
    cfg: EvalConfig,
    out: Path,
    set_name: str,
    specs: list[TrialSpec],
    ids: list[str],
    progress: bool,
    backend: Any = None,
    trial_range: tuple[int, int] | None = None,
    device: str = "cpu",
    rerun: int = 0,
) -> dict[str, Any]:
    from spacedex.evaluation.report import write_report

    ray = backend is not None and backend.is_ray
    _check_same_run(out, cfg, ids)
    _write_config(out, cfg, set_name, ids, trial_range)
    path = out / TRIALS_FILE
    _repair_jsonl(path)
    # A trial whose last record is an error is not finished: a rerun tries it again.
    done = {r["trial_id"] for r in load_records(out, ids) if r.get("failure") != "error"}
    todo = [s for s in specs if s.trial_id not in done]
    first_indices = {s.index for s in specs[: cfg.videos]}
    recorded = {s.index for s in specs[:rerun]}

    def finish(rec: dict[str, Any]) -> dict[str, Any]:
        # Videos are recorded relative to the evaluation directory, so it can be moved.
        if rec.get("video"):
            rec["video"] = os.path.relpath(rec["video"], out)
        append_jsonl(path, rec)
        if rec.get("failure") == "error":
            _log_error(out, rec)
            log.warning("trial %d (%s) raised: %s", rec["index"], rec["trial_id"], rec["error"])
        else:
            log.debug("trial %d (%s): success=%s failure=%s steps=%d", rec["index"],
                      rec["trial_id"], rec["success"], rec["failure"], rec["steps"])  # fmt: skip
        bar.update(1)
        bar.set_postfix(success=rec["success"], failure=rec["failure"])
        return rec

    def video_for(s: TrialSpec) -> str | None:
        return (
            str(out / "videos" / f"trial_{s.index:04d}.mp4") if s.index in first_indices else None
        )

    def rerun_for(s: TrialSpec) -> tuple[str, ...]:
        """The trial's rerun recording as an extra argument to ``TrialWorker.run``, if any."""
        return (str(out / "rerun" / f"trial_{s.index:04d}.rrd"),) if s.index in recorded else ()

    bar = tqdm(
        total=len(specs),
        initial=len(specs) - len(todo),
        desc=f"eval {method_name(cfg)} on {set_name}",
        unit="trial",
        disable=not progress,
    )
    n_workers = min(cfg.workers, max(len(todo), 1))
    threads = cfg.torch_threads or max(1, (os.cpu_count() or 1) // n_workers)
    if ray:  # a Ray task holds one CPU
        threads = cfg.torch_threads or 1
    if todo:
        extra = {"backend": "ray", "address": backend.address} if ray else {}
        log.debug("%s: %d of %d trials to run, %d worker(s), policy on %s", out, len(todo),
                 len(specs), n_workers, device)  # fmt: skip
        log_provenance(out, workers=n_workers, torch_threads=threads, device=device, **extra)
    try:
        if ray and todo:
            from spacedex.evaluation.ray_trials import run_on_ray

            for rec in run_on_ray(
                TrialWorker, cfg, todo, video_for, out, threads, backend.address, backend.cpus
            ):
                finish(rec)
        elif n_workers == 1:
            if todo:
                worker = TrialWorker(cfg, threads, device=device)
                try:
                    for s in todo:
                        finish(worker.run(s, video_for(s), *rerun_for(s)))
                finally:
                    worker.close()
        else:
            init = (cfg.to_dict(), threads, device, configured_level())
            with spawn_executor(n_workers, _init_worker, init) as pool:
                futures = [
                    pool.submit(_run_in_worker, s, video_for(s), *rerun_for(s)) for s in todo
                ]
                try:
                    for fut in cf.as_completed(futures):
                        finish(fut.result())
                except BackendUnavailable:
                    for f in futures:  # the trials not yet started; those in flight end soon
                        f.cancel()
                    raise
    except BackendUnavailable as e:
        kept = len(load_records(out, ids))
        raise BackendUnavailable(
            e.backend,
            e.where,
            f"{e.detail}. Stopped: {kept} of {len(ids)} trials are recorded in {out}; rerun the "
            "same command to resume once the back-end is up, or pass --on-backend-error record "
            "to record such trials as errors",
        ) from None
    finally:
        bar.close()
    records = load_records(out, ids)
    _write_in_trial_order(path, records)
    summary = write_report(out, records, cfg, set_name, method_name(cfg), ids)
    _warn_errors(summary, out)
    return summary


def check_run_options(device: str, rerun: int) -> None:
    """``device`` is on this machine, ``rerun`` a count and its SDK installed: InputErrors
    before any work."""
    from spacedex.devices import resolve_device

    resolve_device(device)
    if rerun < 0:
        raise InputError(f"--rerun {rerun}: expected a number of trials >= 0")
    if rerun:
        from spacedex.evaluation.rerun_log import require_rerun

        require_rerun()


def _warn_errors(summary: dict[str, Any], out: Path) -> None:
    """Warn that some trials errored: they are in no rate, so the rate is of fewer trials than
    planned."""
    errors = summary.get("errors") or []
    if not errors:
        return
    down = sum(e.get("kind") == "backend_unavailable" for e in errors)
    why = f", {down} with the planner back-end unavailable" if down else ""
    log.warning(
        "%d of %d trials ERRORED%s; they count in no success rate (it is over the other %d); "
        "see %s; a rerun retries them",
        len(errors), summary["n_trials"], why, summary["overall"]["trials"], out / ERRORS_FILE,
    )  # fmt: skip
