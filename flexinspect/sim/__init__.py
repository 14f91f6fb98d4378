"""The physically based simulator of the station (Roh et al. 2002, section 3).

Modules, one job each:

- :mod:`~flexinspect.sim.scene` — the scene file: models, loading, checks, JSON Schema.
- :mod:`~flexinspect.sim.parts` — the part library (materials, families) as data.
- :mod:`~flexinspect.sim.geometry` — part geometry: height map, normals, materials.
- :mod:`~flexinspect.sim.optics` — eq. 1-10: LED emission, irradiance, reflection.
- :mod:`~flexinspect.sim.defocus` — height-dependent thin-lens defocus.
- :mod:`~flexinspect.sim.render` — basis images per source, cached per z, composed.
- :mod:`~flexinspect.sim.sensor` — gain, noise, quantisation, saturation.
- :mod:`~flexinspect.sim.truth` — ground truth of a scene for stacks and tests.
- :mod:`~flexinspect.sim.simulate` — rendering a scene into a stack.
- :mod:`~flexinspect.sim.hemisphere` — the paper's Fig. 4-5.
- :mod:`~flexinspect.sim.commands` — the ``flexinspect simulate`` click command.

The station backend built on it is :mod:`flexinspect.station.simulated`.
"""

from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import Scene, load_scene, parse_scene, scene_json_schema
from flexinspect.sim.sensor import Sensor
from flexinspect.sim.simulate import simulate_stack
from flexinspect.sim.truth import scene_truth

__all__ = [
    "Scene",
    "SceneRenderer",
    "Sensor",
    "load_scene",
    "parse_scene",
    "scene_json_schema",
    "scene_truth",
    "simulate_stack",
]
