"""Controllers (S6). ``PurePursuit`` is the geometric baseline used by benchmarks and data
collection before the CiLQR and MPC controllers take over."""

from racing.control.pure_pursuit import PurePursuit, PurePursuitSettings

__all__ = ["PurePursuit", "PurePursuitSettings"]
