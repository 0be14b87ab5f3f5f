"""Label canonicalisation: alias table, substring rules, embedding fallback."""

from __future__ import annotations

import numpy as np
import pytest

from assetmap.evaluation.labels import (
    LabelCanonicalizer,
    LabelConfig,
    canonical_label,
    normalize_label,
)


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        ("couch", "chair"), ("Sofa", "chair"), ("stool", "chair"), ("barstool", "chair"),
        ("bench", "chair"), ("office chair", "chair"), ("lounge chair", "chair"), ("armchair", "chair"),
        ("desk", "table"), ("side table", "table"), ("round table", "table"), ("high-top table", "table"),
        ("coffee table", "table"), ("square table", "table"),
        ("phone booth", "door"), ("elevator", "door"),
        ("cabinet", "storage"), ("drawer", "storage"), ("shelf", "storage"), ("bookshelf", "storage"),
        ("bookcase", "storage"),
    ],
)
def test_alias_table(raw, expected):
    assert canonical_label(raw) == expected


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        ("Steelbook desk chair", "chair"),  # head noun last: a chair, not a desk
        ("OfficeChair_03", "chair"),
        ("chairs", "chair"),
        ("wooden benches", "chair"),
        ("glass door 2", "door"),
        ("large conference-table", "table"),
        ("table lamp", "other"),  # a lamp, though it contains "table"
        ("tablet", "other"),  # "table" must end on a word boundary
        ("metal filing cabinet", "storage"),
        ("potted plant", "other"),
        ("", "other"),
        ("zebra", "other"),
    ],
)
def test_substring_rules(raw, expected):
    assert canonical_label(raw) == expected


def test_normalize_label():
    assert normalize_label("OfficeChair_03") == "office chair 03"
    assert normalize_label("  High-Top   TABLE ") == "high top table"


def test_configurable_classes_and_extra_aliases():
    # A class named like an alias wins over the alias.
    assert canonical_label("sofa", classes=("sofa", "chair")) == "sofa"
    assert canonical_label("sofa") == "chair"
    assert canonical_label("pod", extra_aliases={"pod": "door"}) == "door"
    assert canonical_label("pod") == "other"
    # Extra aliases override the built-in table.
    assert canonical_label("bench", extra_aliases={"bench": "table"}) == "table"


def _bag_of_letters(text: str) -> np.ndarray:
    v = np.zeros(26)
    for ch in text.lower():
        if "a" <= ch <= "z":
            v[ord(ch) - 97] += 1.0
    return v if v.any() else np.ones(26)


def test_embedding_fallback_only_after_rules_and_above_threshold():
    calls = []

    def embed(text: str) -> np.ndarray:
        calls.append(text)
        return _bag_of_letters(text)

    canon = LabelCanonicalizer(LabelConfig(min_similarity=0.9), embed)
    # A typo no rule catches: the letters of "chiar" are those of "chair" (similarity 1).
    assert canon("chiar") == "chair"
    # Rules answer first: the embedder is not consulted for a known alias.
    n = len(calls)
    assert canon("barstool") == "chair" and len(calls) == n
    # Nothing close enough: other.
    assert canon("xyzzy") == "other"
    strict = LabelCanonicalizer(LabelConfig(min_similarity=1.01), embed)
    assert strict("chiar") == "other"
    # Without an embedder the typo is not recognised.
    assert canonical_label("chiar") == "other"


def test_embedder_returning_zero_vector_is_an_error():
    canon = LabelCanonicalizer(embed=lambda text: np.zeros(4))
    with pytest.raises(ValueError, match="embedder"):
        canon("qqq")


def test_is_canonical():
    canon = LabelCanonicalizer()
    assert canon.is_canonical("chair") and canon.is_canonical("storage")
    assert not canon.is_canonical("other") and not canon.is_canonical("barstool")
