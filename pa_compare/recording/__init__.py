"""Recording: the Rerun stream every recorder writes through, drawing helpers, and figure saving.

The family recorders (``pa_compare.families.*.recorder``) build on ``stream`` and ``drawing``; rerun
is imported only in this package and in those recorders, matplotlib only in ``figures`` and the
family ``figure`` modules (``tests/test_architecture.py``).
"""
