from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest
import torch

from tedi_core.data.augment import Mirror
from tedi_core.data.dataset import WindowDataset, count_windows, is_validation_file, load_corpus
from tedi_core.data.features import FeatureLayout
from tedi_core.data.normalizer import Normalizer
from tests.helpers.synthetic import write_corpus


@pytest.fixture()
def corpus_dir(tmp_path: Path) -> Path:
    return write_corpus(tmp_path / "motions", clips=12, fps=60.0)


def test_folder_is_read_recursively_and_resampled(corpus_dir: Path, tmp_path: Path) -> None:
    corpus = load_corpus(corpus_dir, fps=30.0, cache_dir=tmp_path / "cache", progress=False)
    assert len(corpus.clips) == 12
    assert sum(c.path.startswith("sub/") for c in corpus.clips) == 6
    first = next(c for c in corpus.clips if c.path == "clip_00.bvh")
    assert first.source_fps == 60.0 and first.source_frames == 40
    assert corpus.features[corpus.clips.index(first)].shape == (20, FeatureLayout(7).channels)
    assert first.labels == {"content": "walk", "style": "s0"}


def test_second_load_comes_from_the_cache_and_is_identical(
    corpus_dir: Path, tmp_path: Path
) -> None:
    cache = tmp_path / "cache"
    t0 = time.perf_counter()
    cold = load_corpus(corpus_dir, cache_dir=cache, progress=False)
    cold_s = time.perf_counter() - t0
    assert len(list(cache.glob("corpus-*.pt"))) == 1
    warm = load_corpus(corpus_dir, cache_dir=cache, progress=False)
    assert [c.path for c in warm.clips] == [c.path for c in cold.clips]
    for a, b in zip(warm.features, cold.features, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert warm.skeleton.names == cold.skeleton.names
    assert cold_s > 0
    # a changed setting or a changed file gives a new cache entry
    load_corpus(corpus_dir, fps=20.0, cache_dir=cache, progress=False)
    assert len(list(cache.glob("corpus-*.pt"))) == 2


def test_split_is_by_file_and_deterministic(corpus_dir: Path, tmp_path: Path) -> None:
    corpus = load_corpus(corpus_dir, cache_dir=tmp_path / "cache", progress=False)
    train, val = corpus.split(0.3)
    assert sorted(train + val) == list(range(12)) and not set(train) & set(val)
    assert val, "a 30% split of 12 files should hold some validation files"
    assert corpus.split(0.3) == (train, val)
    assert all(is_validation_file(corpus.clips[i].path, 0.3) for i in val)


def test_unreadable_files_are_skipped_with_their_reason(corpus_dir: Path, tmp_path: Path) -> None:
    (corpus_dir / "broken.bvh").write_text("HIERARCHY\nROOT x\n{\n")
    corpus = load_corpus(corpus_dir, cache_dir=tmp_path / "cache", progress=False)
    assert len(corpus.clips) == 12
    assert len(corpus.skipped) == 1 and corpus.skipped[0].startswith("broken.bvh:")


def test_empty_folder_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"no \.bvh files"):
        load_corpus(tmp_path, cache_dir=tmp_path / "cache", progress=False)


def test_window_counts() -> None:
    assert count_windows([10, 3, 7], window=5, stride=2) == (2, 17, 3 + 2)


def test_window_dataset_yields_normalised_channel_first_windows(
    corpus_dir: Path, tmp_path: Path
) -> None:
    corpus = load_corpus(corpus_dir, cache_dir=tmp_path / "cache", progress=False)
    norm = Normalizer.fit(list(corpus.features))
    mirror = Mirror.for_skeleton(corpus.skeleton)
    ds = WindowDataset(
        corpus.features,
        window=16,
        stride=4,
        normalizer=norm,
        mirror=mirror,
        top_joints=[0],
        turn_augment=True,
    )
    assert len(ds) == sum(1 for f in corpus.features for _ in range(0, f.shape[0] - 15, 4))
    x = ds[0]
    assert x.shape == (FeatureLayout(7).channels, 16) and x.dtype == torch.float32
    assert torch.isfinite(x).all()
    plain = WindowDataset(corpus.features, window=16, stride=4, normalizer=norm)
    clip, start = plain.index[3]
    torch.testing.assert_close(
        plain[3], norm.normalize(corpus.features[clip][start : start + 16]).T
    )
    with pytest.raises(ValueError, match="at least 1000 frames"):
        WindowDataset(corpus.features, window=1000, stride=1, normalizer=norm)


def test_cmu_folder_at_120_fps_loads_at_30(cmu_files: list[Path], tmp_path: Path) -> None:
    folder = tmp_path / "cmu"
    folder.mkdir()
    for f in cmu_files:
        shutil.copy(f, folder / f.name)
    corpus = load_corpus(folder, fps=30.0, cache_dir=tmp_path / "cache", progress=False)
    assert corpus.skeleton.num_joints == 31
    assert corpus.skeleton.names[corpus.skeleton.root] == "Hips"
    assert [c.source_fps for c in corpus.clips] == [pytest.approx(120.0, rel=1e-3)] * 2
    assert [f.shape[0] for f in corpus.features] == [
        (c.source_frames - 1) // 4 + 1 for c in corpus.clips
    ]
