"""Every ``"pts"`` array of a reference-layout JSON file, read at once with numpy.

``json.loads`` spends most of its time on the coordinates, building a Python float and list
for each. ``split_point_arrays`` instead cuts the ``"pts"`` arrays out of the raw bytes,
checks them (exactly ``[[x, y], ...]`` or ``[]``, any JSON whitespace, the JSON number
grammar) and converts all their numbers in vectorised passes, a few thousand arrays at a
time (two such chunks at once, in threads). What remains, the skeleton (each array replaced
by ``0``), is small and goes through ``json``. Anything unexpected gives None, and the
caller reads the file with plain ``json``, which also words the error for a malformed file.

Numbers come out exactly as ``json`` gives them (``float`` of the text, correctly rounded;
an integer literal becomes ``float(int(text))``, so ``-0`` gives 0.0): the digits are read
eight at a time as 64-bit words; ``m * 10**e`` is one correctly rounded float64 operation
on exact operands when ``m <= 2**53`` and ``|e| <= 22``; other numbers are scaled in long
double where numpy's is x87 extended or IEEE quad precision (at least 64 significant bits),
which rounds once more but provably gives the correctly rounded double unless the long
double result lies exactly halfway between two doubles; those, and numbers of more than 19
digits, go through Python's ``float``.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

#: Arrays parsed per pass (a few MB of text: the temporaries stay in the CPU caches).
CHUNK_ARRAYS: int = 4096

_WS = b" \t\n\r"
_NUMBER_CHARS = b"0123456789.-+eE"
_SEPARATOR = b"|"  # joins the arrays of a chunk; not allowed inside them
#: Byte -> 1 for characters of numbers, 0 otherwise.
_IS_NUMBER = bytes(int(i in _NUMBER_CHARS) for i in range(256))
#: Byte -> 1 for characters of numbers, 0 for ``,[]|``, 2 for anything else.
_CLASSES = bytes(1 if i in _NUMBER_CHARS else 0 if i in b",[]|" else 2 for i in range(256))
_OPEN, _CLOSE, _COMMA, _SEP = 91, 93, 44, 124
_DOT, _MINUS, _PLUS = 46, 45, 43
#: Digits read per token at most (their value fits in uint64); longer ones use ``float``.
_MAX_DIGITS = 19
_PAD = 24  # bytes before the digit text, so that three words back never leave it
_POW10 = 10.0 ** np.arange(23)  # exact in float64
_ZEROS = np.uint64(0x3030303030303030)  # eight ASCII "0"
#: k -> mask of the last k bytes of a little-endian word (its k most significant bytes).
_KEEP = np.array(
    [0] + [(2**64 - 1) << (8 * (8 - k)) & (2**64 - 1) for k in range(1, 9)], np.uint64
)


def _pow10_longdouble() -> np.ndarray | None:
    """Exact powers of ten 10**0..10**27 as long double; None unless it is x87 or quad.

    (Not where it is a double, or a double-double, whose arithmetic is not IEEE.)
    """
    if np.finfo(np.longdouble).nmant not in (63, 112):
        return None
    powers = [np.longdouble(1)]
    for _ in range(27):  # 5**27 < 2**64: each product is exact
        powers.append(powers[-1] * np.longdouble(10))
    return np.array(powers, dtype=np.longdouble)


_POW10_LD = _pow10_longdouble()


def split_point_arrays(raw: bytes) -> tuple[bytes, np.ndarray, np.ndarray] | None:
    """The ``"pts"`` arrays of a JSON text, parsed, and the text without them.

    Args:
        raw: the file's bytes (UTF-8 JSON).

    Returns:
        ``(skeleton, points, counts)``: the text with every ``"pts"`` array replaced by
        ``0``; ``(P, 2)`` float64 points of all arrays in file order; ``(A,)`` points per
        array. None when some ``"pts"`` value is not a list of ``[x, y]`` number pairs (or
        there is none), or the text around one is odd: the caller then uses ``json``.
    """
    data = np.frombuffer(raw, dtype=np.uint8)
    starts = _array_starts(data)
    if starts is None:
        return None
    bounds = [*range(0, len(starts), CHUNK_ARRAYS), len(starts)]
    failed = threading.Event()

    def parse(lo: int, hi: int) -> _Chunk | None:
        chunk = None if failed.is_set() else _parse_chunk(raw, data, starts, lo, hi)
        if chunk is None:
            failed.set()
        return chunk

    # numpy releases the GIL in its loops: two chunks at a time on two cores.
    workers = max(1, min(2, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        chunks = list(pool.map(parse, bounds[:-1], bounds[1:]))
    if failed.is_set():
        return None
    pieces: list[bytes] = []  # the text between the arrays
    end = 0
    for chunk in chunks:
        pieces += [raw[e:s] for e, s in zip([end, *chunk.ends[:-1]], chunk.starts, strict=True)]
        end = chunk.ends[-1]
    pieces.append(raw[end:])
    points = np.concatenate([c.values for c in chunks]).reshape(-1, 2)
    return b"0".join(pieces), points, np.concatenate([c.counts for c in chunks])


@dataclass(frozen=True)
class _Chunk:
    """Some consecutive arrays: their offsets in the file and what they hold."""

    starts: list[int]  # offset of each "["
    ends: list[int]  # one past each closing "]"
    values: np.ndarray  # (2P,) float64 numbers, in order
    counts: np.ndarray  # (A,) points per array


def _parse_chunk(
    raw: bytes, data: np.ndarray, starts: np.ndarray, lo: int, hi: int
) -> _Chunk | None:
    """Arrays ``lo..hi-1`` of the file (``data`` its bytes, ``starts`` all array offsets)."""
    chunk = starts[lo:hi]
    limit = int(starts[hi]) if hi < len(starts) else len(raw)
    ends = _array_ends(data[chunk[0] : limit], chunk - chunk[0])
    if ends is None:
        return None
    s_list, e_list = chunk.tolist(), (ends + chunk[0]).tolist()
    text = _SEPARATOR.join([raw[s:e] for s, e in zip(s_list, e_list, strict=True)])
    parsed = _parse_arrays(text, len(chunk))
    return None if parsed is None else _Chunk(s_list, e_list, *parsed)


def _array_starts(data: np.ndarray) -> np.ndarray | None:
    """``(A,)`` offsets of the ``[`` opening every ``"pts"`` value; None if one is not a list.

    ``data``: the file's bytes (uint8). A ``"pts"`` followed by ``:`` can only be a key, or
    the end of a key holding an escaped quote (``"a\\"pts":``): that odd case gives None.
    """
    quotes = np.flatnonzero(data == ord('"'))
    quotes = quotes[(quotes > 0) & (quotes + 5 < len(data))]
    for i, c in enumerate(b'pts"', start=1):
        quotes = quotes[data[quotes + i] == c]
    after = _skip_whitespace(data, quotes + 5)
    keys = data[after] == ord(":")
    if not np.any(keys) or np.any(data[quotes[keys] - 1] == ord("\\")):
        return None
    starts = _skip_whitespace(data, after[keys] + 1)
    return starts if np.all(data[starts] == _OPEN) else None


def _skip_whitespace(data: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The offsets ``at``, each moved past any JSON whitespace (kept inside ``data``)."""
    at = np.minimum(at, len(data) - 1)
    while True:
        ws = np.isin(data[at], np.frombuffer(_WS, dtype=np.uint8)) & (at < len(data) - 1)
        if not np.any(ws):
            return at
        at = at + ws


def _array_ends(text: np.ndarray, starts: np.ndarray) -> np.ndarray | None:
    """Ends (exclusive) of the arrays opening at ``starts`` (ascending) in ``text`` (uint8).

    An array of pairs ends at its first ``]]`` (brackets only, anything else between), an
    empty one at its first ``]``; whether the array really has that shape is checked later.
    None when an array does not end before the next one starts.
    """
    brackets = np.flatnonzero((text == _OPEN) | (text == _CLOSE))
    closes = text[brackets] == _CLOSE
    first = np.searchsorted(brackets, starts)  # each start is a "[" itself
    if first[-1] + 1 >= len(brackets):
        return None
    empty = closes[first + 1]
    double = np.flatnonzero(closes[1:] & closes[:-1]) + 1
    k = np.searchsorted(double, first + 2)
    if np.any(~empty & (k >= len(double))):
        return None
    pair_end = double[np.minimum(k, len(double) - 1)] if len(double) else first + 1
    last = np.where(empty, first + 1, pair_end)
    ends = brackets[last] + 1
    if np.any(ends[:-1] > starts[1:]):
        return None
    return ends


def _parse_arrays(text: bytes, num_arrays: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Numbers ``(2P,)`` and points per array ``(num_arrays,)`` of arrays joined by ``|``."""
    packed = text.translate(None, _WS)
    classes = packed.translate(_CLASSES)
    if b"\x02" in classes:
        return None  # a character that has no place in an array of numbers
    starts, ends = _number_tokens(np.frombuffer(classes, dtype=bool))
    spaces = len(text) - len(packed)
    if spaces and spaces != text.count(b", ") and _number_runs(text) != len(starts):
        return None  # whitespace between two numbers (not only a space after each comma)
    chars = np.frombuffer(packed, dtype=np.uint8)
    counts = _pair_counts(chars, starts, ends, num_arrays)
    if counts is None:
        return None
    values = _numbers(packed, chars, starts, ends)
    if values is None:
        return None
    return values, counts


def _number_tokens(is_number: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) offsets ``(T,)`` of the runs of True in ``is_number``.

    The text starts and ends with a bracket, so the changes alternate: start, end, ...
    """
    edges = np.flatnonzero(is_number[1:] != is_number[:-1]) + 1
    return edges[0::2], edges[1::2]


def _number_runs(text: bytes) -> int:
    """Runs of number characters in ``text`` (with whitespace).

    Compared with the tokens found once the whitespace is gone: fewer tokens means that
    whitespace separated two numbers, which is not JSON.
    """
    is_number = np.frombuffer(text.translate(_IS_NUMBER), dtype=bool)
    return int(np.count_nonzero(is_number[:-1] > is_number[1:]))


def _pair_counts(
    chars: np.ndarray, starts: np.ndarray, ends: np.ndarray, num_arrays: int
) -> np.ndarray | None:
    """Points per array ``(num_arrays,)`` if the text is exactly ``[[x,y],...]`` or ``[]``.

    ``chars`` is the text without whitespace, arrays joined by ``|``; ``starts``/``ends`` the
    number tokens. Every byte is accounted for: ``[[`` before an array's first number, ``,``
    inside a pair, ``],[`` between pairs, ``]]`` after the last number.
    """
    sep = np.flatnonzero(chars == _SEP)
    if len(sep) != num_arrays - 1:
        return None  # a "|" in the file
    lo = np.concatenate([[0], sep + 1])  # each array's "[" ...
    hi = np.concatenate([sep, [len(chars)]])  # ... and one past its "]"
    t_lo, t_hi = np.searchsorted(starts, lo), np.searchsorted(starts, hi)
    num = t_hi - t_lo
    if np.any(num % 2):
        return None
    full = num > 0
    lo_f, hi_f = lo[full], hi[full]
    sx, ex, sy, ey = starts[0::2], ends[0::2], starts[1::2], ends[1::2]
    last = np.zeros(len(sx), dtype=bool)
    last[(t_hi[full] - 1) // 2] = True
    inner = np.flatnonzero(~last)  # pairs followed by a pair of the same array
    ok = (
        np.all(hi[~full] - lo[~full] == 2)
        and np.all(starts[t_lo[full]] == lo_f + 2)
        and np.all(chars[lo_f + 1] == _OPEN)
        and np.all(ends[t_hi[full] - 1] == hi_f - 2)
        and np.all(chars[hi_f - 2] == _CLOSE)
        and np.all(sy == ex + 1)
        and np.all(chars[ex] == _COMMA)
        and np.all(chars[ey] == _CLOSE)
        and np.all(sx[inner + 1] == ey[inner] + 3)
        and np.all(chars[ey[inner] + 1] == _COMMA)
        and np.all(chars[ey[inner] + 2] == _OPEN)
    )
    return num // 2 if ok else None


def _is_digit(c: np.ndarray) -> np.ndarray:
    """Whether each byte (uint8) is an ASCII digit."""
    return (c - np.uint8(48)) < 10


def _owners(marks: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray | None:
    """Token of each mark offset ``(M,)`` (all inside tokens); None if a token has two."""
    if len(marks) == len(starts) and np.all(marks >= starts) and np.all(marks < ends):
        return np.arange(len(marks))  # the usual case: one mark per token
    owner = np.searchsorted(starts, marks, side="right") - 1
    return owner if np.all(np.diff(owner) > 0) else None


def _number_marks(
    packed: bytes, chars: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Check every token against the JSON number grammar and locate its parts.

    Grammar ``-?(0|[1-9][0-9]*)(.[0-9]+)?([eE][+-]?[0-9]+)?``: a ``-`` only first or right
    after the ``e``, a ``+`` only right after it, at most one ``.`` (between digits, before
    the ``e``) and one ``e`` (after a digit, before an optional sign and a digit), no
    leading zero.

    Returns:
        ``(minus, dot, e, e_sign)``, each ``(T,)``: a leading ``-``; the offset of the
        ``.`` and of the ``e`` (-1 where none); the exponent's sign (-1 ``-``, 1 ``+``,
        0 none). None when a token is not a JSON number.
    """
    n = len(starts)
    minus = chars[starts] == _MINUS
    first = starts + minus
    if not np.all(_is_digit(chars[first])):
        return None
    if np.any((chars[first] == ord("0")) & _is_digit(chars[first + 1])):
        return None  # a leading zero
    dot = np.full(n, -1, dtype=np.int64)
    dots = np.flatnonzero(chars == _DOT)
    owner = _owners(dots, starts, ends)
    if owner is None or not (
        np.all(_is_digit(chars[dots - 1])) and np.all(_is_digit(chars[dots + 1]))
    ):
        return None
    dot[owner] = dots
    e_at = np.full(n, -1, dtype=np.int64)
    e_sign = np.zeros(n, dtype=np.int64)
    if b"e" in packed or b"E" in packed:
        es = np.flatnonzero((chars | np.uint8(32)) == ord("e"))
        owner = _owners(es, starts, ends)
        if owner is None:
            return None
        after = chars[es + 1]
        sign = (after == _PLUS).astype(np.int64) - (after == _MINUS)
        if not (
            np.all(_is_digit(chars[es - 1])) and np.all(_is_digit(chars[es + 1 + (sign != 0)]))
        ):
            return None
        if np.any(dot[owner] > es):
            return None  # a "." in the exponent
        e_at[owner], e_sign[owner] = es, sign
    num_plus = int(np.count_nonzero(e_sign > 0))
    if (
        packed.count(b"-") != minus.sum() + np.count_nonzero(e_sign < 0)
        or (packed.count(b"+") if num_plus else int(b"+" in packed)) != num_plus
    ):
        return None  # a sign elsewhere
    return minus, dot, e_at, e_sign


def _numbers(
    packed: bytes, chars: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> np.ndarray | None:
    """The values ``(T,)`` float64 of the number tokens, exactly as ``json`` reads them."""
    marks = _number_marks(packed, chars, starts, ends)
    if marks is None:
        return None
    minus, dot, e_at, e_sign = marks
    has_dot, has_e = dot >= 0, e_at >= 0
    # Offsets in the text without ".", "-" and "+": the mantissa's digits are contiguous.
    dropped = minus.astype(np.int64) + has_dot + (e_sign != 0)
    after = np.cumsum(dropped)
    before = after - dropped
    mantissa_end = np.where(has_e, e_at, ends)
    d_start = starts - before
    d_end = mantissa_end - before - minus - has_dot
    num_digits = d_end - d_start
    digits = np.frombuffer(b"0" * _PAD + packed.translate(None, b".-+"), dtype=np.uint8)
    mantissa = _digits_value(digits, d_end + _PAD, np.minimum(num_digits, _MAX_DIGITS))
    slow = num_digits > _MAX_DIGITS
    exponent = np.where(has_dot, dot + 1 - mantissa_end, 0)  # minus the fraction digits
    if np.any(has_e):
        exp_digits = (ends - after) - (d_end + 1)
        slow |= has_e & (exp_digits > 8)
        value = _digits_value(
            digits, ends - after + _PAD, np.where(has_e, np.minimum(exp_digits, 8), 0)
        )
        exponent += np.where(e_sign < 0, -1, 1) * value.astype(np.int64)
    values, exact = _scaled(mantissa, exponent)
    slow |= ~exact
    # json reads "-0" as the integer 0, which becomes 0.0, not -0.0.
    negate = minus & (has_dot | has_e | (mantissa != 0))
    values = np.where(negate, -values, values)
    for i in np.flatnonzero(slow).tolist():
        text = packed[starts[i] : ends[i]]
        values[i] = float(text) if has_dot[i] or has_e[i] else float(int(text))
    return values


def _digits_value(digits: np.ndarray, end: np.ndarray, num: np.ndarray) -> np.ndarray:
    """``(T,)`` uint64 value of the ``num`` (0..19) ASCII digits before each offset ``end``."""
    out = np.zeros(len(end), dtype=np.uint64)
    windows = sliding_window_view(digits, 8)
    for i in range(3):
        k = np.minimum(np.maximum(num - 8 * i, 0), 8)
        if not np.any(k):
            break
        words = np.ascontiguousarray(windows[end - 8 * (i + 1)]).view("<u8").ravel()
        out += _eight_digits(words, k) * np.uint64(10 ** (8 * i))
    return out


def _eight_digits(words: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Value of the last ``k`` (0..8) ASCII digits of each little-endian word, uint64.

    The other bytes count as "0"; then the usual SWAR reduction (as in fast_float): pairs,
    then quadruples, then the eight digits, with two multiplications per step.
    """
    keep = _KEEP[k]
    v = ((words & keep) | (_ZEROS & ~keep)) - _ZEROS
    v = v * np.uint64(10) + (v >> np.uint64(8))
    mask = np.uint64(0x000000FF000000FF)
    v = (
        (v & mask) * np.uint64(100 + (1000000 << 32))
        + ((v >> np.uint64(16)) & mask) * np.uint64(1 + (10000 << 32))
    ) >> np.uint64(32)
    return v


def _scaled(mantissa: np.ndarray, exponent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mantissa * 10**exponent`` correctly rounded to float64, and where that is sure.

    Exact inputs and one rounding where ``mantissa <= 2**53`` and ``|exponent| <= 22``;
    elsewhere extended precision (when available) and one check that its result is not a
    tie between two doubles. ``(T,)`` values and ``(T,)`` bool (False: use ``float``).
    """
    power = np.abs(exponent)
    simple = (mantissa <= np.uint64(2**53)) & (power <= 22)
    scale = _POW10[np.minimum(power, 22)]
    m = mantissa.astype(np.float64)
    # Usually no exponent is above 0: one division.
    up = np.any(exponent > 0)
    values = np.where(exponent >= 0, m * scale, m / scale) if up else m / scale
    sure = simple.copy()
    rest = np.flatnonzero(~simple)
    if len(rest) and _POW10_LD is not None:
        values[rest], sure[rest] = _scaled_extended(mantissa[rest], exponent[rest])
    return values, sure


def _scaled_extended(mantissa: np.ndarray, exponent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_scaled`` in long double (64-bit significand): values and where they are sure.

    ``mantissa < 2**64`` and ``10**27`` are exact there, so the product or quotient is the
    exact value rounded once to 64 bits; rounding that to 53 bits gives the correctly
    rounded double unless it lies exactly halfway between two doubles (then ``float``).
    """
    power = np.abs(exponent)
    scale = _POW10_LD[np.minimum(power, 27)]
    m = mantissa.astype(np.longdouble)
    wide = np.where(exponent >= 0, m * scale, m / scale)
    values = wide.astype(np.float64)
    back = values.astype(np.longdouble)
    other = np.nextafter(values, np.where(wide > back, np.inf, -np.inf))
    tie = (wide != back) & (wide == (back + other.astype(np.longdouble)) / 2)
    return values, (power <= 27) & ~tie
