"""The mutations of the file-reader sweep (private to :mod:`flightsvc.lab.fuzz`).

Owns :func:`variants_of`: from one valid file, the seeded variants the sweep tries: cuts,
bit flips, text tokens replaced by hostile ones (``nan``, ``1e400``, a word, ...), JSON / TOML
values replaced by a value of another type, and wrong-typed replacements (other formats' bytes, a
directory, a missing file). All randomness comes from the generator the caller passes.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final

import numpy as np

from flightsvc.lab.fuzz._file_readers import Reader

_TOKENS: Final = ("nan", "inf", "-inf", "-1", "1e400", "abc", "", "0x10", "1.5", "-0",
                  "99999999999999999999999", "\x00", "\u00e9", "1,2", "true", "[]", "{}", "\"")
_JSON_VALUES: Final[tuple[object, ...]] = ("text", -1, 0, 1.5, 10**30, None, True, [], [1, "a"], {},
                                           {"a": 1}, "nan", math.nan, -1e308)
_TOML_VALUES: Final[tuple[object, ...]] = ("text", -1, 0, 1.5, 10**18, True, [], ["a", 1], {"a": 1},
                                           math.nan, math.inf, "", "  ")


def _foreign() -> dict[str, bytes]:
    """Bytes of other formats, for wrong-typed inputs."""
    import cv2

    ok, png = cv2.imencode(".png", np.zeros((4, 4, 3), dtype=np.uint8))
    assert ok
    return {
        "png": np.asarray(png).tobytes(),
        "hdf5 signature": b"\x89HDF\r\n\x1a\n" + bytes(56),
        "zip": b"PK\x05\x06" + bytes(18),
        "json": b'{"format": "flightsvc-seq/1", "width": "wide"}\n',
        "utf-16": "1 2 3 4\n".encode("utf-16"),
        "random": np.random.default_rng(3).integers(0, 256, 512, dtype=np.uint8).tobytes(),
        "nul": b"\x00",
    }


def _cuts(n: int, rng: np.random.Generator, count: int) -> list[int]:
    fixed = {0, 1, n // 2, max(0, n - 1)}
    extra = {int(v) for v in rng.integers(0, max(1, n), count)} if n > 1 else set()
    return sorted(c for c in fixed | extra if c < n)


def _flips(data: bytes, rng: np.random.Generator, count: int) -> Iterator[tuple[str, bytes]]:
    if not data:
        return
    for i in range(count):
        k = (1, 2, 4, 8)[i % 4]
        buf = bytearray(data)
        bits = rng.integers(0, 8 * len(data), k)
        for bit in bits.tolist():
            buf[bit // 8] ^= 1 << (bit % 8)
        yield f"{k} bit(s) at {sorted(bits.tolist())[:3]}", bytes(buf)


def _token_variants(data: bytes, rng: np.random.Generator, count: int) -> Iterator[tuple[str, bytes]]:
    text = data.decode("utf-8", errors="replace")
    spans = [m.span() for m in re.finditer(r"[^\s,=\[\]{}\"]+", text)]
    if not spans:
        return
    for _ in range(count):
        a, b = spans[int(rng.integers(len(spans)))]
        token = _TOKENS[int(rng.integers(len(_TOKENS)))]
        yield f"{text[a:b][:12]!r} -> {token!r}", (text[:a] + token + text[b:]).encode("utf-8")


def _leaves(obj: object, path: tuple[object, ...] = ()) -> Iterator[tuple[object, ...]]:
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list) and obj:
        for i, v in enumerate(obj):
            yield from _leaves(v, (*path, i))
    if path:
        yield path


def _replace(obj: Any, path: tuple[object, ...], value: object) -> Any:
    if not path:
        return value
    out = dict(obj) if isinstance(obj, dict) else list(obj)
    key: Any = path[0]
    out[key] = _replace(out[key], path[1:], value)
    return out


def _typed_variants(data: bytes, syntax: str, rng: np.random.Generator,
                    count: int) -> Iterator[tuple[str, bytes]]:
    """One value of a JSON / TOML document replaced by a value of another type."""
    import tomli_w

    try:
        doc: Any = json.loads(data) if syntax == "json" else tomllib.loads(data.decode("utf-8"))
    except ValueError:
        return
    leaves = list(_leaves(doc))
    values = _JSON_VALUES if syntax == "json" else _TOML_VALUES
    for _ in range(count if leaves else 0):
        path = leaves[int(rng.integers(len(leaves)))]
        value = values[int(rng.integers(len(values)))]
        changed = _replace(doc, path, value)
        try:
            text = json.dumps(changed) if syntax == "json" else tomli_w.dumps(changed)
        except (TypeError, ValueError):  # TOML cannot say it (a table inside an array, ...)
            continue
        yield f"{'.'.join(map(str, path))} = {value!r}", text.encode("utf-8")


def _syntax_of(reader: Reader, member: str) -> str | None:
    if not reader.members:
        return reader.syntax
    return {".json": "json", ".toml": "toml", ".txt": "text"}.get(Path(member).suffix)


def variants_of(reader: Reader, member: str, data: bytes, rng: np.random.Generator,
                count: int, foreign: int | None) -> Iterator[tuple[str, str, bytes | None]]:
    """``(kind, detail, new bytes)``: ``None`` bytes remove the file, kind ``type`` with detail
    ``directory`` puts a directory in its place. ``foreign``: how many of the other formats'
    bytes to try (a seeded choice; ``None``: all)."""
    for cut in _cuts(len(data), rng, max(1, count // 4)):
        yield "cut", f"at byte {cut} of {len(data)}", data[:cut]
    for detail, buf in _flips(data, rng, max(1, count // 2)):
        yield "flip", detail, buf
    syntax = _syntax_of(reader, member)
    if syntax is not None:
        for detail, buf in _token_variants(data, rng, max(1, count // 4)):
            yield "token", detail, buf
    if syntax in ("json", "toml"):
        for detail, buf in _typed_variants(data, syntax, rng, max(1, count // 4)):
            yield "token", detail, buf
    others = sorted(_foreign().items())
    if foreign is not None:
        others = [others[int(i)] for i in sorted(rng.permutation(len(others))[:foreign])]
    for name, buf in others:
        yield "type", name, buf
    yield "type", "directory", b""
    yield "type", "missing", None
