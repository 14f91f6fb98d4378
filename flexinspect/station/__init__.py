"""Station interfaces (Lights, Stage, Camera), the light state, and the backends."""

from flexinspect.lightstate import LightState
from flexinspect.station.base import Camera, Lights, Stage, Station

__all__ = ["Camera", "LightState", "Lights", "Stage", "Station"]
