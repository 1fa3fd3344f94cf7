"""The built-in logical-sensor programs, one collection per module, published through ``mks.programs``.

- :mod:`mks.sensors.programs.builtins`: the kernel's own (pass-through, base frame, fusion, projection, edges,
  field selection);
- :mod:`mks.sensors.programs.wrappers`: the algorithms of the lower layers (normals, surfaces, clusters,
  classification, crops, voxels, table-top objects, segment features);
- :mod:`mks.sensors.programs.detect2d`: the MKS paper's 2-D image detectors.

``pyproject.toml`` declares each module's ``PROGRAMS`` as an entry point, as a plugin package would; this package
imports none of them. The names of the program registry are re-exported here for older imports
(``from mks.sensors.programs import Program, register``).
"""
from mks.config import build_settings
from mks.sensors.driver import FULL, Request
from mks.sensors.program_type import (
    EVERY_INPUT,
    Context,
    NoSettings,
    Program,
    ProgramSet,
    adds_fields,
    same_as_input,
)
from mks.sensors.registry import (
    PROGRAM_ENTRY_POINT_GROUP as ENTRY_POINT_GROUP,
    available,
    get,
    lookup,
    program,
    register,
    unregister,
)

__all__ = ["ENTRY_POINT_GROUP", "EVERY_INPUT", "FULL", "Context", "NoSettings", "Program", "ProgramSet", "Request",
           "adds_fields", "available", "build_settings", "get", "lookup", "program", "register", "same_as_input",
           "unregister"]
