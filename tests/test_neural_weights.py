"""Weights resolution and the neural backends' availability: light, no model libraries needed.

These run in the default suite: where the [neural] extra is absent, the backends must say
which package is missing; where it is present but no weights are, which file is missing,
where it was looked for and how to obtain it.
"""

from __future__ import annotations

import io
import os

import pytest

from assetmap import backends
from assetmap.backends import BackendUnavailable, package_missing
from assetmap.config import MapperConfig
from assetmap.weights import (
    WEIGHTS_ENV,
    WeightsMissing,
    WeightsRequest,
    cache_dir,
    locate,
    offline,
    search_dirs,
)


@pytest.fixture
def weight_dirs(tmp_path, monkeypatch):
    env_a, env_b, cache = tmp_path / "a", tmp_path / "b", tmp_path / "xdg"
    for d in (env_a, env_b):
        d.mkdir()
    monkeypatch.setenv(WEIGHTS_ENV, f"{env_a}{os.pathsep}{env_b}")
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    return env_a, env_b, cache / "assetmap" / "weights"


def test_search_order_env_folders_then_cache(weight_dirs):
    env_a, env_b, cache = weight_dirs
    assert search_dirs() == [env_a, env_b, cache] and cache_dir() == cache
    cache.mkdir(parents=True)
    (cache / "m.pt").write_bytes(b"c")
    assert locate("model", "m.pt") == cache / "m.pt"
    (env_b / "m.pt").write_bytes(b"b")
    assert locate("model", "m.pt") == env_b / "m.pt"
    (env_a / "m.pt").write_bytes(b"a")
    assert locate("model", "m.pt") == env_a / "m.pt"
    # A configured bare name is searched the same way; a path with a folder is used as is.
    (env_b / "other.pt").write_bytes(b"o")
    assert locate("model", "m.pt", configured="other.pt") == env_b / "other.pt"
    assert locate("model", "m.pt", configured=env_b / "other.pt") == env_b / "other.pt"


def test_a_missing_file_names_itself_every_place_and_how_to_get_it(weight_dirs, tmp_path):
    env_a, env_b, cache = weight_dirs
    with pytest.raises(WeightsMissing) as e:
        locate("YOLOE promptable weights", "yoloe-11l-seg.pt", obtain="from the release page")
    msg = str(e.value)
    for place in (env_a, env_b, cache):
        assert str(place / "yoloe-11l-seg.pt") in msg
    assert "from the release page" in msg and "nothing is downloaded" in msg
    assert isinstance(e.value, BackendUnavailable) and isinstance(e.value, ValueError)
    # A configured path that does not exist is not silently replaced by a found default.
    (env_a / "yoloe-11l-seg.pt").write_bytes(b"x")
    request = WeightsRequest("w", "yoloe-11l-seg.pt", configured=tmp_path / "mine" / "yoloe.pt")
    assert request.find() is None and request.candidates() == [tmp_path / "mine" / "yoloe.pt"]


def test_offline_sets_the_libraries_switches(monkeypatch):
    for k in ("YOLO_OFFLINE", "HF_HUB_OFFLINE", "YOLO_AUTOINSTALL", "TRANSFORMERS_OFFLINE"):
        monkeypatch.delenv(k, raising=False)
    offline()
    assert os.environ["YOLO_OFFLINE"] == "1" and os.environ["HF_HUB_OFFLINE"] == "1"
    assert os.environ["YOLO_AUTOINSTALL"] == "false"


NEURAL = ("yoloe", "clip", "fused")


def _neural_specs():
    return [s for s in backends.REGISTRY if s.name in NEURAL]


def test_neural_backends_say_what_is_missing(weight_dirs):
    cfg = MapperConfig()
    assert {s.name for s in _neural_specs()} == set(NEURAL)
    for s in _neural_specs():
        avail = backends.availability(s.stage, s.name, cfg)
        assert not avail.ok  # no weights anywhere here
        assert avail.hint
        missing = package_missing("torch", "torchvision", "ultralytics", "open_clip")
        if missing is not None:
            assert "is not installed" in avail.reason and "assetmap[neural]" in avail.hint
        else:
            assert "not found (looked for" in avail.reason and str(weight_dirs[0]) in avail.reason
        with pytest.raises(BackendUnavailable, match=f"{s.stage} backend '{s.name}' cannot load"):
            backends.resolve(s.stage, s.name, cfg)
    # auto never picks a backend that cannot load.
    assert backends.resolve("segmenter", "auto", cfg) == "geometric"
    assert backends.resolve("embedder", "auto", cfg) == "geometric"


def test_info_lists_every_backend_with_why_not(weight_dirs):
    from rich.console import Console

    from assetmap.commands.info import backend_table

    out = io.StringIO()
    Console(file=out, width=400).print(backend_table())
    text = out.getvalue()
    for s in backends.REGISTRY:
        assert s.name in text
    lines = [line for line in text.splitlines() if any(f"│ {n} " in line for n in NEURAL)]
    assert len(lines) == 3 and all(" no " in line for line in lines)
    missing = package_missing("torch")
    assert ("assetmap[neural]" in text) if missing else ("not found (looked for" in text)


def test_neural_config_round_trips(tmp_path):
    import json

    cfg = MapperConfig()
    cfg.segmenter.yoloe.prompted_weights = tmp_path / "yoloe.pt"
    cfg.segmenter.yoloe.tracker.track_buffer = 30
    cfg.retrieval.clip.weights = tmp_path / "clip.safetensors"
    cfg.retrieval.fused.w_clip = 0.7
    path = tmp_path / "config.json"
    path.write_text(json.dumps(cfg.to_dict()))
    assert MapperConfig.load(path) == cfg
    # The seed's tracker parameters are the defaults.
    t = MapperConfig().segmenter.yoloe.tracker
    assert (t.track_high_thresh, t.track_low_thresh, t.new_track_thresh, t.track_buffer, t.match_thresh,
            t.gmc_method, t.with_reid) == (0.35, 0.10, 0.25, 90, 0.75, "sparseOptFlow", False)
    y = MapperConfig().segmenter.yoloe
    assert (y.conf, y.iou, y.imgsz) == (0.8, 0.9, 1024)
    with pytest.raises(ValueError, match="weights must be"):
        cfg.retrieval.fused.__class__(w_clip=0.0, w_geometric=0.0)
