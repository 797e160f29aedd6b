"""Metrics: closed-loop (nuPlan's closed-loop score, :mod:`int2planner.metrics.closed_loop`)."""
