"""The tier-aware high-level planner (paper Sec. III-C).

Every head camera is asked in parallel where the target is, how confident it is and what blocks
it; the most confident view above the threshold becomes the primary view v*; the blockers form
a dependency graph whose topological order gives the sub-tasks: remove each blocker, then grasp.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from spacedex.errors import InputError
from spacedex.perception.answers import Box, ViewAnswer
from spacedex.perception.backends import VLMBackend, make_backend
from spacedex.perception.config import PlannerConfig
from spacedex.perception.errors import PlannerError
from spacedex.perception.graph import DependencyGraph, build_graph
from spacedex.perception.imaging import check_rgb
from spacedex.perception.names import NameNotFound, resolve_name
from spacedex.perception.plan import Plan, SubTask, TargetNotVisible
from spacedex.perception.querying import query_views
from spacedex.perception.scene_truth import SceneTruth
from spacedex.perception.selection import describe, select_view

Canonical = Callable[[str, str], str]


def _canonicalizer(names: Sequence[str] | None) -> Canonical:
    """Map a model-written name to a scene name, or (no names known) just normalise spacing/case."""
    cache: dict[str, str] = {}

    def canonical(name: str, where: str) -> str:
        if name in cache:
            return cache[name]
        if not names:
            out = " ".join(name.lower().split())
        else:
            try:
                out = resolve_name(name, names)
            except NameNotFound as e:
                raise PlannerError(
                    f"{where} named {name!r}, which is no known scene object: {e}"
                ) from e
        cache[name] = out
        return out

    return canonical


class TierAwarePlanner:
    """``TierAwarePlanner(cfg).plan(instruction, images, scene_truth) -> Plan | TargetNotVisible``."""

    def __init__(self, cfg: PlannerConfig | None = None, backend: VLMBackend | None = None) -> None:
        self.cfg = cfg if cfg is not None else PlannerConfig()
        self.backend = backend if backend is not None else make_backend(self.cfg)

    def reseed(self, seed: int) -> None:
        """Reseed a stochastic back-end (the sim's confidence noise) for a reproducible episode."""
        if hasattr(self.backend, "reseed"):
            self.backend.reseed(seed)

    def plan(
        self,
        instruction: str,
        images: Mapping[str, np.ndarray],
        scene_truth: SceneTruth | None = None,
        scene_objects: Sequence[str] | None = None,
    ) -> Plan | TargetNotVisible:
        t0 = time.perf_counter()
        cfg = self.cfg
        if not isinstance(instruction, str) or not instruction.strip():
            raise InputError(f"instruction={instruction!r} must be a non-empty string")
        missing = [v for v in cfg.views if v not in images]
        if missing:
            raise InputError(
                f"images lack view(s) {missing}; got {sorted(images)}, need {list(cfg.views)}"
            )
        images = {v: check_rgb(f"images[{v!r}]", images[v]) for v in cfg.views}
        if hasattr(self.backend, "set_scene"):
            if scene_truth is None:
                raise InputError(f"the {self.backend.name!r} back-end needs scene_truth")
            self.backend.set_scene(scene_truth)
        names = (
            list(scene_objects)
            if scene_objects
            else (list(scene_truth.names) if scene_truth else None)
        )

        answers = self._ask(images, instruction, names)
        times = {v: a.elapsed_s for v, a in answers.items()}
        view = select_view(answers, cfg.confidence_threshold, cfg.views)
        if view is None:
            return TargetNotVisible(
                instruction=instruction,
                threshold=cfg.confidence_threshold,
                answers=answers,
                view_times_s=times,
                total_s=time.perf_counter() - t0,
                reason=f"no view saw the target with confidence > {cfg.confidence_threshold:g}: "
                f"{describe(answers)}",
            )
        chosen = answers[view]
        canonical = _canonicalizer(names)
        target = canonical(chosen.target or "", f"view {view!r}")
        graph, located, followups = self._resolve_blockers(
            target, view, answers, images, names, canonical
        )
        subtasks = [
            SubTask(
                kind="remove",
                object=b,
                view=located[b][0],
                box=located[b][1],
                unblocks=graph.blocks(b),
                instruction=f"remove the {b} and place it aside",
            )
            for b in graph.order()
            if b != target
        ]
        subtasks.append(SubTask("grasp", target, view, chosen.box, (), instruction))  # type: ignore[arg-type]
        return Plan(
            instruction=instruction,
            target=target,
            view=view,
            box=chosen.box,  # type: ignore[arg-type]
            confidence=chosen.confidence,  # type: ignore[arg-type]
            layer=chosen.layer,
            answers=answers,
            graph=graph,
            subtasks=tuple(subtasks),
            view_times_s=times,
            total_s=time.perf_counter() - t0,
            blocker_answers=followups,
        )

    def _ask(
        self, images: Mapping[str, np.ndarray], instruction: str, names: Sequence[str] | None
    ) -> dict[str, ViewAnswer]:
        c = self.cfg
        return query_views(
            self.backend, images, instruction, c.views, c.timeout_s, c.max_retries,
            c.retry_on_parse_failure, names,
        )  # fmt: skip

    def _sources(self, answers: Mapping[str, ViewAnswer], view: str) -> list[ViewAnswer]:
        if self.cfg.relations_from == "chosen":
            return [answers[view]]
        return [a for a in answers.values() if a.ok]

    def _resolve_blockers(
        self,
        target: str,
        view: str,
        answers: Mapping[str, ViewAnswer],
        images: Mapping[str, np.ndarray],
        names: Sequence[str] | None,
        canonical: Canonical,
    ) -> tuple[DependencyGraph, dict[str, tuple[str, Box]], dict[str, dict[str, ViewAnswer]]]:
        """Graph plus a (view, box) for every blocker, querying again for blockers with no box."""
        reports = [(target, a) for a in self._sources(answers, view)]
        followups: dict[str, dict[str, ViewAnswer]] = {}
        located: dict[str, tuple[str, Box]] = {}
        for depth in range(self.cfg.max_blocker_depth + 1):
            graph = build_graph(target, reports, canonical)
            graph.order()  # a cycle is reported before any more querying
            for b in graph.blockers:
                if b not in located and (hit := self._box_in_reports(b, reports, view, canonical)):
                    located[b] = hit
            todo = [b for b in graph.blockers if b not in located]
            if not todo:
                return graph, located, followups
            if not self.cfg.locate_blockers or depth == self.cfg.max_blocker_depth:
                b = todo[0]
                raise PlannerError(
                    f"blocker {b!r} (in the way of {list(graph.blocks(b))}) was reported but no "
                    f"view located it{self._followup_note(followups.get(b))}; cannot plan its "
                    "removal"
                )
            for b in todo:
                if b in followups:
                    raise PlannerError(
                        f"blocker {b!r} (in the way of {list(graph.blocks(b))}) could not be "
                        f"located{self._followup_note(followups[b])}; cannot plan its removal"
                    )
                fa = self._ask(images, f"pick up the {b}", names)
                followups[b] = fa
                best = select_view(fa, self.cfg.confidence_threshold, self.cfg.views)
                if best is not None:
                    located[b] = (best, fa[best].box)  # type: ignore[assignment]
                    reports += [(b, a) for a in self._sources(fa, best)]
        raise AssertionError("unreachable")

    @staticmethod
    def _followup_note(fa: Mapping[str, ViewAnswer] | None) -> str:
        return f" (asked for it directly: {describe(fa)})" if fa else ""

    def _box_in_reports(
        self, name: str, reports: list[tuple[str, ViewAnswer]], view: str, canonical: Canonical
    ) -> tuple[str, Box] | None:
        # Prefer the primary view's box, then the other views in config order.
        rank = {v: i for i, v in enumerate(self.cfg.views)}
        ordered = sorted(reports, key=lambda r: (r[1].view != view, rank.get(r[1].view, 99)))
        for _, a in ordered:
            for b in a.blockers:
                if b.box is not None and canonical(b.name, f"view {a.view!r}") == name:
                    return a.view, b.box
        return None
