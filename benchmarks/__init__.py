"""limitrace's benchmarks: ``limitrace bench NAME`` runs ``benchmarks.NAME`` (also
``python -m benchmarks.NAME``).

Each module has ``add_arguments(parser)`` and ``main(args) -> int``, imports its stack
only in ``main``, prints a table, writes a flat JSON of metric → number with ``--json``
(units in the keys) and its section of a docs page with ``--doc`` (:mod:`.report`).
Numbers in docs/ come from here, never from timed tests.
"""
