"""mks: a multisensor kernel for 3-D perception on robots.

Data flows one way through the layers: sensors -> frames -> low-level representation (k-d tree, spatial
proximity graph) -> models (feature models, PPF, classifiers) -> task and outputs.
"""
from mks.errors import ConfigError, FormatError, InputError, MksError, SchemaError
from mks.frame import Frame, concatenate
from mks.schema import FieldSchema, Schema

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "FieldSchema",
    "FormatError",
    "Frame",
    "InputError",
    "MksError",
    "Schema",
    "SchemaError",
    "concatenate",
]
