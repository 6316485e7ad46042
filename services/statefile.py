"""Small JSON state files that survive a killed writer (lsq's sync state, the aggregator's
snapshot): written atomically, so a reader finds the previous or the new file, never a torn one.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

#: the encoder of :func:`write_json_atomic` (compact, no NaN / Infinity); its ``encode`` is
#: the C encoder, several times faster than ``json.dump``'s chunked pure-Python one (same text)
COMPACT = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def write_json_atomic(path: str | os.PathLike, doc: Any) -> None:
    """Write ``doc`` as compact JSON to ``path`` atomically (:func:`write_text_atomic`)."""
    write_text_atomic(path, COMPACT.encode(doc))


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically: a temporary file in the same directory,
    flushed and fsynced, then renamed over ``path`` (``os.replace``)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
