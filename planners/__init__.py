"""Planners that implement ``pa_compare.planning.Planner``; each registers through the ``pa_compare.planners`` entry points."""
