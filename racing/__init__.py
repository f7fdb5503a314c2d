"""The agent's algorithms, with no transport, web or scene library (docs/architecture.md).

Packages, lowest first: :mod:`racing.geometry` (angle wrap, arc lengths), :mod:`racing.track`
(circuits, Frenet frame), :mod:`racing.vehicle` (the car: parameters, tires, single-track
model, g-g-v envelope), then :mod:`racing.sim` (the simulator), :mod:`racing.estimation`
(localization, S2.1–S2.4), :mod:`racing.perception` (S2.5), :mod:`racing.world_model` (S4),
:mod:`racing.planning` (S5), :mod:`racing.control` (S6) and :mod:`racing.safety` (S9).
Import from a package's surface (its ``__all__``); ``make lint`` checks the order.
"""
