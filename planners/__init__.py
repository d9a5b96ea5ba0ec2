"""Planners that implement ``pa_compare.planning.interface.Planner``; each registers through the ``pa_compare.planners`` entry points."""
