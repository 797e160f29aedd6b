"""int2planner: the Int2Planner motion planner (AAAI 2025) and the tooling around it."""

__version__ = "0.1.0"
