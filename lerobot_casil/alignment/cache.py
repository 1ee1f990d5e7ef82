"""The on-disk alignment cache: one JSON file per (data, priors, aligner settings), written atomically.

The key hashes the numeric columns of every episode, its task, the priors and the aligner's settings, so a
second run on the same data reuses the result and any change to the data or the priors recomputes it. The
folder is ``$CASIL_CACHE_DIR`` or ``~/.cache/lerobot_casil/alignment``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from pathlib import Path

import numpy as np

from .result import Alignment

logger = logging.getLogger(__name__)
CACHE_VERSION = 10  # bump when an aligner's output changes for the same input


def cache_dir() -> Path:
    return Path(os.environ.get("CASIL_CACHE_DIR", Path.home() / ".cache" / "lerobot_casil" / "alignment"))


def cache_key(episodes: dict[int, dict], task_names: dict[int, str], task_priors: dict, settings: dict) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"v": CACHE_VERSION, **settings, "priors": task_priors}, sort_keys=True).encode())
    for ep in sorted(episodes):
        h.update(f"{ep}:{task_names[episodes[ep]['task_index']]}".encode())
        h.update(np.ascontiguousarray(episodes[ep]["frames"]).tobytes())
    return h.hexdigest()[:32]


def read_cached(key: str) -> Alignment | None:
    """The cached alignment under `key`, or None (absent or unreadable: then it is recomputed)."""
    path = cache_dir() / f"{key}.json"
    if not path.is_file():
        return None
    try:
        result = Alignment.from_json(json.loads(path.read_text()))
    except (ValueError, KeyError, json.JSONDecodeError):
        logger.warning(f"Ignoring unreadable alignment cache {path}; recomputing.")
        return None
    logger.info(f"Loaded cached alignment {path}")
    return result


def write_cached(key: str, alignment: Alignment) -> Path:
    path = cache_dir() / f"{key}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    # A name of its own per writer (process and thread), so two trainings sharing the cache never write into
    # each other's file; the last rename wins and both wrote the same result for the same key.
    tmp = path.with_suffix(f".tmp{os.getpid()}-{threading.get_ident()}")
    tmp.write_text(json.dumps({"version": CACHE_VERSION, **alignment.to_json()}))
    os.replace(tmp, path)  # atomic: a reader never sees a half-written cache file
    return path
