"""A small, fast, seeded fuzz engine for the companion's hostile-input surfaces.

Why not hypothesis alone: the acceptance of issue 7 asks for 100 000 inputs per surface in the
default tier (1 000 000 in the slow tier) and hypothesis spends far more per example than the
code under test. This engine is a plain loop over a deterministic ``random.Random``: the same
seed and count give the same inputs, so a failure is reproducible from the two numbers the
failure message prints, and the failing input itself is saved under
``out/fuzz-failures/<surface>/`` (one file, ready to be copied into ``tests/fuzz_corpus``).

What it provides:

* :func:`input_count` and :func:`fuzz_seed`: the per-surface count (``FUZZ_INPUTS`` overrides
  it for local runs) and the seed (``FUZZ_SEED``);
* mutation operators on bytes (:func:`mutate_bytes`: bit flips, interesting bytes, deletion,
  insertion, duplication, truncation, splicing) and on text (:func:`mutate_text`: the same on
  lines and tokens, plus hostile tokens such as ``.nan``, ``1e999`` or a YAML alias);
* hostile values by type (:data:`HOSTILE_FLOATS`, :func:`hostile_int`);
* :func:`run_fuzz`: generate -> check per input, count the outcomes, and on the first
  exception raise :class:`FuzzFailureError` naming surface, seed, input index and the input;
* :func:`corpus_files`: the regression corpus of one surface (``tests/fuzz_corpus/<surface>``),
  replayed by the surfaces' own parametrised tests.

Corpus files, one input each, named after what they caught: ``mavlink/<name>.bin`` a datagram
(given to every vehicle of both test fleets); ``bus/<kind>--<name>.txt`` the kind on the first
line, the topic below the fleet root on the second, then the payload (``@NOW@`` becomes the
local mission time); ``config/companion--<name>.yaml`` a companion config and
``config/scenario--<name>.yaml`` a scenario. A failure's saved input has the same format.
"""

from __future__ import annotations

import math
import os
import random
import time
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

T = TypeVar("T")

DEFAULT_INPUTS = 100_000
"""Inputs per surface in the default tier (issue 7's acceptance)."""
SLOW_INPUTS = 1_000_000
"""Inputs per surface in the slow tier."""
DEFAULT_SEED = 7

REPO = Path(__file__).resolve().parents[2]
CORPUS_DIR = REPO / "tests" / "fuzz_corpus"
FAILURE_DIR = REPO / "out" / "fuzz-failures"


def input_count(default: int) -> int:
    """``default`` unless ``FUZZ_INPUTS`` says otherwise (a local run, e.g. 2000 while
    editing); the tests assert that the count they were asked for was reached."""
    raw = os.environ.get("FUZZ_INPUTS", "").strip()
    return int(raw) if raw else default


def fuzz_seed() -> int:
    raw = os.environ.get("FUZZ_SEED", "").strip()
    return int(raw) if raw else DEFAULT_SEED


# -- hostile values ----------------------------------------------------------------------------

HOSTILE_FLOATS: tuple[float, ...] = (
    math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0,
    3.4028234663852886e38, -3.4028234663852886e38, 1.0e38, -1.0e38, 1.1754943508222875e-38,
    1.401298464324817e-45, 1.0e7, -1.0e7, 1.0e9, 2 * math.pi, -2 * math.pi,
    2 * math.pi + 1e-5, math.pi, -math.pi, 65535.0, 1e-300,
)
"""Floats that break arithmetic: non-finite, extremes of float32, denormals, angle edges."""

_INT_RANGES: dict[str, tuple[int, int]] = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-2**15, 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1),
}


def int_range(ctype: str) -> tuple[int, int]:
    """(min, max) of a C integer type name as pymavlink spells it (``uint16_t``)."""
    return _INT_RANGES[ctype]


def hostile_int(rng: random.Random, ctype: str) -> int:
    """An extreme or random value of a C integer type."""
    lo, hi = _INT_RANGES[ctype]
    pick = rng.random()
    if pick < 0.5:
        return rng.choice((lo, hi, 0, 1, lo + 1, hi - 1, hi // 2, (hi // 2) + 1))
    return rng.randint(lo, hi)


def hostile_float(rng: random.Random) -> float:
    if rng.random() < 0.7:
        return rng.choice(HOSTILE_FLOATS)
    return rng.uniform(-1.0, 1.0) * 10.0 ** rng.randint(-10, 38)


# -- mutation operators ------------------------------------------------------------------------

INTERESTING_BYTES = (0x00, 0x01, 0x7F, 0x80, 0xFD, 0xFE, 0xFF)


def mutate_bytes(rng: random.Random, data: bytes, corpus: Sequence[bytes] = (),
                 max_ops: int = 4) -> bytes:
    """``data`` with 1..max_ops random byte-level mutations (never longer than 64 kB)."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, max_ops)):
        op = rng.randrange(9)
        n = len(buf)
        if op == 0 and n:                      # flip one bit
            i = rng.randrange(n)
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1 and n:                    # an interesting byte
            buf[rng.randrange(n)] = rng.choice(INTERESTING_BYTES)
        elif op == 2 and n:                    # a random byte
            buf[rng.randrange(n)] = rng.randrange(256)
        elif op == 3 and n:                    # delete a range
            i = rng.randrange(n)
            del buf[i:i + rng.randint(1, 16)]
        elif op == 4:                          # insert random bytes
            i = rng.randint(0, n)
            buf[i:i] = rng.randbytes(rng.randint(1, 16))
        elif op == 5 and n:                    # duplicate a range
            i = rng.randrange(n)
            buf[i:i] = buf[i:i + rng.randint(1, 64)]
        elif op == 6 and n:                    # truncate
            del buf[rng.randrange(n):]
        elif op == 7 and corpus:               # splice with another input
            other = rng.choice(corpus)
            if other:
                j = rng.randrange(len(other))
                buf[rng.randint(0, n):] = other[j:]
        elif op == 8 and n >= 2:               # swap two bytes
            i, j = rng.randrange(n), rng.randrange(n)
            buf[i], buf[j] = buf[j], buf[i]
    return bytes(buf[:65536])


def mutate_text(rng: random.Random, text: str, tokens: Sequence[str],
                max_ops: int = 3) -> str:
    """``text`` with 1..max_ops line- or token-level mutations; ``tokens`` are the hostile
    tokens of the format (``.nan``, ``1e999``, an alias, a deep nesting...)."""
    lines = text.split("\n")
    for _ in range(rng.randint(1, max_ops)):
        op = rng.randrange(8)
        n = len(lines)
        i = rng.randrange(n) if n else 0
        if op == 0 and n:                      # replace a value after "key:" or in a list
            line = lines[i]
            cut = max(line.rfind(": "), line.rfind("["), line.rfind(", "))
            if cut >= 0:
                step = 1 if line[cut] == "[" else 2
                lines[i] = line[:cut + step] + rng.choice(tokens)
            else:
                lines[i] = line + " " + rng.choice(tokens)
        elif op == 1 and n:                    # replace one number anywhere in the line
            line = lines[i]
            digits = [k for k, c in enumerate(line) if c.isdigit()]
            if digits:
                k = rng.choice(digits)
                end = k
                while end < len(line) and (line[end].isdigit() or line[end] in ".e-+"):
                    end += 1
                lines[i] = line[:k] + rng.choice(tokens) + line[end:]
        elif op == 2 and n:                    # delete a line
            del lines[i]
        elif op == 3 and n:                    # duplicate a line
            lines.insert(i, lines[i])
        elif op == 4 and n >= 2:               # swap two lines
            j = rng.randrange(n)
            lines[i], lines[j] = lines[j], lines[i]
        elif op == 5 and n:                    # change the indentation
            line = lines[i]
            lines[i] = (" " * rng.choice((0, 1, 2, 3, 4, 8))) + line.lstrip()
        elif op == 6:                          # insert a hostile line
            lines.insert(i, rng.choice(tokens))
        elif op == 7 and n:                    # byte-level damage to one line
            raw = mutate_bytes(rng, lines[i].encode(), max_ops=2)
            lines[i] = raw.decode("utf-8", "replace")
    return "\n".join(lines)


# -- the loop ----------------------------------------------------------------------------------

class FuzzFailureError(AssertionError):
    """An input broke an invariant (or raised): surface, seed, index and the input."""


@dataclass
class FuzzReport(Generic[T]):
    """What one fuzz run did: inputs checked, outcome counts, wall time."""

    surface: str
    seed: int
    inputs: int = 0
    wall_s: float = 0.0
    outcomes: Counter[str] = field(default_factory=Counter)

    def summary(self) -> str:
        top = ", ".join(f"{k} {v}" for k, v in self.outcomes.most_common(8))
        return (f"fuzz {self.surface}: {self.inputs} inputs, seed {self.seed}, "
                f"{self.wall_s:.1f} s wall; {top}")


def save_failure(surface: str, seed: int, index: int, data: bytes, suffix: str) -> Path:
    """Keep a failing input for a corpus file (``out/`` is not in git)."""
    folder = FAILURE_DIR / surface
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"seed{seed}-input{index}{suffix}"
    path.write_bytes(data)
    return path


def run_fuzz(surface: str, count: int, seed: int, generate: Callable[[random.Random], T],
             check: Callable[[T], str], to_bytes: Callable[[T], bytes],
             suffix: str = ".bin") -> FuzzReport[T]:
    """Generate and check ``count`` inputs; ``check`` returns an outcome key for counting
    (``"accepted"``, ``"rejected:schema"``...) and raises on a broken invariant. The first
    failure stops the run with a :class:`FuzzFailureError` that says how to reproduce it."""
    rng = random.Random(seed)
    report: FuzzReport[T] = FuzzReport(surface, seed)
    started = time.perf_counter()
    for index in range(count):
        case = generate(rng)
        try:
            outcome = check(case)
        except Exception as exc:
            raw = to_bytes(case)
            path = save_failure(surface, seed, index, raw, suffix)
            shown = raw[:400]
            raise FuzzFailureError(
                f"fuzz {surface}: input {index} (FUZZ_SEED={seed}) failed: "
                f"{type(exc).__name__}: {exc}\n  input ({len(raw)} bytes): {shown!r}\n"
                f"  saved: {path}\n{traceback.format_exc()}") from exc
        report.outcomes[outcome] += 1
        report.inputs += 1
    report.wall_s = time.perf_counter() - started
    print(report.summary())
    return report


def corpus_files(surface: str) -> list[Path]:
    """The regression corpus of one surface, sorted (one input per file)."""
    folder = CORPUS_DIR / surface
    return sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
