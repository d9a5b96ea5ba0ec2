"""One planner interface and one planner registry for every experiment family."""
