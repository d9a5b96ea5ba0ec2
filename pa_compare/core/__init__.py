"""The core: types, KL divergences, validation, vehicle models and road geometry.

Nothing in the core imports numba, casadi, rerun or matplotlib (``tests/test_architecture.py``).
"""
