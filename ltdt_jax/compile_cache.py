"""JAX's persistent compilation cache, on by default in every experiment command (a warm start).

A second run of a command loads its compiled train chunks and policies from disk instead of
compiling them again; the sentence cache (``ltdt_jax.embedding``) already does the same for the
embeddings. The folder is ``$JAX_COMPILATION_CACHE_DIR`` (or any ``jax_compilation_cache_dir``
set before) when there is one, else ``default_cache_dir() / "xla"`` (``$LTDT_CACHE_DIR/xla`` or
``~/.cache/ltdt_jax/xla``). Call ``setup`` before the first jit.
"""
from __future__ import annotations

from pathlib import Path

import jax

from ltdt_jax.embedding import default_cache_dir


def setup(enabled: bool = True, path: str | None = None) -> Path | None:
    """Turn the persistent compilation cache on (in ``path``, else as above) or off; returns its
    folder, or None when off. Every compilation is cached, however short: JAX's defaults skip
    compiles under a second, which on CPU is most of ours."""
    from jax.experimental.compilation_cache import compilation_cache

    before = (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir)
    folder = None
    if enabled:
        folder = Path(path or jax.config.jax_compilation_cache_dir or default_cache_dir() / "xla").expanduser()
        folder.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_enable_compilation_cache", bool(enabled))
    if (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir) != before:
        # JAX decides once per process whether (and where) it caches: a change in a process that
        # compiled already (tests run several commands in one) takes effect only after a reset.
        compilation_cache.reset_cache()
    return folder
