"""iag: grounding 3D object affordance from 2D interactions in images (IAG, ICCV 2023)."""

from iag.checkpoint import load_model, save_checkpoint
from iag.constants import AFFORDANCES, OBJECTS
from iag.errors import CheckpointError, DatasetError, FileFormatError, IagError, InputError, OutputError
from iag.inference import Grounder, Grounding, PreparedCloud, PreparedImage
from iag.model import IAG, IAGConfig, IAGOutput, PointEncoding

__version__ = "0.1.0"

__all__ = [
    "AFFORDANCES", "OBJECTS", "IAG", "IAGConfig", "IAGOutput", "PointEncoding",
    "Grounder", "Grounding", "PreparedCloud", "PreparedImage",
    "load_model", "save_checkpoint",
    "IagError", "InputError", "FileFormatError", "CheckpointError", "DatasetError", "OutputError",
]
