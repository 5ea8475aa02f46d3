"""Evaluation: fixed paired trial sets, the agent on the simulator, metrics, reports, plots.

CLI entry points: ``spacedex.evaluation.cli:main`` (``spacedex eval``) and
``spacedex.evaluation.compare:main`` (``spacedex compare``; also ``cli.compare_main``) and
``spacedex.evaluation.ablate:main`` (``spacedex ablate``; also ``ablate.ablate_main``).
"""

from spacedex.evaluation.compare import compare_runs, run_ablation, write_comparison
from spacedex.evaluation.config import EvalConfig
from spacedex.evaluation.failures import FAILURE_CLASSES, classify
from spacedex.evaluation.metrics import (
    mcnemar_exact,
    paired_bootstrap,
    paired_test,
    wilson_interval,
)
from spacedex.evaluation.runner import evaluate, load_records
from spacedex.evaluation.seeds import SEED_SETS, TrialSpec, resolve_trials, trial_spec

__all__ = [
    "FAILURE_CLASSES", "SEED_SETS", "EvalConfig", "TrialSpec", "classify", "compare_runs",
    "evaluate", "load_records", "mcnemar_exact", "paired_bootstrap", "paired_test",
    "resolve_trials", "run_ablation", "trial_spec", "wilson_interval", "write_comparison",
]  # fmt: skip
