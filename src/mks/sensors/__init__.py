"""The multisensor kernel: physical and logical sensors, the specification, fusion and tasks.

>>> from mks.sensors import Kernel
>>> kernel = Kernel.load("robot.toml")              # validate the spec into a sensor graph   # doctest: +SKIP
>>> frame = kernel.acquire("head_cloud")            # pull a frame lazily                      # doctest: +SKIP
>>> kernel.set_operational("laser", False)          # the next frame comes from an alternate   # doctest: +SKIP
>>> result = kernel.run_task("find_toolbox")        # matches, events, points per pass         # doctest: +SKIP

See ``docs/kernel.md``.
"""
from mks.sensors.kernel import Event, Kernel, SensorUnavailable
from mks.sensors.logical import Alternate, LogicalSensor
from mks.sensors.physical import Acquisition, Driver, DriverType, PhysicalSensor, make_driver, register_driver
from mks.sensors.programs import Context, Program, Request, program, register
from mks.sensors.spec import Spec, example_path, examples, load_spec, parse_spec
from mks.sensors.task import TaskResult, run_task

__all__ = [
    "Acquisition", "Alternate", "Context", "Driver", "DriverType", "Event", "Kernel", "LogicalSensor",
    "PhysicalSensor", "Program", "Request", "SensorUnavailable", "Spec", "TaskResult", "example_path", "examples",
    "load_spec", "make_driver", "parse_spec", "program", "register", "register_driver", "run_task",
]
