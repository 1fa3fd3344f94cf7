"""The built-in drivers, one module each, published through the entry-point group ``mks.drivers``.

Each module exports ``DRIVER``, a :class:`~mks.sensors.driver.DriverType`; ``pyproject.toml`` names it, as a
plugin package would. This package imports none of them: the registry loads a driver's module the first time a
spec names it.
"""
