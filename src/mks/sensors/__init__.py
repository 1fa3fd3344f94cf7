"""The multisensor kernel: physical and logical sensors, the specification, fusion and tasks.

>>> from mks.sensors import Kernel
>>> with Kernel.load("robot.toml") as kernel:          # a frozen spec; fresh drivers, closed on exit  # doctest: +SKIP
...     frame = kernel.acquire("head_cloud")           # pull a frame lazily
...     kernel.set_operational("laser", False)         # the next frame comes from an alternate
...     result = kernel.run_task("find_toolbox")       # matches, events, points per pass

The package is laid out by concern, lowest first: :mod:`~mks.sensors.driver` (what a driver is asked and is),
:mod:`~mks.sensors.program_type` (what a program is), :mod:`~mks.sensors.cache`, :mod:`~mks.sensors.registry`
(drivers and programs from the entry-point groups ``mks.drivers`` and ``mks.programs``),
:mod:`~mks.sensors.drivers` and :mod:`~mks.sensors.programs` (the built-ins, found through those entry points),
the runtime sensors (:mod:`~mks.sensors.physical`, :mod:`~mks.sensors.logical`), then
:mod:`~mks.sensors.spec` and, on top, :mod:`~mks.sensors.kernel` and :mod:`~mks.sensors.task`.
See ``docs/kernel.md``.
"""
from mks.sensors.cache import Cache
from mks.sensors.driver import Acquisition, Driver, DriverType, EndOfStream, Request
from mks.sensors.kernel import Event, Kernel, SensorUnavailable
from mks.sensors.logical import Alternate, LogicalSensor
from mks.sensors.physical import PhysicalSensor
from mks.sensors.program_type import Context, Program, ProgramSet
from mks.sensors.registry import make_driver, program, register, register_driver
from mks.sensors.spec import LogicalSpec, PhysicalSpec, Spec, example_path, examples, load_spec, parse_spec
from mks.sensors.task import TaskResult, run_task

__all__ = [
    "Acquisition", "Alternate", "Cache", "Context", "Driver", "DriverType", "EndOfStream", "Event", "Kernel",
    "LogicalSensor", "LogicalSpec", "PhysicalSensor", "PhysicalSpec", "Program", "ProgramSet", "Request",
    "SensorUnavailable", "Spec", "TaskResult", "example_path", "examples", "load_spec", "make_driver",
    "parse_spec", "program", "register", "register_driver", "run_task",
]
