"""Files written whole or not at all: under a temporary name beside the final one, then
renamed over it (`os.replace`, atomic within one filesystem). A reader never sees a
half-written file, and a crash, a Ctrl-C or a full disk mid-write leaves the file that
was there before - never a truncated one under the final name.

    write_replacing(out, lambda tmp: save_npz(tmp, arrays))
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np


def write_replacing(path: os.PathLike | str, write: Callable[[Path], Any], *, keep_suffix: bool = True) -> Any:
    """write(tmp), then rename tmp over `path`; returns what write returned. The temporary
    file is removed whatever happens.

    keep_suffix : the temporary name ends in path's suffix, for writers that pick a format
                  by it (or append one: np.savez adds .npz to a name without it); False
                  ends it in ".tmp", for directories that list their files by suffix.
    """
    path = Path(path)
    stem, suffix = (path.stem, path.suffix) if keep_suffix else (path.name, "")
    tmp = path.with_name(f".{stem}.{uuid.uuid4().hex[:12]}.tmp{suffix}")
    try:
        result = write(tmp)
        os.replace(tmp, path)
        return result
    finally:
        tmp.unlink(missing_ok=True)


def save_npz(path: os.PathLike | str, arrays: Mapping[str, Any]) -> None:
    """np.savez of `arrays` into exactly `path`: through a file object, since np.savez given
    a name appends .npz to one without it (a temporary name, "maps.NPZ")."""
    with open(path, "wb") as f:
        np.savez(f, **arrays)
