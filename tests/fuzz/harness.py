"""Run mutation variants of a target and classify every outcome.

Each variant damages one file of one fixture (``mutate``), reads the fixture with the
target's loader under a time limit, restores the file, and lands in one outcome:

- ``clean_error``: a ``ValueError`` (the project's error type) whose message names the
  damaged file (its path, or its path inside the fixture; a ROS 2 bag folder counts
  for the files in it);
- ``skip``: the data read is the undamaged data or a part of it, and the reader's own
  counters say what it skipped or dropped;
- ``identical``: the data read is the undamaged data (the damage changed nothing read);
- ``altered``: valid data that differs because a value in a text file changed (a pose
  digit, a depth scale) and every invariant holds;
- ``undetectable``: pixels or geometry changed in a format without a checksum (JPEG
  colour, raw images inside a bag, glTF buffers), every other invariant holding;
- ``unnamed_error``: a ``ValueError`` that does not name the damaged file;
- ``unexpected``: any other exception;
- ``garbage``: accepted output breaking an invariant: non-finite values, frames out of
  order or duplicated, pixels of a PNG that differ without an error;
- ``hang``: the variant ran past the time limit.

The last four are failures.
"""

from __future__ import annotations

import shutil
import signal
import tempfile
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mutate import mutate
from .targets import Fixture, Result, Target

OUTCOMES = ("clean_error", "skip", "identical", "altered", "undetectable", "unnamed_error", "unexpected", "garbage", "hang")
FAILURES = ("unnamed_error", "unexpected", "garbage", "hang")


class Hang(Exception):
    """Raised by the alarm when a variant runs past its time limit."""


@dataclass
class Campaign:
    """Counts of one target's variants, with examples of each outcome."""

    target: str
    n: int
    seed: int
    counts: Counter = field(default_factory=Counter)
    examples: dict[str, list[str]] = field(default_factory=dict)
    seconds: float = 0.0
    slowest_s: float = 0.0

    @property
    def failures(self) -> int:
        return sum(self.counts[k] for k in FAILURES)

    def to_dict(self) -> dict:
        return {"target": self.target, "n": self.n, "seed": self.seed,
                "counts": {k: int(self.counts[k]) for k in OUTCOMES}, "failures": self.failures,
                "seconds": round(self.seconds, 2), "slowest_variant_s": round(self.slowest_s, 3),
                "examples": self.examples}


def _on_alarm(signum: int, frame: object) -> None:
    raise Hang()


def names_file(message: str, path: Path, fixture: Fixture) -> bool:
    """Whether an error message names the damaged file."""
    candidates = [str(path), str(path.relative_to(fixture.root))]
    if fixture.entry.is_dir() and (fixture.entry / "metadata.yaml").exists() and fixture.entry in path.parents:
        candidates.append(str(fixture.entry))  # a ROS 2 bag is its folder
    return any(c in message for c in candidates)


def classify(ref: Result, got: Result, kind: str) -> tuple[str, str]:
    """Outcome of an accepted variant: (outcome, detail). ``kind`` is the damaged file's."""
    if got.garbage:
        return "garbage", got.garbage
    if len(set(got.contents)) != len(got.contents):
        return "garbage", "duplicated frames accepted"
    position = {c: k for k, c in enumerate(ref.contents)}
    matched = [position[c] for c in got.contents if c in position]
    if any(b <= a for a, b in zip(matched, matched[1:], strict=False)):
        return "garbage", "frames reordered"
    unmatched = len(got.contents) - len(matched)
    if unmatched and kind == "png":
        return "garbage", f"{unmatched} frames with pixels that differ, no error"
    if got.items == ref.items:
        return ("skip", "data unchanged, repairs counted") if got.skips > ref.skips else ("identical", "")
    subset = unmatched == 0 and len(got.contents) < len(ref.contents)
    if subset and got.skips > ref.skips:
        return "skip", f"{len(ref.contents) - len(got.contents)} frames skipped, counted"
    if kind in ("jpeg", "nochecksum") and (unmatched or not got.contents):
        return "undetectable", "payload changed in a format without a checksum"
    return "altered", "valid data, values changed"


def run_variant(fixture: Fixture, ref: Result, path: Path, kind: str, data: bytes, scratch: Path,
                time_limit_s: float) -> tuple[str, str]:
    """Write ``data`` over ``path``, read the fixture, restore the file; (outcome, detail)."""
    original = path.read_bytes()
    path.write_bytes(data)
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, time_limit_s)
    try:
        got = fixture.load(fixture.entry, scratch)
    except Hang:
        return "hang", f"over {time_limit_s:g} s"
    except ValueError as e:
        msg = str(e)
        return ("clean_error" if names_file(msg, path, fixture) else "unnamed_error"), msg[:300]
    except Exception as e:  # the harness counts every other exception: that is its purpose
        return "unexpected", f"{type(e).__name__}: {str(e)[:300]}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        path.write_bytes(original)
    return classify(ref, got, kind)


def run_campaign(target: Target, n: int, seed: int = 0, workdir: Path | None = None, time_limit_s: float = 10.0,
                 examples_per_outcome: int = 3) -> Campaign:
    """Build the target's fixtures in ``workdir`` (a temporary folder when None) and run
    ``n`` variants drawn from ``seed`` (the same seed gives the same variants)."""
    import logging

    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix=f"fuzz_{target.name}_")) if own else Path(workdir)
    logging.disable(logging.WARNING)  # readers warn about every repair; the counts say it
    try:
        fixtures = target.build(root / "fixture")
        scratch = root / "scratch"
        scratch.mkdir(parents=True, exist_ok=True)
        refs = [f.load(f.entry, scratch) for f in fixtures]
        for f, r in zip(fixtures, refs, strict=True):
            if r.garbage:
                raise AssertionError(f"{target.name}: the undamaged fixture {f.entry} breaks an invariant: {r.garbage}")
        files = [f.files() for f in fixtures]
        rng = np.random.default_rng([seed, zlib.crc32(target.name.encode())])
        camp = Campaign(target.name, n, seed)
        t0 = time.perf_counter()
        for i in range(n):
            k = int(rng.integers(len(fixtures)))
            path, kind = files[k][int(rng.integers(len(files[k])))]
            data, how = mutate(path.read_bytes(), "text" if kind == "text" else "binary", rng)
            t = time.perf_counter()
            outcome, detail = run_variant(fixtures[k], refs[k], path, kind, data, scratch, time_limit_s)
            camp.slowest_s = max(camp.slowest_s, time.perf_counter() - t)
            camp.counts[outcome] += 1
            shown = camp.examples.setdefault(outcome, [])
            if len(shown) < examples_per_outcome or (outcome in FAILURES and len(shown) < 20):
                shown.append(f"#{i} {path.relative_to(root / 'fixture')} ({how}): {detail}")
        camp.seconds = time.perf_counter() - t0
        return camp
    finally:
        logging.disable(logging.NOTSET)
        if own:
            shutil.rmtree(root, ignore_errors=True)
