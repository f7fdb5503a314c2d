"""Opponent perception and multi-object tracking (S2.5): LiDAR and radar point clouds in,
tracked opponents (``schemas.TrackedObject``) out. No transport: the service feeds it.

    from racing.perception import EgoPose, Perception, PerceptionSettings

    perception = Perception(PerceptionSettings(), track)
    perception.on_lidar(scan, EgoPose.from_state(ego_at_scan_time))
    perception.on_radar(scan, EgoPose.from_state(ego_at_scan_time))
    objects = perception.objects(t, EgoPose.from_state(ego_now))

Stages, each with its own settings: :mod:`.ground` (body frame, elevation-consistency
ground removal), :mod:`.clustering` (spherical-voxel connected components),
:mod:`.boxes` (merge, reject, oriented boxes), :mod:`.tracker` (EKF, gating, Hungarian,
lifecycle), :mod:`.pipeline` (the whole). Its scores on seeded simulator scenarios are
``limitrace bench perception`` (:mod:`benchmarks.perception`); choices and numbers:
``docs/perception.md``.
"""

from racing.perception.boxes import Box, BoxSettings, boxes_from_clusters, fit_box, merge_clusters
from racing.perception.clustering import (
    LIDAR_CLUSTERS,
    RADAR_CLUSTERS,
    ClusterSettings,
    cluster_points,
)
from racing.perception.ground import GroundModel, GroundSettings, remove_ground, sensor_to_body
from racing.perception.pipeline import (
    EgoPose,
    LidarFrame,
    Perception,
    PerceptionSettings,
    RadarFilterSettings,
    RadarFrame,
    TrackRegion,
)
from racing.perception.tracker import (
    LidarDetection,
    RadarDetection,
    Track,
    Tracker,
    TrackerSettings,
    associate,
    ekf_update,
    kinematic_model,
    lidar_model,
    predict,
    radar_model,
)

__all__ = [
    "LIDAR_CLUSTERS",
    "RADAR_CLUSTERS",
    "Box",
    "BoxSettings",
    "ClusterSettings",
    "EgoPose",
    "GroundModel",
    "GroundSettings",
    "LidarDetection",
    "LidarFrame",
    "Perception",
    "PerceptionSettings",
    "RadarDetection",
    "RadarFilterSettings",
    "RadarFrame",
    "Track",
    "TrackRegion",
    "Tracker",
    "TrackerSettings",
    "associate",
    "boxes_from_clusters",
    "cluster_points",
    "ekf_update",
    "fit_box",
    "kinematic_model",
    "lidar_model",
    "merge_clusters",
    "predict",
    "radar_model",
    "remove_ground",
    "sensor_to_body",
]
