"""JAX's persistent compilation cache, on by default in every experiment command (a warm start).

A second run of a command loads its compiled train chunks and policies from disk instead of
compiling them again; the sentence cache (``ltdt_jax.embedding_cache``) already does the same for the
embeddings. The folder is ``$JAX_COMPILATION_CACHE_DIR`` (or any ``jax_compilation_cache_dir``
set before) when there is one, else ``default_cache_dir() / "xla"`` (``$LTDT_CACHE_DIR/xla`` or
``~/.cache/ltdt_jax/xla``). Call ``setup`` before the first jit.

Damaged entries are dropped and written again once. JAX reads an entry (``<key>-cache``, the
compressed executable) and, when it cannot decompress or load it, only warns ("Error reading
persistent compilation cache entry for ...") and compiles: its writer skips a key whose file
exists, so the damaged file stays and every later run warns and compiles again. Here each entry
gets its SHA-256 beside it (``<key>-sha256``) when it is written, checked when it is read; an
entry that does not match is deleted before JAX sees it, so JAX compiles and writes it anew. An
entry without the digest (written before it, or by a process killed between the two writes) is
kept only if it decompresses, and then gets its digest. Measured on a toy rq1 run (one setting,
its 171 entries each with 64 bytes overwritten, a loaded 2-core machine): JAX alone warned 54
times and compiled again on each of two later runs (compile phase 37.7 s, 57.8 s); checked, the
first later run said it in one line and wrote them again (18.4 s), the next loaded every entry
(4.0 s). The digests of those 171 entries (1.2 MB) take about 1 ms to check.
"""
from __future__ import annotations

import hashlib
import os
import sys
import uuid
from pathlib import Path

import jax
from jax._src import compilation_cache as jax_cache  # get_file_cache: where JAX makes its file cache
from jax._src.compilation_cache_interface import CacheInterface

from ltdt_jax.embedding_cache import default_cache_dir
from ltdt_jax.errors import RunError, disk_full

DIGEST_SUFFIX = "-sha256"
_ENTRY_SUFFIXES = ("-cache", "-atime", DIGEST_SUFFIX)  # the first two are JAX's LRUCache files


class CheckedCache(CacheInterface):
    """JAX's file cache with every entry checked against the SHA-256 written beside it."""

    def __init__(self, base: CacheInterface):
        self._base = base
        self._path = base._path
        self.folder = Path(str(base._path))
        self.dropped: list[str] = []

    def _digest_file(self, key: str) -> Path:
        return self.folder / f"{key}{DIGEST_SUFFIX}"

    def get(self, key: str) -> bytes | None:
        value = self._base.get(key)
        if value is None:
            return None
        try:
            want = self._digest_file(key).read_text()
        except (OSError, UnicodeDecodeError):
            want = None
        got = hashlib.sha256(value).hexdigest()
        if want == got:
            return value
        if want is None and _decompresses(value):  # an entry from before the digests: keep it
            self._write_digest(key, got)
            return value
        self._drop(key)
        return None

    def put(self, key: str, value: bytes) -> None:
        if (self.folder / f"{key}-cache").exists():
            return  # JAX's cache keeps the first entry of a key; so does its digest
        self._base.put(key, value)
        self._write_digest(key, hashlib.sha256(value).hexdigest())

    def _write_digest(self, key: str, digest: str) -> None:
        tmp = self.folder / f".{key}{DIGEST_SUFFIX}.{uuid.uuid4().hex[:6]}.tmp"
        try:
            tmp.write_text(digest)
            os.replace(tmp, self._digest_file(key))
        except OSError:  # a cache that cannot be written is only slower (JAX's own writes warn)
            tmp.unlink(missing_ok=True)

    def _drop(self, key: str) -> None:
        for suffix in _ENTRY_SUFFIXES:
            (self.folder / f"{key}{suffix}").unlink(missing_ok=True)
        if not self.dropped:
            print(f"the XLA compile cache {self.folder} holds damaged entries (the first: {key}-cache, which does "
                  "not match its SHA-256): each is deleted, compiled and written again once", file=sys.stderr,
                  flush=True)
        self.dropped.append(key)


def _decompresses(value: bytes) -> bool:
    try:
        jax_cache.decompress_executable(value)
    except Exception:  # noqa: BLE001 - zlib.error, zstd's errors: any failure is a damaged entry
        return False
    return True


def _checked_file_cache(path: str):
    made = _jax_file_cache(path)
    if made is None:
        return None
    cache, where = made
    return CheckedCache(cache), where


_jax_file_cache = jax_cache.get_file_cache


def setup(enabled: bool = True, path: str | None = None) -> Path | None:
    """Turn the persistent compilation cache on (in ``path``, else as above) or off; returns its
    folder, or None when off. Every compilation is cached, however short: JAX's defaults skip
    compiles under a second, which on CPU is most of ours."""
    from jax.experimental.compilation_cache import compilation_cache

    jax_cache.get_file_cache = _checked_file_cache  # the caches JAX makes from now on are checked
    before = (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir)
    folder = None
    if enabled:
        folder = Path(path or jax.config.jax_compilation_cache_dir or default_cache_dir() / "xla").expanduser()
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            if disk_full(err) is not None:
                raise
            raise RunError(f"the XLA compile cache folder {folder} cannot be created ({err.strerror or err}): set "
                           "LTDT_CACHE_DIR (or JAX_COMPILATION_CACHE_DIR) to a folder you can write to, or pass "
                           "--no-compile-cache") from None
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_enable_compilation_cache", bool(enabled))
    unchecked = jax_cache._cache is not None and not isinstance(jax_cache._cache, CheckedCache)
    if (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir) != before or unchecked:
        # JAX decides once per process whether (and where) it caches: a change in a process that
        # compiled already (tests run several commands in one) takes effect only after a reset.
        compilation_cache.reset_cache()
    return folder
