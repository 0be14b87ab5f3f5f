"""A run's own reliability: checkpoints that belong to their run, time-based checkpoints,
empty maps written in full, and identical runs writing identical map files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.config import MapperConfig
from assetmap.io.folder import FolderSource
from assetmap.pipeline import run_sequence


def quick_config() -> MapperConfig:
    cfg = MapperConfig(settle=None)
    cfg.fit_every_n_frames = 8
    cfg.checkpoint_every = 6
    cfg.registration.n_yaw_starts = 4
    return cfg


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


@pytest.fixture(scope="module")
def sequences(synth_sequence):
    return synth_sequence("small_office", seed=1, frames=24), synth_sequence("small_office", seed=2, frames=24)


@pytest.fixture(scope="module")
def killed(sequences, library, tmp_path_factory):
    """A run of the first sequence killed after 12 frames (a checkpoint at frame 12)."""
    out = tmp_path_factory.mktemp("killed")
    with pytest.raises(RuntimeError, match="killed"):
        run_sequence(_KilledAfter(FolderSource(sequences[0]), 13), library, quick_config(), out)
    assert (out / "checkpoint.npz").exists() and not (out / "checkpoint.json").exists()
    return out


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_resume_refuses_a_checkpoint_of_another_sequence(killed, sequences, library, tmp_path):
    out = _copy(killed, tmp_path / "run")
    with pytest.raises(ValueError, match="belongs to another run"):
        run_sequence(FolderSource(sequences[1]), library, quick_config(), out, resume=True)


def test_resume_refuses_another_config_stride_or_frame_limit(killed, sequences, library, tmp_path):
    out = _copy(killed, tmp_path / "run")
    other = quick_config()
    other.registration.n_yaw_starts = 6
    with pytest.raises(ValueError, match="config differs"):
        run_sequence(FolderSource(sequences[0]), library, other, out, resume=True)
    with pytest.raises(ValueError, match="another run"):
        run_sequence(FolderSource(sequences[0], stride=2), library, quick_config(), out, resume=True)
    with pytest.raises(ValueError, match="another run"):
        run_sequence(FolderSource(sequences[0], max_frames=20), library, quick_config(), out, resume=True)


def test_resume_refuses_another_library(killed, sequences, library_dir, tmp_path):
    from assetmap.assets.library import AssetLibrary

    out = _copy(killed, tmp_path / "run")
    lib = AssetLibrary.load(_copy(library_dir, tmp_path / "lib"))
    lib.add_mesh("extra_box", lib.mesh(lib.ids[0]), "storage", "box", {}, source="test")
    with pytest.raises(ValueError, match="library differs"):
        run_sequence(FolderSource(sequences[0]), lib, quick_config(), out, resume=True)


def test_resume_refuses_same_length_sequence_with_other_frames(killed, sequences, library, tmp_path):
    """Same folder name, same frame count, other frames: the frame digest catches it."""
    out = _copy(killed, tmp_path / "run")
    seq = _copy(sequences[0], tmp_path / "seq")
    meta = json.loads((seq / "sequence.json").read_text())
    meta["frames"][3]["stamp"] += 0.001
    (seq / "sequence.json").write_text(json.dumps(meta))
    state = _meta(out)
    state["fingerprint"]["source"]["path"] = str(seq)  # as if the checkpoint had been made here
    _rewrite_meta(out, state)
    with pytest.raises(ValueError, match="first 12 frames of this source differ"):
        run_sequence(FolderSource(seq), library, quick_config(), out, resume=True)


def test_a_damaged_checkpoint_is_a_clear_error(killed, sequences, library, tmp_path):
    out = _copy(killed, tmp_path / "run")
    (out / "checkpoint.npz").write_bytes((out / "checkpoint.npz").read_bytes()[:200])
    with pytest.raises(ValueError, match="not a readable assetmap checkpoint"):
        run_sequence(FolderSource(sequences[0]), library, quick_config(), out, resume=True)


def test_checkpoints_are_written_by_time_too(sequences, library, tmp_path):
    cfg = quick_config()
    cfg.checkpoint_every = 0
    cfg.checkpoint_every_s = 1e-9  # every frame
    with pytest.raises(RuntimeError, match="killed"):
        run_sequence(_KilledAfter(FolderSource(sequences[0]), 4), library, cfg, tmp_path)
    assert _meta(tmp_path)["next_frame"] == 3


def test_an_empty_map_writes_every_output(sequences, library, tmp_path):
    result = run_sequence(FolderSource(sequences[0], max_frames=1), library, quick_config(), tmp_path)
    assert result.scene.objects == []
    for name in ("map.json", "map.usda", "map.glb", "topdown.png", "slots.npz", "timings.json", "report.json",
                 "config.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "report.json").read_text())["objects"] == 0
    import trimesh

    assert len(trimesh.load(tmp_path / "map.glb").geometry) == 0


@pytest.mark.slow
def test_identical_runs_write_identical_map_files(sequences, library, tmp_path):
    cfg = MapperConfig()  # settling on: its report must carry no wall-clock time
    cfg.fit_every_n_frames = 8
    a = run_sequence(FolderSource(sequences[0]), library, cfg, tmp_path / "a")
    run_sequence(FolderSource(sequences[0]), library, cfg, tmp_path / "b")
    assert a.scene.objects, "the check needs a non-empty map"
    for name in ("map.json", "report.json", "map.usda"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    timings = json.loads((tmp_path / "a" / "timings.json").read_text())
    assert timings["finish"]["settling"] > 0, "settling's wall time is in timings.json"


def _meta(run_dir) -> dict:
    with np.load(run_dir / "checkpoint.npz") as z:
        return json.loads(z["__state__"].tobytes())


def _rewrite_meta(run_dir, meta: dict) -> None:
    from assetmap.io.atomic import write_npz

    with np.load(run_dir / "checkpoint.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["__state__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    write_npz(run_dir / "checkpoint.npz", arrays)


def _fingerprint(sequences, library):
    from assetmap import checkpoint

    return checkpoint.RunFingerprint.of(FolderSource(sequences[0]), quick_config(), library)


def test_the_checkpoint_thread_writes_the_state_as_it_was_when_saved(sequences, library, tmp_path, monkeypatch):
    import threading

    from assetmap import checkpoint

    fp = _fingerprint(sequences, library)
    mapped_on = threading.Event()
    write = checkpoint.write_npz

    def slow_write(path, arrays):  # a disk that only starts once the next frame has been mapped
        assert mapped_on.wait(10)
        return write(path, arrays)

    monkeypatch.setattr(checkpoint, "write_npz", slow_write)
    writer = checkpoint.Writer(tmp_path / "checkpoint.npz", fp)
    tsdf = np.arange(1000, dtype=np.float32)  # the mapper's own buffer, changed by the next frames
    writer.save(7, checkpoint.FrameDigest(), {"slots": [1, 2]}, {"fusion/tsdf": tsdf})
    tsdf[:] = -1.0  # the next frame integrates before the thread writes
    mapped_on.set()
    writer.close()
    loaded = checkpoint.load(tmp_path / "checkpoint.npz", fp)
    assert loaded.next_frame == 7 and loaded.state == {"slots": [1, 2]}
    assert loaded.arrays["fusion/tsdf"][-1] == 999.0 and loaded.arrays["fusion/tsdf"].dtype == np.float32
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_failed_checkpoint_write_is_raised_by_the_next_save_or_logged_on_the_way_out(sequences, library, tmp_path,
                                                                                       caplog):
    from assetmap import checkpoint

    fp = _fingerprint(sequences, library)
    (tmp_path / "taken").write_text("a file where the run folder should be")
    target = tmp_path / "taken" / "checkpoint.npz"
    writer = checkpoint.Writer(target, fp)
    writer.save(3, checkpoint.FrameDigest(), {}, {"a": np.zeros(3)})  # returns before the write fails
    with pytest.raises(OSError):
        writer.save(6, checkpoint.FrameDigest(), {}, {"a": np.zeros(3)})
    writer.save(9, checkpoint.FrameDigest(), {}, {"a": np.zeros(3)})
    with caplog.at_level("ERROR", logger="assetmap.checkpoint"):
        writer.close(quiet=True)  # another error is already on its way up: this one is logged
    assert "writing the checkpoint" in caplog.text and str(target) in caplog.text
