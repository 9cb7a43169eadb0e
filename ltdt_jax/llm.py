"""The LLM teacher's HTTP client, its reply rules and its reply cache (no JAX; HTTP on http.client).

    client = ChatClient("http://127.0.0.1:8000/v1", "my-model", request_deadline=60.0)
    client.check()                         # None, or why the server cannot be used (a real request)
    answer = client.complete(body)         # Answer(content=the model's text | None, error=why not)
    speak, sentence = parse_reply(answer.content)          # or ReplyRefused(reason)
    SentenceRules.from_sentences(pool_sentences).refusal(sentence)   # None, or why not a sentence
    ReplyCache(path).get(key) / .put(key, (speak, sentence))

Nothing here waits without bound. A request has one **total deadline** covering the connection,
every read and every retry: a socket timeout alone bounds each read, so a server sending a byte
now and then could hold a request for ever. A watchdog shuts the socket down when the deadline
passes, which ends a blocked read at once.

What comes back is bounded before it is parsed: at most ``MAX_PAYLOAD_BYTES`` of answer, nested
at most ``MAX_PAYLOAD_DEPTH`` deep; a model's reply of at most ``MAX_REPLY_CHARS`` characters
holding at most ``MAX_REPLY_BRACKETS`` brackets (so no JSON parse can recurse deeply). The
sentence itself must look like one of the environment's sentences (``SentenceRules``). A reply
that breaks a rule is refused, never cut: the teacher counts it as a failed request.
docs/llm-teacher.md states the rules for users.
"""
from __future__ import annotations

import dataclasses
import http.client
import json
import os
import re
import socket
import sqlite3
import threading
import time
import unicodedata
import urllib.parse
from pathlib import Path
from typing import Iterable, Mapping

from ltdt_jax.embedding_cache import open_sqlite
from ltdt_jax.errors import TeacherError

MAX_PAYLOAD_BYTES = 1 << 20  # a chat completion of a 100-token reply is under 2 KB
MAX_PAYLOAD_DEPTH = 32  # an OpenAI-style completion nests 5 deep
MAX_REPLY_CHARS = 4_000  # the teacher asks for 100 tokens (about 500 characters) of JSON
MAX_REPLY_BRACKETS = 16  # '{' and '[' in a reply; the JSON asked for is one flat object
# A sentence may be at most this many times the pool's longest (in words and in characters),
# and never less than the 25 words the prompt allows.
LENGTH_FACTOR = 3
MIN_WORDS, MIN_CHARS = 25, 150
SCRIPT_SLACK = 0.2  # a reply's share of ASCII letters may fall this far below the pool's


class ReplyRefused(ValueError):
    """A model's reply that is not the JSON asked for, or not a sentence for the environment."""


@dataclasses.dataclass(frozen=True)
class Answer:
    """What one request gave: the model's message text, or ``None`` and why not."""

    content: str | None
    error: str = ""
    retries: int = 0


def _shut_down(conn: http.client.HTTPConnection) -> None:
    """The watchdog's act: end any read or write blocked on ``conn``'s socket now. The plain
    socket's shutdown, not ``SSLSocket.shutdown``, which would tear down TLS state under a read."""
    sock = conn.sock
    if sock is not None:
        try:
            socket.socket.shutdown(sock, socket.SHUT_RDWR)
        except OSError:
            pass  # already closed


class ChatClient:
    """An OpenAI-compatible ``/chat/completions`` client.

    Args:
      base_url: the API root, e.g. ``https://api.openai.com/v1`` or ``http://127.0.0.1:8000/v1``.
      model: the model name sent to the server.
      api_key_env: the environment variable holding the API key; unset means no
        ``Authorization`` header (fine for local servers).
      request_deadline: seconds one request may take in all: connecting, sending, every read and
        every retry.
      retries: extra attempts (within the deadline) after a connection error, HTTP 429 or 5xx.
    """

    def __init__(self, base_url: str, model: str, api_key_env: str = "OPENAI_API_KEY",
                 request_deadline: float = 60.0, retries: int = 2):
        parsed = urllib.parse.urlparse(base_url)
        if parsed.scheme not in ("http", "https") or not parsed.hostname:
            raise ValueError(
                f"llm teacher: base_url={base_url!r} must be an http(s) URL such as "
                "http://127.0.0.1:8000/v1"
            )
        api_key = os.environ.get(api_key_env, "") if api_key_env else ""
        if not api_key and parsed.netloc.endswith("openai.com"):
            raise ValueError(
                f"llm teacher: {base_url} needs an API key; put it in the environment variable "
                f"{api_key_env} (or choose another with api_key_env=)"
            )
        if not 0 < float(request_deadline) < float("inf") or int(retries) < 0:
            raise ValueError("llm teacher: request_deadline must be a finite number of seconds > 0, retries >= 0")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.request_deadline = float(request_deadline)
        self.retries = int(retries)
        target = urllib.parse.urlparse(self.url)
        self._https = target.scheme == "https"
        self._host, self._port = target.hostname, target.port
        self._path = target.path + (f"?{target.query}" if target.query else "")
        self._headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if api_key:
            self._headers["Authorization"] = f"Bearer {api_key}"

    def check(self) -> str | None:
        """Why the server cannot serve this model, from one tiny chat completion (None: it can).
        A real request, not a TCP connection: a port that accepts and never answers fails too."""
        body = {"model": self.model, "messages": [{"role": "user", "content": "Reply with the word OK."}],
                "max_tokens": 5, "temperature": 0.0}
        return self.complete(body).error or None

    def complete(self, body: Mapping, not_after: float | None = None) -> Answer:
        """POST ``body``, retrying a connection error, HTTP 429 or 5xx after a short pause, all
        within the request deadline (and before ``not_after``, a ``time.monotonic()`` value, when
        given: the evaluation's own deadline)."""
        end = time.monotonic() + self.request_deadline
        cut_short = not_after is not None and not_after < end
        if cut_short:
            end = not_after
        data = json.dumps(body).encode("utf-8")
        error, retries = "", 0
        for attempt in range(self.retries + 1):
            if attempt:
                pause = min(0.25 * 2 ** (attempt - 1), 4.0)
                if time.monotonic() + pause >= end:
                    break
                retries += 1
                time.sleep(pause)
            try:
                status, payload = self._send(data, end)
            except (OSError, http.client.HTTPException) as err:
                if time.monotonic() >= end:
                    break
                error = f"no reply from {self.url} ({type(err).__name__}: {err})"
                continue
            if time.monotonic() >= end:
                break  # what came before the watchdog shut the socket may be cut off
            if status == 429 or status >= 500:
                error = f"HTTP {status} from {self.url}"
                continue
            if not 200 <= status < 300:
                return Answer(None, f"HTTP {status} from {self.url}", retries)  # retrying will not help
            try:
                return Answer(completion_text(payload), "", retries)
            except ReplyRefused as err:
                return Answer(None, str(err), retries)
        if time.monotonic() >= end:
            error = (f"no complete reply from {self.url} before the evaluation's deadline (--llm-eval-deadline)"
                     if cut_short else
                     f"no complete reply from {self.url} within the request deadline of {self.request_deadline:g} s "
                     f"(attempts: {retries + 1}; raise it with --llm-request-deadline)")
        return Answer(None, error, retries)

    def _send(self, data: bytes, end: float) -> tuple[int, bytes]:
        """One attempt: (HTTP status, at most ``MAX_PAYLOAD_BYTES`` + 1 bytes of answer)."""
        remaining = end - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("the deadline passed")
        connection = http.client.HTTPSConnection if self._https else http.client.HTTPConnection
        conn = connection(self._host, self._port, timeout=remaining)
        watchdog = threading.Timer(remaining, _shut_down, (conn,))
        watchdog.daemon = True
        watchdog.start()
        try:
            conn.connect()
            if time.monotonic() >= end:  # the watchdog fired before the socket existed
                raise TimeoutError("the deadline passed while connecting")
            conn.request("POST", self._path, body=data, headers=self._headers)
            response = conn.getresponse()
            return response.status, response.read(MAX_PAYLOAD_BYTES + 1)
        finally:
            watchdog.cancel()
            conn.close()


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_BRACKETS = re.compile(r"[\[\]{}]")


def nesting_depth(text: str) -> int:
    """How deep ``json.loads(text)`` would nest, counted without parsing (brackets inside JSON
    strings do not count; an unclosed string counts its brackets, which only errs high)."""
    depth = deepest = 0
    for bracket in _BRACKETS.findall(_JSON_STRING.sub("", text)):
        depth = depth + 1 if bracket in "[{" else max(depth - 1, 0)
        deepest = max(deepest, depth)
    return deepest


def completion_text(payload: bytes) -> str:
    """The model's message in a chat-completion answer; ``ReplyRefused`` saying why there is none."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ReplyRefused(f"the server's answer is longer than {MAX_PAYLOAD_BYTES} bytes")
    text = payload.decode("utf-8", errors="replace")
    if nesting_depth(text) > MAX_PAYLOAD_DEPTH:
        raise ReplyRefused(f"the server's answer nests deeper than {MAX_PAYLOAD_DEPTH} levels: {text[:200]!r}")
    try:
        content = json.loads(text)["choices"][0]["message"]["content"]
    except (json.JSONDecodeError, KeyError, IndexError, TypeError):
        raise ReplyRefused(f"the server's answer is not a chat completion: {text[:200]!r}") from None
    if not isinstance(content, str):
        raise ReplyRefused(f"the model's reply is not text: {json.dumps(content)[:200]!r}")
    return content


def _first_json_object(text: str, key: str) -> dict | None:
    """The first ``{...}`` in a reply that parses as a JSON object holding ``key`` (models wrap
    JSON in prose or code fences)."""
    decoder = json.JSONDecoder()
    for match in re.finditer(r"\{", text):
        try:
            value, _ = decoder.raw_decode(text, match.start())
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict) and key in value:
            return value
    return None


def parse_reply(content: str) -> tuple[bool, str]:
    """(speak, sentence) from a model's reply text, whitespace collapsed; ``ReplyRefused`` when it
    is too long or too bracketed to parse safely, or is not the JSON asked for."""
    if len(content) > MAX_REPLY_CHARS:
        raise ReplyRefused(f"the model's reply is {len(content):,} characters long, more than {MAX_REPLY_CHARS:,}")
    brackets = content.count("{") + content.count("[")
    if brackets > MAX_REPLY_BRACKETS:
        raise ReplyRefused(f"the model's reply holds {brackets} brackets, more than {MAX_REPLY_BRACKETS} "
                           f"(nested structures are not a sentence): {content[:200]!r}")
    obj = _first_json_object(content, "speak")
    speak, sentence = (None, None) if obj is None else (obj["speak"], obj.get("sentence", ""))
    if isinstance(speak, str) and speak.strip().lower() in ("true", "false"):
        speak = speak.strip().lower() == "true"
    if not isinstance(speak, bool) or not isinstance(sentence, str):
        raise ReplyRefused(f"the model's reply is not the JSON asked for: {content[:200]!r}")
    sentence = " ".join(sentence.split())
    return (speak and bool(sentence)), (sentence if speak else "")


@dataclasses.dataclass(frozen=True)
class SentenceRules:
    """What a sentence said to the agent may be, measured on the pool it is otherwise worded from.

    A sentence is refused when it holds control or format characters or no letter at all (not
    text); when it has more than ``max_words`` words or ``max_chars`` characters (``LENGTH_FACTOR``
    times the pool's longest sentence, at least ``MIN_WORDS`` / ``MIN_CHARS``); or when fewer
    than ``min_ascii_share`` of its letters are ASCII a-z / A-Z (the pool's share less
    ``SCRIPT_SLACK``: an English pool refuses a Chinese or Cyrillic reply, but not a name with
    an accent; a pool in another script refuses nothing on this ground).
    """

    max_words: int
    max_chars: int
    min_ascii_share: float

    @classmethod
    def from_sentences(cls, sentences: Iterable[str]) -> "SentenceRules":
        sentences = list(sentences)
        words = max((len(s.split()) for s in sentences), default=0)
        chars = max((len(s) for s in sentences), default=0)
        letters = [c for s in sentences for c in s if c.isalpha()]
        share = sum(c.isascii() for c in letters) / len(letters) if letters else 0.0
        return cls(max(LENGTH_FACTOR * words, MIN_WORDS), max(LENGTH_FACTOR * chars, MIN_CHARS),
                   max(share - SCRIPT_SLACK, 0.0))

    def refusal(self, sentence: str) -> str | None:
        """Why ``sentence`` is not one to say in this environment; None when it is."""
        odd = sorted({f"U+{ord(c):04X}" for c in sentence if unicodedata.category(c).startswith("C")})
        if odd:
            return f"it holds control or format characters ({', '.join(odd[:5])}), so it is not text"
        letters = [c for c in sentence if c.isalpha()]
        if not letters:
            return "it has no letters, so it is not a sentence"
        words = len(sentence.split())
        if words > self.max_words or len(sentence) > self.max_chars:
            return (f"it has {words:,} words and {len(sentence):,} characters, more than a sentence here "
                    f"({self.max_words} words, {self.max_chars} characters: {LENGTH_FACTOR}x the pool's longest)")
        share = sum(c.isascii() for c in letters) / len(letters)
        if share < self.min_ascii_share:
            return (f"{share:.0%} of its letters are ASCII, fewer than the {self.min_ascii_share:.0%} a sentence "
                    "in the pool's language has")
        return None


class ReplyCache:
    """On-disk map request key -> (speak, sentence), safe for concurrent processes: each distinct
    request goes to the server once. Opened lazily and again after a ``fork`` (an SQLite
    connection must not cross processes). A file SQLite cannot use stops the run in one line
    naming it (``TeacherError``); a row that does not read as a reply is asked for again."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._conn: sqlite3.Connection | None = None
        self._conn_pid = -1

    def _failed(self, err: Exception) -> TeacherError:
        return TeacherError(
            f"the LLM reply cache {self.path} cannot be used ({type(err).__name__}: {err}): if it is damaged, "
            "delete it (its replies are asked for again), or pass another file in --llm-cache"
        )

    @property
    def conn(self) -> sqlite3.Connection:
        if self._conn is None or self._conn_pid != os.getpid():
            try:
                self._conn = open_sqlite(self.path)
                self._conn.execute("CREATE TABLE IF NOT EXISTS replies (key TEXT PRIMARY KEY, reply TEXT NOT NULL)")
            except (sqlite3.Error, OSError) as err:
                raise self._failed(err) from None
            self._conn_pid = os.getpid()
        return self._conn

    def check(self) -> None:
        """Open the file and read a row: a file that is not an SQLite database fails now."""
        try:
            self.conn.execute("SELECT key, reply FROM replies LIMIT 1").fetchall()
        except sqlite3.Error as err:
            raise self._failed(err) from None

    def get(self, key: str) -> tuple[bool, str] | None:
        try:
            row = self.conn.execute("SELECT reply FROM replies WHERE key = ?", (key,)).fetchone()
        except sqlite3.Error as err:
            raise self._failed(err) from None
        if row is None:
            return None
        try:  # a row is [speak, sentence]: nothing deeper is parsed
            value = json.loads(row[0]) if nesting_depth(str(row[0])) == 1 else None
        except ValueError:
            value = None
        if not (isinstance(value, list) and len(value) == 2 and isinstance(value[0], bool)
                and isinstance(value[1], str)):
            return None
        return value[0], value[1]

    def put(self, key: str, reply: tuple[bool, str]) -> None:
        """Store ``reply``, replacing a row ``get`` could not read."""
        try:
            self.conn.execute("INSERT OR REPLACE INTO replies VALUES (?, ?)", (key, json.dumps(list(reply))))
        except sqlite3.Error as err:
            raise self._failed(err) from None
