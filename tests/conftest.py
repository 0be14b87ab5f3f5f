"""Shared fixtures: one procedural library and a few synthetic sequences per session."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def library_dir(tmp_path_factory) -> Path:
    """The procedural library (seed 0), built once per test session."""
    from assetmap.assets.library import build_library

    root = tmp_path_factory.mktemp("library")
    build_library(root, seed=0)
    return root


@pytest.fixture(scope="session")
def library(library_dir):
    from assetmap.assets.library import AssetLibrary

    return AssetLibrary.load(library_dir)


@pytest.fixture(scope="session")
def synth_sequence(tmp_path_factory):
    """``synth_sequence(scene, seed, frames=None, clean=False) -> Path``, cached per session."""
    from assetmap.synth.sensor import SensorConfig
    from assetmap.synth.sequence import SynthConfig, synthesize

    cache: dict[tuple, Path] = {}

    def make(scene: str, seed: int = 0, frames: int | None = None, clean: bool = False) -> Path:
        key = (scene, seed, frames, clean)
        if key not in cache:
            out = tmp_path_factory.mktemp(f"{scene}_{seed}")
            cfg = SynthConfig(scene=scene, seed=seed, previews=False, scene_files=False)
            if clean:
                cfg.sensor = SensorConfig.clean()
            if frames is not None:
                cfg.trajectory.frames = frames
            synthesize(cfg, out)
            cache[key] = out
        return cache[key]

    return make
