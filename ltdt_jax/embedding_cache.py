"""The on-disk embedding cache: one SQLite file of checked sentence vectors, shared by every process.

The cache is keyed by (model id, sentence text) and shared by all runs and processes on the
machine (WAL, a busy timeout, write transactions that take the lock up front), so the second
embedding of a sentence is free; ``ltdt_jax.embedding.SentenceEncoder`` reads and fills it.

Every row carries a checksum of the vector together with the sentence and the model id
(``row_checksum``), checked on read: a damaged row (SQLite's own integrity check cannot see a
changed vector) is reported to the encoder, which embeds it again and rewrites it. Rows of a
cache written before the checksums (the table ``embeddings``) are not trusted: ``legacy`` hands
them to the encoder to verify, and ``put`` moves each verified row to the checked table.

``open_sqlite`` and ``default_cache_dir`` serve the project's other caches too (LLM replies,
compiled programs).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import sqlite3
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ltdt_jax.errors import RunError

_SQL_CHUNK = 500  # sentences per SELECT ... IN (...); well under SQLite's variable limit


def default_cache_dir() -> Path:
    """``$LTDT_CACHE_DIR``, else ``~/.cache/ltdt_jax``: where the project keeps its caches."""
    env = os.environ.get("LTDT_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "ltdt_jax"


def open_sqlite(path: str | os.PathLike) -> sqlite3.Connection:
    """A connection to a cache database that several processes may write at once.

    WAL lets readers run beside one writer; the busy timeout makes a second writer wait for the
    lock instead of failing. ``":memory:"`` gives a private in-memory database (no disk cache).
    """
    path = str(path)
    if path != ":memory:":
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    # isolation_level=None: we open write transactions ourselves with BEGIN IMMEDIATE, which takes
    # the write lock up front (a deferred transaction that upgrades later can deadlock).
    conn = sqlite3.connect(path, timeout=60.0, isolation_level=None, check_same_thread=False)
    conn.execute("PRAGMA busy_timeout = 60000")
    if path != ":memory:":
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute("PRAGMA synchronous = NORMAL")
    return conn


def row_checksum(model_id: str, text: str, blob: bytes) -> str:
    """The checksum a cache row carries: of the vector's bytes with its sentence and model id, so
    a vector moved to another sentence is refused as well as a changed one."""
    digest = hashlib.blake2b(digest_size=16)
    for part in (model_id.encode("utf-8", "surrogatepass"), text.encode("utf-8", "surrogatepass")):
        digest.update(len(part).to_bytes(8, "little") + part)
    digest.update(blob)
    return digest.hexdigest()


class EmbeddingCacheError(RunError):
    """The embedding cache file cannot be read or written; the message names it and the fix."""


class EmbeddingCache:
    """On-disk map (model id, sentence) -> float32 vector, safe for concurrent processes.

    Rows live in the table ``vectors`` with their ``row_checksum``; ``embeddings``, the table of
    caches written before the checksums, is only read for rows still to be verified (``legacy``).
    A connection is opened lazily and reopened after a ``fork`` (SQLite connections must not be
    shared across processes). Every SQLite failure becomes one ``EmbeddingCacheError`` naming the
    file and the fix.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)
        self._conn: sqlite3.Connection | None = None
        self._pid = -1
        self._has_legacy = False

    @property
    def conn(self) -> sqlite3.Connection:
        if self._conn is None or self._pid != os.getpid():
            with self.errors():
                conn = open_sqlite(self.path)
                conn.execute(
                    "CREATE TABLE IF NOT EXISTS vectors (model_id TEXT NOT NULL, text TEXT NOT NULL,"
                    " vector BLOB NOT NULL, checksum TEXT NOT NULL, PRIMARY KEY (model_id, text)) WITHOUT ROWID"
                )
                conn.execute(
                    "CREATE TABLE IF NOT EXISTS models (model_id TEXT PRIMARY KEY, dim INTEGER NOT NULL)"
                )
                self._has_legacy = conn.execute(
                    "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'embeddings'").fetchone() is not None
            self._conn, self._pid = conn, os.getpid()
        return self._conn

    @contextlib.contextmanager
    def errors(self):
        """``with cache.errors():`` turns an SQLite failure into one ``EmbeddingCacheError``."""
        try:
            yield
        except sqlite3.Error as err:
            raise EmbeddingCacheError(self._describe(err)) from None
        except OSError as err:  # its folder cannot be made
            raise EmbeddingCacheError(f"the sentence-embedding cache {self.path} cannot be created ({err.strerror or err}):"
                                      " set LTDT_CACHE_DIR to a folder you can write to") from None

    def _describe(self, err: sqlite3.Error) -> str:
        name = getattr(err, "sqlite_errorname", "")
        where = f"the sentence-embedding cache {self.path}"
        other = "or set LTDT_CACHE_DIR to another folder (the cache is then built there)"
        if name == "SQLITE_FULL":
            return f"disk full writing {where} ({err}): free space on that disk, {other}"
        if name in ("SQLITE_READONLY", "SQLITE_CANTOPEN", "SQLITE_PERM", "SQLITE_AUTH"):
            return f"{where} cannot be opened for writing ({err}): make it and its folder writable, {other}"
        if name in ("SQLITE_CORRUPT", "SQLITE_NOTADB") or type(err) is sqlite3.DatabaseError:
            return (f"{where} is damaged ({err}): delete that file (it is built again, each sentence embedded "
                    f"once more), {other}")
        return f"{where} failed ({type(err).__name__}: {err}): check that file, {other}"

    def get_dim(self, model_id: str) -> int | None:
        with self.errors():
            row = self.conn.execute("SELECT dim FROM models WHERE model_id = ?", (model_id,)).fetchone()
        return None if row is None else int(row[0])

    def set_dim(self, model_id: str, dim: int) -> None:
        with self.errors(), _write(self.conn) as conn:
            conn.execute("INSERT OR IGNORE INTO models VALUES (?, ?)", (model_id, int(dim)))

    def _select(self, table: str, columns: str, model_id: str, texts: Sequence[str]) -> list[tuple]:
        out = []
        with self.errors():
            for start in range(0, len(texts), _SQL_CHUNK):
                chunk = texts[start : start + _SQL_CHUNK]
                marks = ",".join("?" * len(chunk))
                out += self.conn.execute(
                    f"SELECT {columns} FROM {table} WHERE model_id = ? AND text IN ({marks})", (model_id, *chunk)
                ).fetchall()
        return out

    def lookup(self, model_id: str, texts: Sequence[str]) -> tuple[dict[str, np.ndarray], list[str]]:
        """(the cached vectors among ``texts`` whose checksum holds, the texts whose row is
        damaged); absent texts are in neither."""
        found: dict[str, np.ndarray] = {}
        damaged = []
        for text, blob, checksum in self._select("vectors", "text, vector, checksum", model_id, texts):
            if isinstance(blob, bytes) and checksum == row_checksum(model_id, text, blob):
                found[text] = np.frombuffer(blob, dtype="<f4")
            else:
                damaged.append(text)
        return found, damaged

    def get(self, model_id: str, texts: Sequence[str]) -> dict[str, np.ndarray]:
        """The cached vectors among ``texts`` whose checksum holds (others are missing)."""
        return self.lookup(model_id, texts)[0]

    def legacy(self, model_id: str, texts: Sequence[str]) -> dict[str, np.ndarray]:
        """The unverified vectors among ``texts`` of a cache written before the checksums."""
        _ = self.conn  # opening it finds whether the old table is there
        if not self._has_legacy:
            return {}
        return {text: np.frombuffer(blob, dtype="<f4")
                for text, blob in self._select("embeddings", "text, vector", model_id, texts) if isinstance(blob, bytes)}

    def put(self, model_id: str, items: Iterable[tuple[str, np.ndarray]], rewrite: Iterable[str] = ()) -> None:
        """Add rows, keeping a row another process wrote first, except for the texts in
        ``rewrite`` (damaged rows), which are replaced; any old unverified row of a text is removed."""
        rewrite = set(rewrite)
        rows = []
        for text, v in items:
            blob = np.asarray(v, dtype="<f4").tobytes()
            rows.append((model_id, text, blob, row_checksum(model_id, text, blob)))
        if not rows:
            return
        with self.errors(), _write(self.conn) as conn:
            conn.executemany("INSERT OR IGNORE INTO vectors VALUES (?, ?, ?, ?)", [r for r in rows if r[1] not in rewrite])
            conn.executemany("INSERT OR REPLACE INTO vectors VALUES (?, ?, ?, ?)", [r for r in rows if r[1] in rewrite])
            if self._has_legacy:
                conn.executemany("DELETE FROM embeddings WHERE model_id = ? AND text = ?", [r[:2] for r in rows])

    def count(self, model_id: str | None = None) -> int:
        with self.errors():
            if model_id is None:
                return self.conn.execute("SELECT COUNT(*) FROM vectors").fetchone()[0]
            query = "SELECT COUNT(*) FROM vectors WHERE model_id = ?"
            return self.conn.execute(query, (model_id,)).fetchone()[0]


class _write:
    """``with _write(conn):`` one write transaction holding the lock from its start."""

    def __init__(self, conn: sqlite3.Connection):
        self.conn = conn

    def __enter__(self) -> sqlite3.Connection:
        self.conn.execute("BEGIN IMMEDIATE")
        return self.conn

    def __exit__(self, exc_type, exc, tb) -> None:
        self.conn.execute("ROLLBACK" if exc_type else "COMMIT")
