"""The world-model server: the node on the bus (:mod:`.node`) and its HTTP API
(:mod:`.http`), both answering from one loaded bundle."""
