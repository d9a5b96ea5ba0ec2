"""Compiled (numba) twins of core formulas, for the hot loops of planners and predictors.

Everything here has a numpy original in ``pa_compare.core`` that defines its meaning, and a test that
the two agree; the core itself stays free of numba, so it imports in milliseconds.
"""
