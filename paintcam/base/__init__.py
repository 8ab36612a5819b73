"""The ground floor: what every stage may use, and nothing that knows of any stage.

- :mod:`~paintcam.base.errors`: the typed errors. The core raises them with a message that names the input
  and what is wrong; the CLI turns one into a single line and a non-zero exit (``exit_code``).
- :mod:`~paintcam.base.resources`: where the data folders shipped with paintcam (``calibration/``,
  ``postprocessors/``, ``samples/``) are, in a source checkout or an installed wheel.
- :mod:`~paintcam.base.files`: atomic writes (temp file in the same folder, fsync, rename): a reader sees
  the old file or the new one, never half of one. Every file paintcam writes goes through them.
- :mod:`~paintcam.base.images`: the one checked decoder of the user's pictures (header size against the
  decoder's limits and the memory, EXIF orientation, no NaN or infinite pixels): :func:`read_image`.
- :mod:`~paintcam.base.clusters`: a Dask cluster to run work on, the user's (``--scheduler``) or a local one of
  process workers: :func:`open_cluster`.
- :mod:`~paintcam.base.checks`: checks of values read from TOML files (finite, typed, sized, in range), each
  failure one line naming the file and the key.
"""

from __future__ import annotations

from .checks import check_number, check_numbers, check_table, check_text, check_unknown
from .clusters import WORKER_ENVIRON, cluster_figures, core_share, open_cluster, pool_worker, submit
from .errors import InputError, PaintcamError, ProfileError, ResourceError
from .files import (
    atomic_write_bytes,
    die_with_parent,
    replace_folder,
    sweep_temporaries,
    temp_folder_for,
    write_figure,
    write_folder,
    write_json,
    write_npz,
    write_png,
)
from .images import (
    ORIENTATIONS,
    ImageHeader,
    Picture,
    available_memory_bytes,
    check_image_file,
    decode_image,
    image_header,
    read_image,
)
from .resources import data_dir

__all__ = ["ORIENTATIONS", "WORKER_ENVIRON", "ImageHeader", "InputError", "PaintcamError", "Picture", "ProfileError", "ResourceError",
           "atomic_write_bytes", "available_memory_bytes", "check_image_file", "check_number", "check_numbers",
           "check_table", "check_text", "check_unknown", "cluster_figures", "core_share", "data_dir", "decode_image", "die_with_parent",
           "image_header", "open_cluster", "pool_worker", "read_image", "submit", "replace_folder", "sweep_temporaries", "temp_folder_for", "write_figure",
           "write_folder", "write_json", "write_npz", "write_png"]
