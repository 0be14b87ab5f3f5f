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
