"""The evaluation protocol shared by every controller."""

from symctl.evaluation.protocol import (
    CASES,
    PROTOCOLS,
    SEEDS,
    EvaluationCase,
    EvaluationResult,
    WindowStats,
    evaluate,
    evaluation_task,
)

__all__ = [
    "CASES",
    "PROTOCOLS",
    "SEEDS",
    "EvaluationCase",
    "EvaluationResult",
    "WindowStats",
    "evaluate",
    "evaluation_task",
]
