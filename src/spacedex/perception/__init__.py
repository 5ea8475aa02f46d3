"""Tier-aware high-level planner: parallel multi-view VLM querying, view selection, dependency
graph and sub-tasks, box-prompted segmentation, mask tracking and the RGBM hand-off."""

from spacedex.perception.answers import BlockerAnswer, Box, ViewAnswer
from spacedex.perception.backends import (
    OpenAIChatVLM,
    SimGroundedVLM,
    VLMBackend,
    make_backend,
)
from spacedex.perception.config import MaskConfig, PlannerConfig
from spacedex.perception.errors import PlannerError
from spacedex.perception.graph import Dependency, DependencyGraph, build_graph
from spacedex.perception.masks import make_rgbm
from spacedex.perception.overlay import draw_overlay
from spacedex.perception.parsing import parse_reply
from spacedex.perception.plan import Plan, SubTask, TargetNotVisible
from spacedex.perception.planner import TierAwarePlanner
from spacedex.perception.querying import query_views
from spacedex.perception.scene_truth import BlockRelation, ObjectTruth, SceneTruth, ViewTruth
from spacedex.perception.segmentation import SamSegmenter, Segmenter, SimSegmenter, make_segmenter
from spacedex.perception.selection import select_view
from spacedex.perception.tracking import (
    MaskTracker,
    SamBoxPropagationTracker,
    SimMaskTracker,
    TargetMaskStream,
    make_tracker,
)

__all__ = [
    "BlockRelation", "BlockerAnswer", "Box", "Dependency", "DependencyGraph", "MaskConfig",
    "MaskTracker", "ObjectTruth", "OpenAIChatVLM", "Plan", "PlannerConfig", "PlannerError",
    "SamBoxPropagationTracker", "SamSegmenter", "SceneTruth", "Segmenter", "SimGroundedVLM",
    "SimMaskTracker", "SimSegmenter", "SubTask", "TargetMaskStream", "TargetNotVisible",
    "TierAwarePlanner", "VLMBackend", "ViewAnswer", "ViewTruth", "build_graph", "draw_overlay",
    "make_backend", "make_rgbm", "make_segmenter", "make_tracker", "parse_reply", "query_views",
    "select_view",
]  # fmt: skip
