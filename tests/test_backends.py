"""The backend registry: every stage's backends are chosen by name, a missing one is a
clear error, a new one plugs in with no change to the mapper, and a saved config.json
repeats a run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from assetmap import backends
from assetmap.backends import Availability, BackendSpec, BackendUnavailable
from assetmap.config import MapperConfig, preset
from assetmap.io.folder import FolderSource
from assetmap.mapper import Mapper
from assetmap.types import Detection

EMBEDDED = {("segmenter", "geometric"), ("segmenter", "geometric-2d"), ("segmenter", "oracle"),
            ("embedder", "geometric"), ("physics", "pybullet"), ("physics", "none")}


def test_every_registered_backend_reports_availability_and_the_defaults_load():
    cfg = MapperConfig()
    for spec in backends.REGISTRY:
        avail = backends.availability(spec.stage, spec.name, cfg)
        assert isinstance(avail, Availability)
        if (spec.stage, spec.name) in EMBEDDED:
            assert avail.ok, f"{spec.stage}/{spec.name}: {avail.reason}"
        elif not avail.ok:
            assert avail.reason and avail.hint, f"{spec.stage}/{spec.name} says neither why nor how"
    assert backends.resolve("physics", "auto", cfg) == "pybullet"
    assert backends.build("physics", "none", cfg).name == "none"


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match="choose from auto, geometric, geometric-2d, oracle"):
        backends.spec("segmenter", "sam")
    with pytest.raises(ValueError, match="unknown stage"):
        backends.names("tracker")


class _Missing:
    """A backend whose package is not installed."""

    @classmethod
    def availability(cls, config):
        missing = backends.package_missing("surely_not_an_installed_package")
        return Availability(missing is None, f"package {missing!r} is not installed", "pip install it")


class _WholeFrame:
    """A toy segmenter: the middle third of every frame is one object."""

    name = "whole_frame"

    @classmethod
    def availability(cls, config):
        return Availability(True)

    @classmethod
    def from_config(cls, config, context):
        return cls()

    def segment(self, frame, context):
        mask = np.zeros(frame.depth_m.shape, bool)
        h, w = mask.shape
        mask[h // 3: 2 * h // 3, w // 3: 2 * w // 3] = True
        return [Detection(mask, 0.9, label="crate")]


@pytest.fixture
def registry(monkeypatch):
    extra = (BackendSpec("segmenter", "missing", f"{__name__}:_Missing", "test", auto=5),
             BackendSpec("segmenter", "whole_frame", f"{__name__}:_WholeFrame", "test", auto=None))
    monkeypatch.setattr(backends, "REGISTRY", backends.REGISTRY + extra)


def test_an_unavailable_backend_is_a_clear_error_and_auto_skips_it(registry):
    cfg = MapperConfig()
    with pytest.raises(BackendUnavailable, match="surely_not_an_installed_package.*pip install it"):
        backends.resolve("segmenter", "missing", cfg)
    assert backends.resolve("segmenter", "auto", cfg) == "geometric"  # preferred, but cannot load


def test_a_new_segmenter_plugs_in_by_one_registry_line(registry, library, synth_sequence):
    cfg = MapperConfig(settle=None)
    cfg.segmenter.backend = "whole_frame"
    mapper = Mapper(cfg, library)
    for frame in FolderSource(synth_sequence("small_office", seed=1, frames=24), max_frames=4):
        report = mapper.add(frame)
        assert report.detections == 1
    assert mapper.perception.segmenter.name == "whole_frame"
    assert any("crate" in s.label_votes for s in mapper.slots.values())
    assert mapper.finish().metadata["backends"]["segmenter"] == "whole_frame"


def test_oracle_needs_a_synthetic_sequence(library, tmp_path):
    cfg = MapperConfig(settle=None)
    cfg.segmenter.backend = "oracle"
    with pytest.raises(ValueError, match="gt/objects.json"):
        Mapper(cfg, library, backends.BuildContext(library=library, sequence_dir=tmp_path))


def test_config_round_trips_through_json_and_refuses_bad_keys(tmp_path):
    for name in ("default", "fast", "paper"):
        cfg = preset(name)
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(cfg.to_dict()))
        assert MapperConfig.load(path) == cfg
    d = MapperConfig().to_dict()
    d["registration"]["n_yaw_startz"] = 3
    with pytest.raises(ValueError, match="unknown RegistrationConfig key.*n_yaw_startz"):
        MapperConfig.from_dict(d)
    d = MapperConfig().to_dict()
    d["frames"]["stride"] = "two"
    with pytest.raises(ValueError, match="frames.stride: expected an integer"):
        MapperConfig.from_dict(d)


def test_cli_backend_flags_and_config_file(tmp_path):
    from assetmap.commands.pipeline import resolve_config

    cfg = resolve_config("fast", segmenter="oracle", embedder="geometric", physics="pybullet")
    assert cfg.segmenter.backend == "oracle" and cfg.physics == "pybullet" and cfg.explain.k == 3
    assert resolve_config(physics="none").settle is None
    path = tmp_path / "config.json"
    path.write_text(json.dumps(cfg.to_dict()))
    assert resolve_config(config_file=path) == cfg
    with pytest.raises(ValueError, match="unknown embedder backend 'clipx'"):
        resolve_config(embedder="clipx")


def test_mapper_is_a_short_scheduler_without_backend_special_cases():
    source = (Path(__file__).parents[1] / "src" / "assetmap" / "mapper.py").read_text()
    assert len(source.splitlines()) < 200
    assert "isinstance" not in source


@pytest.mark.slow
def test_oracle_segmenter_through_the_cli_is_an_upper_bound(library_dir, synth_sequence, tmp_path):
    """The plug-in path end to end: `assetmap run --segmenter oracle` on the small office."""
    from assetmap.cli import main
    from assetmap.evaluation.inputs import evaluate_map
    from assetmap.types import SceneMap

    seq = synth_sequence("small_office", seed=0)
    rc = main(["run", str(seq), "--assets", str(library_dir), "--out", str(tmp_path / "run"),
               "--segmenter", "oracle", "--poses", "ground_truth", "--stride", "2"])
    assert rc == 0
    scene = SceneMap.load(tmp_path / "run" / "map.json")
    assert scene.metadata["backends"]["segmenter"].startswith("oracle")
    ev, _, _ = evaluate_map(scene, seq)
    assert ev.f1_strict >= 0.8, f"strict F1 {ev.f1_strict:.2f}"
    saved = MapperConfig.load(tmp_path / "run" / "config.json")
    assert saved == replace(saved, segmenter=replace(saved.segmenter, backend="oracle"))
