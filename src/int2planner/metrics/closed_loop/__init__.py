"""nuPlan's closed-loop metrics, computed in Python from oriented boxes and the map.

Each metric is a small module with one function of an :class:`EpisodeContext`;
:func:`score_episode` runs them all and combines them (DESIGN §5).
"""

from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.metrics.closed_loop.episode import EpisodeLog
from int2planner.metrics.closed_loop.score import (
    MULTIPLIERS,
    WEIGHTS,
    EpisodeScore,
    MetricName,
    combine,
    score_episode,
)

__all__ = [
    "MULTIPLIERS",
    "WEIGHTS",
    "EpisodeContext",
    "EpisodeLog",
    "EpisodeScore",
    "MetricName",
    "combine",
    "score_episode",
]
