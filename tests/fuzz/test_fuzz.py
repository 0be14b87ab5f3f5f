"""200 mutation variants per reader from a fixed seed: no crash, no hang, no garbage,
every error names its file (the long campaign: ``benchmarks/fuzz.py --n 10000``)."""

from __future__ import annotations

import pytest

from fuzz.harness import FAILURES, run_campaign
from fuzz.targets import TARGETS

N_VARIANTS = 200
SEED = 0


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_fuzzed_reader_fails_cleanly(name, tmp_path):
    camp = run_campaign(TARGETS[name], N_VARIANTS, seed=SEED, workdir=tmp_path, time_limit_s=20.0)
    failures = {k: camp.examples.get(k, []) for k in FAILURES if camp.counts[k]}
    assert not failures, f"{name}: {dict(camp.counts)}; failing variants: {failures}"
    assert sum(camp.counts.values()) == N_VARIANTS
    # The damage must mostly be caught: a harness whose variants all read back unchanged tests nothing.
    assert camp.counts["clean_error"] >= N_VARIANTS // 4, dict(camp.counts)


def test_the_oracle_catches_garbage():
    # The classification itself must be able to fail: duplicated, reordered, non-finite
    # and silently changed PNG frames are garbage; a JPEG change is only undetectable.
    from fuzz.harness import classify
    from fuzz.targets import Result

    ref = Result(items=[(0, "a"), (1, "b"), (2, "c")], contents=["a", "b", "c"])
    assert classify(ref, Result(items=list(ref.items), contents=["a", "b", "c"]), "text") == ("identical", "")
    assert classify(ref, Result(items=[(0, "a"), (1, "a")], contents=["a", "a"]), "text")[0] == "garbage"
    assert classify(ref, Result(items=[(0, "b"), (1, "a")], contents=["b", "a"]), "text")[0] == "garbage"
    assert classify(ref, Result(garbage="frame 0: non-finite stamp"), "text")[0] == "garbage"
    changed = Result(items=[(0, "a"), (1, "x"), (2, "c")], contents=["a", "x", "c"])
    assert classify(ref, changed, "png")[0] == "garbage"
    assert classify(ref, changed, "jpeg")[0] == "undetectable"
    assert classify(ref, changed, "text")[0] == "altered"
    assert classify(ref, Result(items=[(0, "a"), (2, "c")], contents=["a", "c"], skips=1), "text")[0] == "skip"
