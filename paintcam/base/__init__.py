"""The ground floor: what every stage may use, and nothing that knows of any stage.

- :mod:`~paintcam.base.errors`: the typed errors. The core raises them with a message that names the input
  and what is wrong; the CLI turns one into a single line and a non-zero exit (``exit_code``).
- :mod:`~paintcam.base.resources`: where the data folders shipped with paintcam (``calibration/``,
  ``postprocessors/``, ``samples/``) are, in a source checkout or an installed wheel.
- :mod:`~paintcam.base.files`: atomic writes (temp file in the same folder, fsync, rename): a reader sees
  the old file or the new one, never half of one. Every file paintcam writes goes through them.
"""

from __future__ import annotations

from .errors import InputError, PaintcamError, ProfileError, ResourceError
from .files import atomic_write_bytes, replace_folder, write_figure, write_json, write_npz, write_png
from .resources import data_dir

__all__ = ["InputError", "PaintcamError", "ProfileError", "ResourceError", "atomic_write_bytes", "data_dir",
           "replace_folder", "write_figure", "write_json", "write_npz", "write_png"]
