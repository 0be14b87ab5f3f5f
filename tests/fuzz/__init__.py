"""Mutation fuzzing of every reader: damaged copies of small fixtures, outcomes counted.

``mutate`` damages one file (bit flips, truncation, random headers, token and line
edits), ``targets`` builds one small fixture per reader and reads it back, ``harness``
runs the variants and classifies each outcome (``docs/datasets.md``, "Fuzzing the
readers"). ``test_fuzz.py`` runs 200 variants per reader from a fixed seed in
``make test``; ``benchmarks/fuzz.py`` runs the long campaign.
"""
