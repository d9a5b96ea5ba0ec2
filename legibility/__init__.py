"""The legibility baseline after McPherson & Sastry (IROS 2021): observer, objective, planner."""
