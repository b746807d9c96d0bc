"""Sensor and localization parameters (thesis 4.2, 5.3.1): one home for every noise figure."""

from dataclasses import dataclass


@dataclass
class SensorsConfig:
    rgbd_width: int = 424  # px
    rgbd_height: int = 240  # px
    rgbd_fov_y_deg: float = 58.0  # D435 depth vertical FOV
    rgbd_range: list[float] | None = None  # [near, far] m, D435: 0.2-10 m
    mapping_rate_hz: float = 5.0  # depth images for the elevation map
    vo_rate_hz: float = 15.0  # colour + depth for the visual odometry


@dataclass
class LocalizationConfig:
    source: str = "tracking"  # truth | tracking | vo | vo_fused (thesis Table 6 picks tracking)
