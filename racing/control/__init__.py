"""Controllers (S6). ``PurePursuit`` is the geometric baseline used by benchmarks and data
collection before the CiLQR and MPC controllers take over."""

from racing.control.cilqr import CiLQR, CiLQRSettings
from racing.control.dynamics import SingleTrackParams
from racing.control.pure_pursuit import PurePursuit, PurePursuitSettings

__all__ = ["CiLQR", "CiLQRSettings", "PurePursuit", "PurePursuitSettings", "SingleTrackParams"]
