"""FDS readers and the case model: pure Python and numpy, no Blender.

    from firesmoke_addon.fds import open_case
    case = open_case("room_fire_small.smv")
    frame = case.read(12.0)            # global regular grid, nearest frame
    frame.fields["temperature_k"]      # float32 [i, j, k] at cell centres
"""

from .case import FIELDS, SOURCE_PREFERENCE, FdsCase, Frame, Mesh, open_case
from .errors import FdsFormatError
from .grid import GridSpec

__all__ = ["FIELDS", "SOURCE_PREFERENCE", "FdsCase", "FdsFormatError", "Frame", "GridSpec", "Mesh", "open_case"]
