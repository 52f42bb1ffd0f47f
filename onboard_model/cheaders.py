"""C headers of the Nano-SMCL firmware: the map (`map.h`, `edt.h`) and the offline inputs.

The GAP9 firmware compiles its map and, in the ``RUN_FROM_FILE`` build, its whole input
sequence into the binary as C array initialisers:

* ``data/map.h``:  ``PI_L2 uint16_t toy_map [MAX_Y][MAX_X] = {{...}, ...};``
* ``data/edt.h``:  ``PI_L2 uint8_t toy_edt [MAX_Y][MAX_X] = {{...}, ...};``
* ``odom.h``:      ``float input_odom[][7]`` (t, x, y, z, roll, pitch, yaw)
* ``scan.h``:      ``float input_scan[][89]`` (t, 64 front, 8 right, 8 back, 8 left; metres)
* ``sem_q.h``:     ``float detection_input[][62]`` (t, n, 10 x (class, x1, y1, x2, y2, conf))

This module writes those files from our arrays and reads them back with a small parser for
C array initialisers. Floats are written as the shortest decimal that identifies the
binary32 value, with an ``f`` suffix, so that a C compiler (which rounds a suffixed literal
once, correctly, to float) reproduces every bit pattern. The reader applies C's own
conversion rules, including the double rounding of unsuffixed literals (``0.1`` is a double
constant converted to float), so it means what the compiler means.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

from onboard_model.map import SemanticMap

log = logging.getLogger(__name__)

MAP_ARRAY = "toy_map"
EDT_ARRAY = "toy_edt"
ODOM_ARRAY = "input_odom"
SCAN_ARRAY = "input_scan"
DETECTION_ARRAY = "detection_input"

# file name, array name, row width, key in the inputs npz
INPUT_HEADERS: tuple[tuple[str, str, int, str], ...] = (
    ("odom.h", ODOM_ARRAY, 7, "odom"),
    ("scan.h", SCAN_ARRAY, 89, "scan"),
    ("sem_q.h", DETECTION_ARRAY, 62, "detections"),
)
MAX_DETECTIONS = 10
NUM_CLASSES = 13

# The firmware's seed (smcl.c: random_int = 13) and PARTICLE_NUM (MCL_config.h) are not in
# the input headers; an import records these defaults unless told otherwise.
FIRMWARE_SEED = 13
FIRMWARE_PARTICLE_NUM = 4096


class CHeaderError(ValueError):
    """A C header that this parser cannot read, or whose content is not what was expected."""


# --------------------------------------------------------------------------------------
# Float literals
# --------------------------------------------------------------------------------------


def c_float_literal(value: float | np.floating) -> str:
    """The C literal (with ``f`` suffix) that a compiler parses back to exactly this float32.

    The digits are the shortest decimal that rounds to the value; -0.0 keeps its sign and
    subnormals are written in full. inf and NaN have no literal and raise ValueError.
    """
    x = np.float32(value)
    if not np.isfinite(x):
        raise ValueError(
            f"{float(x)!r} has no C float literal (inf/NaN cannot be written to a header)"
        )
    if x == 0:
        return "-0.0f" if np.signbit(x) else "0.0f"
    exponent = math.floor(math.log10(abs(float(x))))
    if -5 <= exponent < 16:
        text = np.format_float_positional(x, unique=True, trim="0")
    else:
        text = np.format_float_scientific(x, unique=True, trim="0")
    return text + "f"


def _f32_neighbour(f: np.float32, toward: float) -> np.float32:
    with np.errstate(over="ignore"):
        return np.nextafter(f, np.float32(math.copysign(math.inf, toward - float(f))))


_FLT_OVERFLOW_MIDPOINT = Fraction(2**128 - 2**103)


def fraction_to_float32(q: Fraction) -> np.float32:
    """Round an exact rational to the nearest binary32, ties to even (C's literal rounding)."""
    if q == 0:
        return np.float32(0.0)
    try:
        d = float(q)  # correctly rounded to binary64
    except OverflowError as exc:
        raise CHeaderError("literal overflows float") from exc
    with np.errstate(over="ignore"):
        f = np.float32(d)
    if not np.isfinite(f):
        # Only values below the midpoint between FLT_MAX and 2^128 round to FLT_MAX.
        if abs(q) >= _FLT_OVERFLOW_MIDPOINT:
            raise CHeaderError(f"literal {d!r} overflows float")
        f = np.float32(math.copysign(float(np.finfo(np.float32).max), d))
    best = f
    best_err = abs(Fraction(float(f)) - q)
    with np.errstate(over="ignore"):
        neighbours = (np.nextafter(f, np.float32(np.inf)), np.nextafter(f, np.float32(-np.inf)))
    for cand in neighbours:
        if not np.isfinite(cand):
            continue
        err = abs(Fraction(float(cand)) - q)
        if err < best_err or (err == best_err and int(cand.view(np.uint32)) % 2 == 0):
            best, best_err = cand, err
    return np.float32(best)


def decimal_to_float32(text: str) -> np.float32:
    """Correctly rounded decimal -> binary32, as a C compiler parses ``<text>f``."""
    d = float(text)  # correctly rounded binary64; within half a binary64 ulp of the literal
    with np.errstate(over="ignore"):
        f = np.float32(d)
    if not np.isfinite(f):
        if math.isinf(d):
            raise CHeaderError(f"float literal {text!r} overflows float")
        return fraction_to_float32(Fraction(text))  # decides the FLT_MAX boundary exactly
    if float(f) != d:
        # Double rounding can only go wrong when the binary64 value sits exactly on a
        # binary32 midpoint; then the exact decimal decides.
        other = _f32_neighbour(f, d)
        if 2.0 * d == float(f) + float(other):
            return fraction_to_float32(Fraction(text))
    return f


# --------------------------------------------------------------------------------------
# A small parser for C array declarations with initialisers
# --------------------------------------------------------------------------------------

_TOKEN_RE = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<comment>//[^\n]*|/\*.*?\*/)
  | (?P<badcomment>/\*)
  | (?P<pp>\#(?:[^\n\\]|\\.|\\\n)*)
  | (?P<number>(?:0[xX][0-9a-fA-F]*(?:\.[0-9a-fA-F]*)?(?:[pP][+-]?[0-9]+)?
                |(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)[uUlLfF]*)
  | (?P<ident>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<string>"(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*')
  | (?P<punct>[{}\[\]=,;+\-()*&<>:?!~/%|^.])
  | (?P<bad>.)
    """,
    re.VERBOSE | re.DOTALL,
)

_DEFINE_RE = re.compile(r"#\s*define\s+([A-Za-z_][A-Za-z0-9_]*)\s+\(?\s*([0-9]+)[uUlL]*\s*\)?\s*$")

_STDINT_TYPES: dict[str, np.dtype] = {
    f"{sign}int{bits}_t": np.dtype(f"{'u' if sign else 'i'}{bits // 8}")
    for sign in ("", "u")
    for bits in (8, 16, 32, 64)
}


def _int_dtype(type_words: tuple[str, ...]) -> np.dtype | None:
    words = set(type_words)
    for word in type_words:
        if word in _STDINT_TYPES:
            return _STDINT_TYPES[word]
    if "char" in words:
        bits = 8
    elif "short" in words:
        bits = 16
    elif "long" in words:
        bits = 64
    elif words & {"int", "signed", "unsigned"}:
        bits = 32
    else:
        return None
    return np.dtype(f"{'u' if 'unsigned' in words else 'i'}{bits // 8}")


class _Token(NamedTuple):
    kind: str
    text: str
    line: int


class _Literal(NamedTuple):
    negative: bool
    text: str
    line: int


@dataclass(frozen=True)
class CArray:
    """One array declaration read from a header: its C type words, name and values."""

    name: str
    type_words: tuple[str, ...]
    dims: tuple[int, ...]
    values: np.ndarray


def _tokenize(text: str) -> tuple[list[_Token], dict[str, int]]:
    tokens: list[_Token] = []
    defines: dict[str, int] = {}
    line = 1
    for m in _TOKEN_RE.finditer(text):
        kind = m.lastgroup
        chunk = m.group()
        if kind == "ws":
            line += chunk.count("\n")
            continue
        if kind == "bad":
            raise CHeaderError(f"line {line}: unexpected character {chunk!r}")
        if kind == "badcomment":
            raise CHeaderError(f"line {line}: unterminated /* comment")
        if kind == "pp":
            dm = _DEFINE_RE.match(chunk.strip())
            if dm:
                defines[dm.group(1)] = int(dm.group(2), 0)
        elif kind != "comment":
            tokens.append(_Token(kind, chunk, line))  # type: ignore[arg-type]
        line += chunk.count("\n")
    return tokens, defines


_MAX_BRACE_DEPTH = 16


def _parse_initializer(tokens: list[_Token], i: int, depth: int = 1) -> tuple[list, int]:
    """Parse ``{ item, item, ... }`` starting at tokens[i] == '{'; return (items, next i)."""
    if depth > _MAX_BRACE_DEPTH:
        raise CHeaderError(f"line {tokens[i].line}: braces nested deeper than {_MAX_BRACE_DEPTH}")
    items: list = []
    i += 1
    expect_item = True
    while True:
        if i >= len(tokens):
            raise CHeaderError("unterminated initializer: missing '}'")
        tok = tokens[i]
        if tok.text == "}":
            return items, i + 1
        if not expect_item:
            if tok.text != ",":
                raise CHeaderError(f"line {tok.line}: expected ',' or '}}', got {tok.text!r}")
            expect_item = True
            i += 1
            continue
        if tok.text == "{":
            sub, i = _parse_initializer(tokens, i, depth + 1)
            items.append(sub)
        else:
            negative = False
            while i < len(tokens) and tokens[i].text in ("+", "-"):
                negative ^= tokens[i].text == "-"
                i += 1
            if i >= len(tokens) or tokens[i].kind != "number":
                bad = tokens[i].text if i < len(tokens) else "end of file"
                line = tokens[i].line if i < len(tokens) else tok.line
                raise CHeaderError(
                    f"line {line}: unsupported initializer element {bad!r} "
                    "(only numeric literals with an optional sign are understood)"
                )
            items.append(_Literal(negative, tokens[i].text, tokens[i].line))
            i += 1
        expect_item = False


def _fill(items: list, dims: tuple[int | None, ...], where: str) -> list:
    """Flatten a brace list for an object of shape ``dims`` following C's brace elision rules."""
    sub_size = math.prod(d for d in dims[1:] if d is not None) if len(dims) > 1 else 1
    out: list = []
    count = 0
    i = 0
    while i < len(items):
        if dims[0] is not None and count >= dims[0]:
            raise CHeaderError(f"{where}: too many initializers (dimension is {dims[0]})")
        item = items[i]
        if len(dims) == 1:
            if isinstance(item, list):
                if len(item) != 1 or isinstance(item[0], list):
                    raise CHeaderError(f"{where}: braces around a scalar hold one value")
                item = item[0]
            out.append(item)
            i += 1
        elif isinstance(item, list):
            out.extend(_fill(item, dims[1:], where))
            i += 1
        else:
            sub, i = _elide(items, i, dims[1:], where)
            out.extend(sub)
        count += 1
    total = (dims[0] if dims[0] is not None else count) * sub_size
    out.extend([None] * (total - len(out)))
    return out


def _elide(items: list, i: int, dims: tuple[int | None, ...], where: str) -> tuple[list, int]:
    """Initialise one sub-object of shape ``dims`` from a brace-less run of items."""
    out: list = []
    assert dims[0] is not None
    for _ in range(dims[0]):
        if i >= len(items):
            break
        item = items[i]
        if len(dims) == 1:
            if isinstance(item, list):
                out.extend(_fill(item, (1,), where))
            else:
                out.append(item)
            i += 1
        elif isinstance(item, list):
            out.extend(_fill(item, dims[1:], where))
            i += 1
        else:
            sub, i = _elide(items, i, dims[1:], where)
            out.extend(sub)
    size = math.prod(d for d in dims if d is not None)
    out.extend([None] * (size - len(out)))
    return out, i


_INT_LITERAL_RE = re.compile(r"(0[xX][0-9a-fA-F]+|[0-9]+)([uUlL]*)")
_HEX_FLOAT_RE = re.compile(r"0[xX]([0-9a-fA-F]*)(?:\.([0-9a-fA-F]*))?[pP]([+-]?[0-9]+)([fFlL]?)")
# A decimal float needs a point or an exponent: "8f" is not a C literal.
_DEC_FLOAT_RE = re.compile(
    r"((?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[0-9]+[eE][+-]?[0-9]+)([fFlL]?)"
)


def _int_literal(text: str, line: int) -> int | None:
    m = _INT_LITERAL_RE.fullmatch(text)
    if m is None:
        return None
    digits = m.group(1)
    if digits[:2] in ("0x", "0X"):
        return int(digits, 16)
    if len(digits) > 1 and digits[0] == "0":
        if any(c in "89" for c in digits):
            raise CHeaderError(f"line {line}: invalid octal literal {text!r}")
        return int(digits, 8)
    return int(digits)


def _float32_from_literal(lit: _Literal) -> np.float32:
    value = _int_literal(lit.text, lit.line)
    if value is not None:
        f = fraction_to_float32(Fraction(value))
    elif (hm := _HEX_FLOAT_RE.fullmatch(lit.text)) is not None:
        whole, frac, exp, _suffix = hm.groups()
        frac = frac or ""
        if not whole and not frac:
            raise CHeaderError(f"line {lit.line}: bad hexadecimal float {lit.text!r}")
        mantissa = int((whole or "0") + frac, 16)
        q = Fraction(mantissa) * Fraction(2) ** (int(exp) - 4 * len(frac))
        # An unsuffixed hex float is a double constant first; it rounds like any double.
        f = (
            fraction_to_float32(q)
            if _suffix
            else fraction_to_float32(Fraction(_double_or_fail(q, lit)))
        )
    elif (dm := _DEC_FLOAT_RE.fullmatch(lit.text)) is not None:
        digits, suffix = dm.groups()
        if suffix in ("f", "F"):
            f = decimal_to_float32(digits)
        elif suffix in ("l", "L"):
            # long double first; on x86-64 that is 80-bit. The rounding through 64 mantissa
            # bits differs from direct rounding only for pathological digit strings.
            f = fraction_to_float32(Fraction(digits))
        else:
            d = float(digits)
            if math.isinf(d):
                raise CHeaderError(f"line {lit.line}: literal {lit.text!r} overflows double")
            with np.errstate(over="ignore"):
                f = np.float32(d)  # a double constant converted to float: C's double rounding
            if not np.isfinite(f):
                raise CHeaderError(f"line {lit.line}: literal {lit.text!r} overflows float")
    else:
        raise CHeaderError(f"line {lit.line}: not a numeric literal: {lit.text!r}")
    return np.float32(-f) if lit.negative else f


def _double_or_fail(q: Fraction, lit: _Literal) -> float:
    try:
        return float(q)
    except OverflowError as exc:
        raise CHeaderError(f"line {lit.line}: literal {lit.text!r} overflows double") from exc


def _float64_from_literal(lit: _Literal) -> float:
    value = _int_literal(lit.text, lit.line)
    if value is not None:
        d = float(value)
    elif (hm := _HEX_FLOAT_RE.fullmatch(lit.text)) is not None:
        whole, frac, exp, _suffix = hm.groups()
        frac = frac or ""
        q = Fraction(int((whole or "0") + frac, 16)) * Fraction(2) ** (int(exp) - 4 * len(frac))
        d = float(fraction_to_float32(q)) if _suffix in ("f", "F") else _double_or_fail(q, lit)
    elif (dm := _DEC_FLOAT_RE.fullmatch(lit.text)) is not None:
        digits, suffix = dm.groups()
        d = float(decimal_to_float32(digits)) if suffix in ("f", "F") else float(digits)
    else:
        raise CHeaderError(f"line {lit.line}: not a numeric literal: {lit.text!r}")
    return -d if lit.negative else d


def _convert(values: list, type_words: tuple[str, ...], where: str) -> np.ndarray:
    words = set(type_words)
    if "float" in words or "double" in words:
        dtype = np.dtype(np.float32 if "float" in words else np.float64)
        convert = _float32_from_literal if dtype == np.float32 else _float64_from_literal
    else:
        int_dtype = _int_dtype(type_words)
        if int_dtype is None:
            raise CHeaderError(f"{where}: unsupported element type {' '.join(type_words)!r}")
        dtype = int_dtype
        info = np.iinfo(dtype)

        def convert(lit: _Literal) -> int:
            v = _int_literal(lit.text, lit.line)
            if v is None:
                raise CHeaderError(
                    f"line {lit.line}: {where} is an integer array but holds {lit.text!r}"
                )
            v = -v if lit.negative else v
            if not info.min <= v <= info.max:
                raise CHeaderError(f"line {lit.line}: {v} does not fit {dtype} in {where}")
            return v

    # Big tables repeat few distinct literals (a map has a few dozen); convert each once.
    cache: dict[tuple[bool, str], object] = {(False, "0"): dtype.type(0)}
    out = []
    zero = dtype.type(0)
    for lit in values:
        if lit is None:
            out.append(zero)
            continue
        key = (lit.negative, lit.text)
        value = cache.get(key)
        if value is None:
            value = cache[key] = convert(lit)
        out.append(value)
    return np.array(out, dtype=dtype)


def parse_c_arrays(text: str, defines: Mapping[str, int] | None = None) -> dict[str, CArray]:
    """Every array declaration with a brace initialiser in ``text``, by name.

    Understands comments, preprocessor lines (skipped; ``#define NAME <int>`` is remembered
    for dimensions), storage words such as ``PI_L2``/``static``/``const``, decimal, octal and
    hex integers, decimal and hex floats with or without suffix, signs, unsized first
    dimensions, short rows (zero filled), brace elision and trailing commas. Statements that
    are not array definitions are ignored. Conditional compilation (``#if``/``#ifdef``) is not
    evaluated: every array definition in the text is read.
    """
    tokens, found_defines = _tokenize(text)
    macros = {**found_defines, **(defines or {})}
    arrays: dict[str, CArray] = {}
    i = 0
    n = len(tokens)
    while i < n:
        # Collect one top-level statement: identifiers, then NAME [dims]... = { ... } ;
        words: list[str] = []
        while i < n and tokens[i].kind == "ident":
            words.append(tokens[i].text)
            i += 1
        dims: list[int | None] = []
        while i < n and tokens[i].text == "[" and len(words) >= 2:
            if i + 1 < n and tokens[i + 1].text == "]":
                dims.append(None)
                i += 2
                continue
            if i + 2 < n and tokens[i + 2].text == "]":
                dim_tok = tokens[i + 1]
                if dim_tok.kind == "number":
                    value = _int_literal(dim_tok.text, dim_tok.line)
                    if value is None:
                        raise CHeaderError(f"line {dim_tok.line}: bad array size {dim_tok.text!r}")
                    dims.append(value)
                elif dim_tok.kind == "ident" and dim_tok.text in macros:
                    dims.append(int(macros[dim_tok.text]))
                elif dim_tok.kind == "ident":
                    raise CHeaderError(
                        f"line {dim_tok.line}: array size {dim_tok.text!r} is a macro that is "
                        "not defined in this file (pass defines={...})"
                    )
                else:
                    break
                i += 3
                continue
            break
        if (
            dims
            and len(words) >= 2
            and i + 1 < n
            and tokens[i].text == "="
            and tokens[i + 1].text == "{"
        ):
            name = words[-1]
            if any(d is None for d in dims[1:]):
                raise CHeaderError(f"{name}: only the first dimension may be left empty")
            items, i = _parse_initializer(tokens, i + 1)
            if i >= n or tokens[i].text != ";":
                line = tokens[i].line if i < n else tokens[-1].line
                raise CHeaderError(f"line {line}: expected ';' after the initializer of {name}")
            i += 1
            flat = _fill(items, tuple(dims), name)
            inner = math.prod(d for d in dims[1:] if d is not None) if len(dims) > 1 else 1
            rows = dims[0] if dims[0] is not None else len(flat) // inner
            shape = (rows, *[d for d in dims[1:] if d is not None])
            values = _convert(flat, tuple(words[:-1]), name).reshape(shape)
            arrays[name] = CArray(name, tuple(words[:-1]), shape, values)
            continue
        # Not an array definition: skip to the end of this statement (balanced braces).
        depth = 0
        while i < n:
            t = tokens[i].text
            if t == "{":
                depth += 1
            elif t == "}":
                depth -= 1
                if depth == 0 and (i + 1 >= n or tokens[i + 1].text != ";"):
                    i += 1
                    break  # a function body or similar block ends the statement
            elif t == ";" and depth <= 0:
                i += 1
                break
            i += 1
    return arrays


def read_c_array(
    path: str | Path,
    name: str,
    *,
    dtype: np.dtype | type | None = None,
    columns: int | None = None,
    defines: Mapping[str, int] | None = None,
) -> np.ndarray:
    """The array ``name`` from a header file, checked for element type and row width."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such header")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise CHeaderError(f"{p}: not a text file ({exc})") from exc
    try:
        arrays = parse_c_arrays(text, defines)
    except CHeaderError as exc:
        raise CHeaderError(f"{p}: {exc}") from exc
    if name not in arrays:
        found = ", ".join(sorted(arrays)) or "none"
        raise CHeaderError(f"{p}: no array named {name!r} (arrays found: {found})")
    values = arrays[name].values
    if dtype is not None and values.dtype != np.dtype(dtype):
        raise CHeaderError(
            f"{p}: {name} is {' '.join(arrays[name].type_words)}, expected {np.dtype(dtype)}"
        )
    if columns is not None and (values.ndim != 2 or values.shape[1] != columns):
        raise CHeaderError(f"{p}: {name} has shape {values.shape}, expected (rows, {columns})")
    return values


# --------------------------------------------------------------------------------------
# Map headers (map.h / edt.h)
# --------------------------------------------------------------------------------------


def _int_rows_text(decl: str, grid: np.ndarray) -> str:
    # The firmware's style: one line, rows as {a, b, ...} separated by ", ".
    rows = (", ".join(map(str, row)) for row in grid.tolist())
    return decl + " = {{" + "}, {".join(rows) + "}};"


def _map_provenance(smap: SemanticMap, what: str) -> str:
    res, ox, oy = (c_float_literal(v) for v in (smap.resolution, smap.origin_x, smap.origin_y))
    return (
        f"/* {what} of map {smap.name!r} (sha256 {smap.sha256}), written by cf-groundstation.\n"
        f" * Geometry for MCL_config.h:\n"
        f" *   #define MAX_X {smap.max_x}\n"
        f" *   #define MAX_Y {smap.max_y}\n"
        f" *   #define RESOLUTION {res}\n"
        f" *   #define MCL_origin_x {ox}\n"
        f" *   #define MCL_origin_y {oy}\n"
        f" */\n"
        "#ifndef PI_L2\n"
        "#define PI_L2 /* host build: no GAP9 memory placement */\n"
        "#endif\n"
    )


def map_header_text(smap: SemanticMap, *, provenance: bool = True) -> str:
    """``map.h``: ``PI_L2 uint16_t toy_map [MAX_Y][MAX_X] = {{...}, ...};``.

    With ``provenance=False`` the text has exactly the published firmware file's layout (one
    line, no comment, no final newline); otherwise a comment with the map's identity and the
    MCL_config.h geometry, and a PI_L2 fallback for host builds, come first.
    """
    body = _int_rows_text(f"PI_L2 uint16_t {MAP_ARRAY} [{smap.max_y}][{smap.max_x}]", smap.grid)
    return _map_provenance(smap, "Semantic grid") + body + "\n" if provenance else body


def edt_header_text(smap: SemanticMap, *, provenance: bool = True) -> str:
    """``edt.h``: ``PI_L2 uint8_t toy_edt [MAX_Y][MAX_X] = {{...}, ...};`` (see map_header_text)."""
    body = _int_rows_text(f"PI_L2 uint8_t {EDT_ARRAY} [{smap.max_y}][{smap.max_x}]", smap.edt)
    return _map_provenance(smap, "EDT") + body + "\n" if provenance else body


def export_map_headers(
    smap: SemanticMap, outdir: str | Path, *, provenance: bool = True
) -> tuple[Path, Path]:
    """Write ``map.h`` and ``edt.h`` for the firmware's ``data/`` folder; returns both paths."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    map_path = out / "map.h"
    edt_path = out / "edt.h"
    map_path.write_text(map_header_text(smap, provenance=provenance), encoding="ascii")
    edt_path.write_text(edt_header_text(smap, provenance=provenance), encoding="ascii")
    log.info("wrote %s and %s (%d x %d cells)", map_path, edt_path, smap.max_y, smap.max_x)
    return map_path, edt_path


_NUMERIC_DEFINE_RE = re.compile(
    r"^[ \t]*#[ \t]*define[ \t]+([A-Za-z_][A-Za-z0-9_]*)[ \t]+\(?[ \t]*([+-]?)[ \t]*"
    r"((?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?[fF]?|[0-9]+[eE][+-]?[0-9]+[fF]?"
    r"|0[xX][0-9a-fA-F]+[uUlL]*|[0-9]+[uUlL]*)[ \t]*\)?[ \t]*(?://.*|/\*.*)?$",
    re.MULTILINE,
)


def read_numeric_defines(path: str | Path) -> dict[str, float | int]:
    """``#define NAME <number>`` lines of a C header (e.g. MCL_config.h), as C values.

    Float literals are converted to float32 (``0.05f``) or kept as double (``0.05``) and
    returned as Python floats; integers as ints. Defines with other bodies are skipped.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such header")
    out: dict[str, float | int] = {}
    for m in _NUMERIC_DEFINE_RE.finditer(p.read_text(encoding="utf-8")):
        name, sign, text = m.groups()
        value = _int_literal(text, 0)
        if value is None:
            lit = _Literal(sign == "-", text, 0)
            out[name] = float(_float64_from_literal(lit))
        else:
            out[name] = -value if sign == "-" else value
    return out


def import_map_headers(
    map_h: str | Path,
    edt_h: str | Path,
    *,
    template: SemanticMap | None = None,
    resolution: float | None = None,
    origin_x: float | None = None,
    origin_y: float | None = None,
    name: str | None = None,
    mcl_config: str | Path | None = None,
    defines: Mapping[str, int] | None = None,
) -> SemanticMap:
    """A SemanticMap from the firmware's ``map.h``/``edt.h``.

    The headers hold only the grids. Geometry and the MCL parameters that travel with a map
    (angles, thresholds, classes, config) come from ``template`` (default: the lab map, whose
    values are the firmware's MCL_config.h). ``mcl_config`` (a path to the firmware's
    ``inc/MCL_config.h``) supplies RESOLUTION, MCL_origin_x/y and checks MAX_X/MAX_Y against
    the arrays; explicit keyword arguments override both.
    """
    grid = read_c_array(map_h, MAP_ARRAY, dtype=np.uint16, defines=defines)
    edt = read_c_array(edt_h, EDT_ARRAY, dtype=np.uint8, defines=defines)
    if grid.ndim != 2 or grid.shape != edt.shape:
        raise CHeaderError(f"{MAP_ARRAY} {grid.shape} and {EDT_ARRAY} {edt.shape} differ in shape")
    if mcl_config is not None:
        cfg = read_numeric_defines(mcl_config)
        for key, size in (("MAX_X", grid.shape[1]), ("MAX_Y", grid.shape[0])):
            if key in cfg and int(cfg[key]) != size:
                raise CHeaderError(
                    f"{mcl_config}: {key} is {cfg[key]} but the map arrays have {size}"
                )
        for key in ("RESOLUTION", "MCL_origin_x", "MCL_origin_y"):
            if key not in cfg:
                raise CHeaderError(f"{mcl_config}: no numeric #define {key}")
        resolution = cfg["RESOLUTION"] if resolution is None else resolution
        origin_x = cfg["MCL_origin_x"] if origin_x is None else origin_x
        origin_y = cfg["MCL_origin_y"] if origin_y is None else origin_y
    base = template if template is not None else SemanticMap.lab()
    res = base.resolution if resolution is None else float(np.float32(resolution))
    ox = base.origin_x if origin_x is None else float(np.float32(origin_x))
    oy = base.origin_y if origin_y is None else float(np.float32(origin_y))
    # config holds the constants as the C source writes them (shortest float32 decimals)
    config = dict(base.config)
    if config:
        config["MAX_X"], config["MAX_Y"] = int(grid.shape[1]), int(grid.shape[0])
        for key, given, value in (
            ("RESOLUTION", resolution, res),
            ("MCL_origin_x", origin_x, ox),
            ("MCL_origin_y", origin_y, oy),
        ):
            if given is not None:
                config[key] = float(np.format_float_positional(np.float32(value), unique=True))
    return SemanticMap(
        grid=np.ascontiguousarray(grid),
        edt=np.ascontiguousarray(edt),
        resolution=res,
        origin_x=ox,
        origin_y=oy,
        origin_yaw=base.origin_yaw,
        class_names=base.class_names,
        angles=base.angles,
        conf_th=base.conf_th,
        loc_classes=base.loc_classes,
        config=config,
        name=name or Path(str(map_h)).stem,
    )


# --------------------------------------------------------------------------------------
# Offline input headers (odom.h / scan.h / sem_q.h)
# --------------------------------------------------------------------------------------


def validate_inputs(inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Check an inputs dict (odom, scan, detections) the way the RUN_FROM_FILE build needs it.

    Returns the three arrays as C-contiguous float32. Raises ValueError with the array, row
    and column of the first problem: wrong shape, row count mismatch between odom and scan
    (the firmware indexes both by the odom row), no rows, inf/NaN, a detection count outside
    0..10 or not an integer, or a used slot whose class is not an integer 0..12 (the firmware
    would index its per-class tables out of bounds).
    """
    out: dict[str, np.ndarray] = {}
    for _file, array, width, key in INPUT_HEADERS:
        if key not in inputs:
            raise ValueError(f"inputs have no {key!r} array")
        a = np.asarray(inputs[key])
        if a.dtype != np.float32:
            raise ValueError(f"{key} must be float32 (the firmware's float), got {a.dtype}")
        if a.ndim != 2 or a.shape[1] != width:
            raise ValueError(f"{key} must have shape (rows, {width}), got {a.shape}")
        if a.shape[0] == 0:
            raise ValueError(f"{key} has no rows; {array}[] cannot be empty in C")
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            r, c = (int(x) for x in bad[0])
            raise ValueError(
                f"{key}[{r}][{c}] is {float(a[r, c])!r}: inf/NaN cannot be written as a C literal"
            )
        out[key] = np.ascontiguousarray(a)
    if out["odom"].shape[0] != out["scan"].shape[0]:
        raise ValueError(
            f"odom has {out['odom'].shape[0]} rows but scan has {out['scan'].shape[0]}: the "
            "firmware reads input_scan[i] for every odometry row i"
        )
    det = out["detections"]
    n = det[:, 1]
    bad_n = np.flatnonzero((n != np.floor(n)) | (n < 0) | (n > MAX_DETECTIONS))
    if bad_n.size:
        r = int(bad_n[0])
        raise ValueError(f"detections[{r}][1] (count n) is {float(n[r])!r}, not an integer 0..10")
    slots = det[:, 2:].reshape(-1, MAX_DETECTIONS, 6)
    used = np.arange(MAX_DETECTIONS)[None, :] < n[:, None]
    cls = slots[:, :, 0]
    bad_cls = np.argwhere(used & ((cls != np.floor(cls)) | (cls < 0) | (cls >= NUM_CLASSES)))
    if bad_cls.size:
        r, s = (int(x) for x in bad_cls[0])
        raise ValueError(
            f"detections[{r}] slot {s}: class {float(cls[r, s])!r} is not an integer 0..{NUM_CLASSES - 1}"
        )
    # The published compute_average_range reads one element past its range array for such
    # boxes (FORMAT.md 9); the firmware would still run, so this is only a warning.
    ub = used & (slots[:, :, 3] >= 236.0) & (slots[:, :, 4] >= 189.0)
    if ub.any():
        r, s = (int(x) for x in np.argwhere(ub)[0])
        log.warning(
            "detections[%d] slot %d: box with x2 >= 236 and y2 >= 189 makes the firmware's "
            "compute_average_range read past its array (%d such boxes)",
            r,
            s,
            int(ub.sum()),
        )
    return out


def float_rows_text(array: str, data: np.ndarray, comment: str = "") -> str:
    """``float <array>[][W] = {{ ... },\\n{ ... }};`` with bit-exact float literals."""
    width = data.shape[1]
    flat = [c_float_literal(v) for v in data.reshape(-1).tolist()]
    lines = (
        "{ " + ", ".join(flat[r * width : (r + 1) * width]) + " }" for r in range(data.shape[0])
    )
    head = f"/* {comment} */\n" if comment else ""
    return head + f"float {array}[][{width}] = {{\n" + ",\n".join(lines) + "\n};\n"


def export_inputs_headers(inputs: Mapping[str, np.ndarray], outdir: str | Path) -> dict[str, Path]:
    """Write ``odom.h``, ``scan.h`` and ``sem_q.h`` for the firmware's RUN_FROM_FILE build.

    ``inputs`` holds ``odom`` (R, 7), ``scan`` (R, 89) and ``detections`` (D, 62), float32,
    as in ``<case>.inputs.npz``. Returns {"odom": path, "scan": path, "detections": path}.
    """
    arrays = validate_inputs(inputs)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    notes = {
        "odom": "t_ms, x, y, z, roll, pitch, yaw",
        "scan": "t_ms, 64 front (row-major), 8 right, 8 back, 8 left; metres, 0 = no return",
        "detections": "t_ms, n, 10 x (class, x1, y1, x2, y2, confidence) in a 256x192 image",
    }
    paths: dict[str, Path] = {}
    for file_name, array, _width, key in INPUT_HEADERS:
        data = arrays[key]
        comment = (
            f"{file_name}: {data.shape[0]} rows of {notes[key]}. Written by cf-groundstation "
            "for the Nano-SMCL RUN_FROM_FILE build; every literal is the exact float"
        )
        path = out / file_name
        path.write_text(float_rows_text(array, data, comment), encoding="ascii")
        paths[key] = path
    log.info("wrote offline inputs to %s", out)
    return paths


def import_inputs_headers(
    directory: str | Path,
    *,
    seed: int = FIRMWARE_SEED,
    particle_num: int = FIRMWARE_PARTICLE_NUM,
) -> dict[str, np.ndarray]:
    """Read ``odom.h``, ``scan.h`` and ``sem_q.h`` from ``directory`` into the inputs layout.

    Returns {"odom", "scan", "detections", "meta"} like ``<case>.inputs.npz`` (no ground
    truth). ``meta`` is a 0-d JSON string with ``seed`` and ``particle_num`` (the firmware's
    defaults unless given; the headers do not hold them), the row counts and the source.
    """
    base = Path(directory)
    out: dict[str, np.ndarray] = {}
    for file_name, array, width, key in INPUT_HEADERS:
        path = base / file_name
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing (the RUN_FROM_FILE build needs {file_name})")
        out[key] = np.ascontiguousarray(read_c_array(path, array, dtype=np.float32, columns=width))
    if out["odom"].shape[0] != out["scan"].shape[0]:
        log.warning(
            "odom has %d rows but scan %d: the firmware would read past input_scan",
            out["odom"].shape[0],
            out["scan"].shape[0],
        )
    meta = {
        "case": base.name,
        "source": "firmware headers",
        "seed": int(seed),
        "particle_num": int(particle_num),
        "rows": int(out["odom"].shape[0]),
        "detection_rows": int(out["detections"].shape[0]),
    }
    out["meta"] = np.array(json.dumps(meta, sort_keys=True))
    return out


def save_inputs_npz(inputs: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """Write an inputs dict as ``.npz`` (uncompressed, like the golden files)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **{k: np.asarray(v) for k, v in inputs.items()})
    return p
