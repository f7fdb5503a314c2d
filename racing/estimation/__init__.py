"""Ego-state estimation (S2.1–S2.4): an error-state EKF over IMU propagation with
delayed, robust, square-root updates, and the localizer that feeds it sensor messages.

    from racing.estimation import Localizer, LocalizerSettings

    localizer = Localizer(LocalizerSettings())

Frames and units: docs/conventions.md; design and results: docs/localization.md.
"""

from __future__ import annotations

from racing.estimation.eskf import ChannelReport, Eskf, EskfSettings, Node, huber_weight, propagate
from racing.estimation.factor import Covariance, FullCovariance, SqrtCovariance, qr_r
from racing.estimation.localizer import Localizer, LocalizerSettings
from racing.estimation.measurements import N_ERR, Kind, Measurement, NavState, predict, residual

__all__ = [
    "N_ERR",
    "ChannelReport",
    "Covariance",
    "Eskf",
    "EskfSettings",
    "FullCovariance",
    "Kind",
    "Localizer",
    "LocalizerSettings",
    "Measurement",
    "NavState",
    "Node",
    "SqrtCovariance",
    "huber_weight",
    "predict",
    "propagate",
    "qr_r",
    "residual",
]
