"""Scenario files (TOML) -> frozen, validated configuration objects."""

from simtest.scenario.loader import (
    CubeMode,
    FramesConfig,
    ObjectConfig,
    RadarMount,
    Scenario,
    ScenarioWarning,
    Shape,
    SolverConfig,
    StoreConfig,
    load_scene,
)
from simtest.scenario.rig import ActorConfig, CameraConfig, ImuConfig, MotionConfig, MotionKind, TrafficConfig

__all__ = ["ActorConfig", "CameraConfig", "CubeMode", "ImuConfig", "MotionConfig", "MotionKind", "TrafficConfig",
           "FramesConfig", "ObjectConfig", "RadarMount", "Scenario", "ScenarioWarning", "Shape",
           "SolverConfig", "StoreConfig", "load_scene"]
