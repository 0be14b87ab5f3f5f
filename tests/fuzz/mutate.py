"""Mutation operators: a damaged copy of a file's bytes, drawn from a ``numpy`` Generator.

Binary files get bit flips, byte overwrites, truncation, insertions and deletions,
random or foreign headers, and repeated chunks. Text files (lists, JSON, YAML, OBJ,
matrices) get those too, plus token edits (a number or word replaced by another
value: 0, -1, NaN, 1e309, null, [], a long string, invalid UTF-8 ...) and line edits
(a line deleted, duplicated, moved, swapped, or a garbage line inserted).
"""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np

#: Replacement tokens for text files: edge values, wrong types, bad encodings.
TOKENS: tuple[bytes, ...] = (
    b"0", b"-1", b"1", b"2", b"-0", b"0.5", b"1.5", b"-3.7", b"1e9", b"1e309", b"-1e309", b"1e-300",
    b"NaN", b"nan", b"inf", b"-inf", b"Infinity", b"65535", b"65536", b"2147483648", b"99999999999999999999",
    b"null", b"true", b"false", b'""', b'"x"', b"[]", b"{}", b"[[]]", b'{"a": 1}', b"[1, 2]",
    b"abc", b"a" * 300, b"\xff\xfe", b"\x00", b"\xc3\x28", b"\xe2\x82", b"..", b"/", b"../../etc/passwd",
    b"rgb/000000.png", b"depth/000001.png", b"#", b",", b":", b"-",
)

#: File starts of other formats (and nothing), written over the first bytes.
HEADERS: tuple[bytes, ...] = (
    b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff\xe0", b"#ROSBAG V2.0\n", b"SQLite format 3\x00", b"\x89MCAP0\r\n",
    b"glTF\x02\x00\x00\x00", b"{", b"[", b"PK\x03\x04", b"\x00" * 16, b"\xff" * 16, b"%YAML 1.2\n", b"\xef\xbb\xbf",
)

_TOKEN = re.compile(rb"[^\s,;:\[\]{}\"()=]+")


def _bit_flips(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    b = bytearray(data)
    n = int(rng.choice([1, 1, 1, 2, 4, 8, 32]))
    for _ in range(n):
        pos = int(rng.integers(len(b)))
        b[pos] ^= 1 << int(rng.integers(8))
    return bytes(b), f"{n} bit flips"


def _byte_set(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    b = bytearray(data)
    n = int(rng.choice([1, 2, 4, 16]))
    value = int(rng.choice([0, 255, int(rng.integers(256))]))
    for _ in range(n):
        b[int(rng.integers(len(b)))] = value
    return bytes(b), f"{n} bytes set to {value}"


def _truncate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    cut = int(rng.choice([0, int(rng.integers(len(data))), len(data) // 2, max(0, len(data) - int(rng.integers(1, 64)))]))
    return data[:cut], f"truncated to {cut} of {len(data)} bytes"


def _header(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    if rng.random() < 0.5:
        head = HEADERS[int(rng.integers(len(HEADERS)))]
    else:
        head = rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
    keep = rng.random() < 0.5
    return head + (data[len(head):] if keep else data), f"header {head[:8]!r} {'over' if keep else 'before'} the start"


def _insert(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    pos = int(rng.integers(len(data) + 1))
    junk = rng.integers(0, 256, int(rng.choice([1, 4, 100, 5000])), dtype=np.uint8).tobytes()
    return data[:pos] + junk + data[pos:], f"{len(junk)} random bytes inserted at {pos}"


def _delete(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    a = int(rng.integers(len(data)))
    n = int(rng.choice([1, 4, 64, 1024]))
    return data[:a] + data[a + n:], f"{n} bytes deleted at {a}"


def _repeat(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    a = int(rng.integers(len(data)))
    n = int(rng.choice([4, 64, 1024]))
    return data[: a + n] + data[a : a + n] + data[a + n:], f"{n} bytes repeated at {a}"


def _token(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    spans = [m.span() for m in _TOKEN.finditer(data)]
    if not spans:
        return _insert(data, rng)
    a, b = spans[int(rng.integers(len(spans)))]
    old = data[a:b]
    r = rng.random()
    if r < 0.5:
        new = TOKENS[int(rng.integers(len(TOKENS)))]
    elif r < 0.8 and re.fullmatch(rb"-?\d+(\.\d+)?(e-?\d+)?", old):
        v = float(old) * float(rng.choice([-1.0, 0.0, 0.2, 5.0, 10.0, 1000.0, 1e-3])) + float(rng.choice([0.0, 1.0]))
        new = repr(v).encode()
    else:
        digit = bytes([int(rng.integers(48, 58))])
        k = int(rng.integers(len(old)))
        new = old[:k] + digit + old[k + 1:]
    return data[:a] + new + data[b:], f"token {old[:20]!r} -> {new[:20]!r}"


def _lines(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    lines = data.split(b"\n")
    if len(lines) < 2:
        return _token(data, rng)
    i, j = int(rng.integers(len(lines))), int(rng.integers(len(lines)))
    op = int(rng.integers(7))
    if op == 0:
        del lines[i]
        how = f"line {i + 1} deleted"
    elif op == 1:
        lines.insert(i, lines[i])
        how = f"line {i + 1} duplicated"
    elif op == 2:
        lines[i], lines[j] = lines[j], lines[i]
        how = f"lines {i + 1} and {j + 1} swapped"
    elif op == 3:
        lines.insert(j, lines.pop(i))
        how = f"line {i + 1} moved to {j + 1}"
    elif op == 4:
        garbage = TOKENS[int(rng.integers(len(TOKENS)))]
        lines.insert(i, garbage)
        how = f"line {garbage[:20]!r} inserted at {i + 1}"
    elif op == 5:
        lines = lines[::-1]
        how = "lines reversed"
    else:
        k = int(rng.integers(len(lines)))
        lines[k] = lines[k][: int(rng.integers(len(lines[k]) + 1))]
        how = f"line {k + 1} cut short"
    return b"\n".join(lines), how


BINARY_OPS: tuple[Callable, ...] = (_bit_flips, _byte_set, _truncate, _header, _insert, _delete, _repeat)
TEXT_OPS: tuple[Callable, ...] = (_token, _token, _token, _lines, _lines, _lines, _bit_flips, _truncate, _header,
                                  _insert, _delete, _byte_set)


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """A damaged copy of ``data`` and a description of the damage.

    Args:
        data: the file's bytes.
        kind: ``"text"`` or ``"binary"``: which operators apply.
        rng: the generator (one draw sequence per variant keeps campaigns reproducible).
    """
    ops = TEXT_OPS if kind == "text" else BINARY_OPS
    if not data:
        return rng.integers(0, 256, 16, dtype=np.uint8).tobytes(), "16 random bytes in an empty file"
    for _ in range(4):
        op = ops[int(rng.integers(len(ops)))]
        out, how = op(data, rng)
        if out != data:
            return out, how
    return out, how
