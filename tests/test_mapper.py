"""The incremental mapper: bad frames are skipped and counted, runs resume exactly,
and every output file is written and reads back."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap import parallel
from assetmap.config import MapperConfig
from assetmap.io.folder import FolderSource
from assetmap.mapper import Mapper
from assetmap.pipeline import run_sequence
from assetmap.types import Frame, SceneMap


def quick_config() -> MapperConfig:
    cfg = MapperConfig(settle=None)
    cfg.fit_every_n_frames = 8
    cfg.checkpoint_every = 6
    cfg.registration.n_yaw_starts = 4
    return cfg


@pytest.fixture(scope="module")
def short_sequence(synth_sequence):
    return synth_sequence("small_office", seed=1, frames=24)


def test_bad_frames_are_skipped_and_counted(library, short_sequence):
    frames = list(FolderSource(short_sequence, max_frames=4))
    mapper = Mapper(quick_config(), library)
    mapper.add(frames[0])
    nan = frames[1]
    mapper.add(Frame(nan.index, nan.stamp, nan.rgb, np.full_like(nan.depth_m, np.nan), nan.intrinsics,
                     nan.T_world_cam, "nan.png"))
    jumped = frames[2].T_world_cam.copy()
    jumped[0, 3] += 40.0  # far beyond any walking speed between these frames
    mapper.add(Frame(frames[2].index, frames[2].stamp, frames[2].rgb, frames[2].depth_m, frames[2].intrinsics,
                     jumped, "jump.png"))
    mapper.add(frames[3])
    reasons = {k: v for k, v in mapper.skipped.items()}
    assert sum(len(v) for v in reasons.values()) == 2
    assert any("valid depth" in k and v == [1] for k, v in reasons.items())
    assert any("pose jumped" in k and v == [2] for k, v in reasons.items())
    assert mapper.frames_seen == 2


def test_empty_library_is_a_clear_error(tmp_path):
    from assetmap.assets.library import AssetLibrary

    lib = AssetLibrary.create(tmp_path / "empty")
    with pytest.raises(ValueError, match="empty"):
        Mapper(quick_config(), lib)


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_same_map(library, short_sequence, tmp_path):
    cfg = quick_config()
    full = run_sequence(FolderSource(short_sequence), library, cfg, tmp_path / "full")
    # Kill after 12 frames: the checkpoint at frame 12 is on disk.
    killed_dir = tmp_path / "killed"
    with pytest.raises(RuntimeError, match="killed"):
        run_sequence(_KilledAfter(FolderSource(short_sequence), 13), library, cfg, killed_dir)
    assert _checkpoint_meta(killed_dir)["next_frame"] == 12
    resumed = run_sequence(FolderSource(short_sequence), library, cfg, killed_dir, resume=True)
    a = [o.to_dict() for o in full.scene.objects]
    b = [o.to_dict() for o in resumed.scene.objects]
    for o in a + b:
        o["provenance"].pop("frames")  # frames before the checkpoint are kept; same set
    assert len(a) == len(b) and len(a) > 0
    for oa, ob in zip(a, b, strict=True):
        assert oa["asset_id"] == ob["asset_id"]
        np.testing.assert_allclose(oa["T_world_object"], ob["T_world_object"], atol=1e-6)
    assert not (killed_dir / "checkpoint.npz").exists()


@pytest.mark.skipif(not parallel.can_fork(), reason="fits are shared among forked processes on Linux only")
def test_fits_shared_among_processes_give_the_same_map(library, short_sequence):
    frames = list(FolderSource(short_sequence))
    maps = []
    for workers in (1, 2):
        cfg = quick_config()
        cfg.fit_workers = workers
        mapper = Mapper(cfg, library)
        for f in frames:
            mapper.add(f)
        maps.append(mapper.finish())
    a, b = ([(o.asset_id, o.T_world_object.tolist(), np.asarray(o.scale).tolist()) for o in m.objects] for m in maps)
    assert len(a) >= 3 and a == b  # exactly: each slot's fit is seeded by the slot


@pytest.mark.slow
def test_outputs_are_written_and_read_back(library, short_sequence, tmp_path):
    from pxr import Usd, UsdGeom

    result = run_sequence(FolderSource(short_sequence), library, quick_config(), tmp_path)
    loaded = SceneMap.load(tmp_path / "map.json")
    assert len(loaded.objects) == len(result.scene.objects)
    stage = Usd.Stage.Open(str(tmp_path / "map.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    timings = json.loads((tmp_path / "timings.json").read_text())
    assert timings["frames"] == 24 and timings["stages_per_frame"]["segmentation"]["mean_s"] > 0
    assert (tmp_path / "map.glb").stat().st_size > 100
    assert (tmp_path / "topdown.png").read_bytes()[:4] == b"\x89PNG"
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["registration"]["n_yaw_starts"] == 4
    assert MapperConfig.load(tmp_path / "config.json") == quick_config()  # `run --config` repeats it


def _checkpoint_meta(run_dir) -> dict:
    with np.load(run_dir / "checkpoint.npz") as z:
        return json.loads(z["__state__"].tobytes())


class _KilledAfter:
    """A source that dies (like a killed process) when asked for frame ``n``."""

    def __init__(self, source, n: int):
        self.source, self.n = source, n

    def __len__(self) -> int:
        return len(self.source)

    def __getattr__(self, name: str):
        return getattr(self.source, name)

    def __iter__(self):
        for i, frame in enumerate(self.source):
            if i == self.n - 1:
                raise RuntimeError("killed")
            yield frame


def test_an_unreadable_frame_keeps_the_work_done(library, short_sequence, tmp_path):
    import shutil

    seq = tmp_path / "seq"
    shutil.copytree(short_sequence, seq)
    bad = sorted((seq / "depth").glob("*.png"))[9]
    bad.write_bytes(b"not a png")
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="--resume") as err:
        run_sequence(FolderSource(seq), library, quick_config(), out)
    assert bad.name in str(err.value)
    meta = _checkpoint_meta(out)
    assert meta["next_frame"] == 9 and meta["state"]["frames_seen"] == 9


def test_presets_differ_where_they_say():
    from assetmap.config import preset

    paper, fast = preset("paper"), preset("fast")
    assert paper.registration.use_fgr and paper.registration.icp_metric == "point_to_point"
    assert paper.registration.min_fitness == pytest.approx(0.10)
    assert preset("default").registration.min_fitness == pytest.approx(0.35)
    assert fast.settle is None and fast.explain.per_category_k == 0
    with pytest.raises(ValueError, match="unknown preset"):
        preset("nope")
