"""limitrace's services: everything that runs on the bus, by role (docs/architecture.md).

- :mod:`services.nodes`: one module per fleet process (settings, Node, ``main``);
- :mod:`services.runtime`: nodes, the LocalBus and Zenoh buses, settings → argparse, the
  ``LIMITRACE_*`` environment, the circuit as services get it;
- :mod:`services.fleet`: running a fleet: compose parsing, the launcher, hot swap, observation;
- :mod:`services.harness`: the LocalBus stack, probes and recorders, process fleets from
  compose, the headless browser; shared by tests, benchmarks, recording and training;
- :mod:`services.train`: ``limitrace record`` and ``limitrace train …``;
- :mod:`services.cli`: the ``limitrace`` command line.

The algorithms live in :mod:`racing`; a module here is a thin shell around them.
"""
