"""Station interfaces (Lights, Stage, Camera), the light state, and the backends."""

from flexinspect.station.base import Camera, Lights, Stage, Station
from flexinspect.station.lightstate import LightState

__all__ = ["Camera", "LightState", "Lights", "Stage", "Station"]
