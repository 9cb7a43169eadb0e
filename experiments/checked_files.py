"""Atomic writes, JSON files with a checksum, and the content digests that key every stage."""
from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping

from ltdt_jax.data import json_default


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:6]}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        err.filename = err.filename or str(path)  # a failed write() names no file
        raise


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=1, default=json_default))


def write_checked_json(path: Path, obj: Mapping) -> None:
    """``write_json`` with a checksum of the content, which ``read_checked_json`` verifies."""
    write_json(path, {**obj, "checksum": digest(obj)})


def read_checked_json(path: Path, log: Callable[[str], None] | None = None) -> dict | None:
    """The content of a ``write_checked_json`` file; None when there is none, or when it is damaged
    (truncated, edited, or older than its checksum), which is logged with the file's name, so the
    caller computes it again."""
    if not path.is_file():
        return None
    try:
        obj = json.loads(path.read_text())
        checksum = obj.pop("checksum")
        intact = checksum == digest(obj)
    except (OSError, ValueError, KeyError, AttributeError, TypeError) as err:
        intact, checksum = False, f"{type(err).__name__}"
    if not intact:
        if log is not None:
            log(f"{path} is damaged (it does not match its checksum: {checksum}); computing it again")
        return None
    return obj


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=json_default).encode()).hexdigest()[:12]


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]
