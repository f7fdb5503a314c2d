"""The world model (S4): physical-limit envelope; ego dynamics and interaction come later."""

from racing.world_model.envelope import Envelope, EnvelopeGrid, EnvelopeLimits

__all__ = ["Envelope", "EnvelopeGrid", "EnvelopeLimits"]
