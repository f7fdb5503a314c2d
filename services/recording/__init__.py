"""Recording and replay of the bus in MCAP, and the Foxglove views of the fleet (DESIGN §5,
docs/recording.md). I/O, not algorithms: nothing here is imported by :mod:`racing`."""
