"""Data and training commands: ``limitrace record`` (:mod:`.record`) and
``limitrace train world-model`` (:mod:`.world_model`)."""
