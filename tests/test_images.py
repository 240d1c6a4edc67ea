"""Pixel observations: pooled features in row blocks, streamed NPZ members, the infer path."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rewardprop.data.io as rio
from helpers import smooth_dataset
from rewardprop.cli import app
from rewardprop.data.io import read_arrays_npz, read_dataset, write_dataset
from rewardprop.data.pixels import (
    default_pool,
    is_image_array,
    pixel_features,
    pixel_observations,
    release_rows,
)
from rewardprop.errors import DegenerateInputWarning, InputError
from rewardprop.factors import parse_factor_spec
from rewardprop.graph.features import build_layout

runner = CliRunner()


def _images(n: int, side: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 9, side, side), dtype=np.uint8)


def _reference_pool(pixels: np.ndarray, pool: int) -> np.ndarray:
    n, c, h, w = pixels.shape
    blocks = pixels.astype(np.float64).reshape(n, c, h // pool, pool, w // pool, pool)
    return blocks.mean(axis=(3, 5)).reshape(n, -1)


@pytest.mark.parametrize("pool", [1, 2, 4, 8])
def test_pixel_features_are_channel_means_over_squares(pool: int) -> None:
    pixels = _images(37, 16)
    before = pixels.copy()
    # a block of 1,000 bytes is less than one row: every row is its own block
    for block in (1_000, 40_000, 1 << 30):
        got = pixel_features(pixels, pool, block_bytes=block)
        assert got.dtype == np.float32
        assert got.shape == (37, 9 * (16 // pool) ** 2)
        np.testing.assert_allclose(got, _reference_pool(pixels, pool), rtol=0, atol=1e-4)
    np.testing.assert_array_equal(pixels, before)  # the input is never written


def test_pixel_features_from_a_memory_map_and_its_pages_handed_back(tmp_path: Path) -> None:
    pixels = _images(64, 48, seed=1)  # 1.3 MB: memory-mapped by the NPZ reader
    path = tmp_path / "p.npz"
    rio.write_arrays_npz({"pixels": pixels}, path)
    mapped = read_arrays_npz(path, mmap=True)["pixels"]
    assert isinstance(mapped, np.memmap)
    got = pixel_features(mapped, 4, block_bytes=3 * 9 * 48 * 48)
    np.testing.assert_allclose(got, _reference_pool(pixels, 4), atol=1e-4)
    # released pages read back from the file unchanged, through the memmap and a plain view
    release_rows(mapped, 0, 64)
    release_rows(np.asarray(mapped), 0, 64)
    np.testing.assert_array_equal(np.asarray(mapped), pixels)
    release_rows(pixels, 0, 64)  # not a mapping: left alone
    np.testing.assert_array_equal(np.asarray(mapped), pixels)


def test_bad_pool_and_non_images_are_refused_naming_the_field() -> None:
    pixels = _images(5, 12)
    with pytest.raises(InputError, match=r"pixel_pool: 5 does not divide the 12 x 12.*1, 2, 3"):
        pixel_features(pixels, 5)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(InputError, match="pixel_pool"):
            pixel_features(pixels, bad)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="pixels: has shape"):
        pixel_features(np.zeros((5, 9, 4, 4), dtype=np.float32), 2)
    assert is_image_array(pixels)
    assert not is_image_array(pixels.reshape(5, -1))


def test_default_pool_keeps_small_images_whole() -> None:
    assert default_pool((1, 9, 64, 64)) == 4
    assert default_pool((1, 9, 32, 32)) == 4
    assert default_pool((1, 9, 16, 16)) == 1  # 4 x 4 per channel would be too coarse
    assert default_pool((1, 9, 6, 6)) == 1


def test_pixel_observations_pool_and_fall_back(tmp_path: Path) -> None:
    t, _ = smooth_dataset(n=40)
    pixels = _images(40, 32, seed=2)
    data = replace(t, extras={"pixels": pixels, "flat": np.arange(80.0).reshape(40, 2)})
    pooled = pixel_observations(data, "pixels")  # default: pool 4, 8 x 8 per channel
    assert pooled.observations.shape == (40, 9 * 8 * 8)
    assert pooled.next_observations is None
    np.testing.assert_allclose(pooled.observations, _reference_pool(pixels, 4), atol=1e-4)
    np.testing.assert_array_equal(pooled.rewards, data.rewards)
    assert pixel_observations(data, "pixels", 1).observations.shape == (40, 9 * 32 * 32)
    assert pixel_observations(data, "flat").observations.shape == (40, 2)
    with pytest.raises(InputError, match="no array 'nope'"):
        pixel_observations(data, "nope")
    # the paper's per-channel factors apply to the pooled grid, named by row and column
    spec = parse_factor_spec("pixels", pooled.obs_dim, pooled.act_dim)
    assert spec.names[:3] == ["frame0_r", "frame0_g", "frame0_b"]
    obs = pooled.observations.copy()
    obs[:, [0, 1, 64 + 9]] = 7.0  # two constant squares of frame0_r, one of frame0_g
    with pytest.warns(DegenerateInputWarning) as caught:
        build_layout(spec, obs, pooled.actions, None)
    message = str(caught[0].message)
    assert "frame0_r[row 0, col 0], frame0_r[row 0, col 1], frame0_g[row 1, col 1]" in message
    # one factor per column (the default) is named by pixel too, in column order
    fields = pooled.observation_fields
    assert fields is not None and fields[0] == ("frame0_r", 64) and len(fields) == 9
    columns = parse_factor_spec("columns", pooled.obs_dim, pooled.act_dim, fields)
    assert columns.names[64 + 9] == "frame0_g[row 1, col 1]"
    assert columns.names[-2:] == ["action[0]", "action[1]"]
    obs[:, 575] = 3.0  # the last square of frame2_b, named after the earlier ones
    with pytest.warns(DegenerateInputWarning) as caught:
        build_layout(columns, obs, pooled.actions, None)
    message = str(caught[0].message)
    assert message.endswith(
        "frame0_r[row 0, col 0], frame0_r[row 0, col 1], frame0_g[row 1, col 1], "
        "frame2_b[row 7, col 7]"
    )
    # with fields, methodN splits per channel (the preset), as for any Dict observation
    assert parse_factor_spec("method1", pooled.obs_dim, 2, fields).names[:2] == [
        "frame0_r",
        "frame0_g",
    ]
    # fields that are not pixel channels keep the plain names
    plain = parse_factor_spec("columns", 3, 1, (("pos", 2), ("vel", 1)))
    assert plain.names == ["state[0]", "state[1]", "state[2]", "action[0]"]


@pytest.mark.parametrize("shape", [(300, 9, 8, 8), (7,), (4, 3, 2)])
def test_streamed_npz_members_are_the_same_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, shape: tuple[int, ...]
) -> None:
    g = np.random.default_rng(3)
    arrays = {"a": g.integers(0, 255, shape).astype(np.uint8), "b": g.normal(size=(5, 3))}
    buffered, streamed = tmp_path / "buffered.npz", tmp_path / "streamed.npz"
    rio.write_arrays_npz(arrays, buffered)
    monkeypatch.setattr(rio, "STREAM_MIN_BYTES", 64)  # every member at least 64 B streams
    rio.write_arrays_npz(arrays, streamed)
    assert streamed.read_bytes() == buffered.read_bytes()
    back = read_arrays_npz(streamed)
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], v)


def test_infer_on_pooled_pixels_keeps_every_input_array(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    t, true = smooth_dataset(n=240, label_ratio=0.3, seed=5)
    g = np.random.default_rng(0)
    level = (true - true.min()) / np.ptp(true)
    noise = g.normal(0, 8, (240, 9, 32, 32))
    pixels = np.clip(level[:, None, None, None] * 200 + noise, 0, 255).astype(np.uint8)
    src = tmp_path / "pix.npz"
    write_dataset(replace(t, extras={"pixels": pixels}), src)
    monkeypatch.setattr(rio, "STREAM_MIN_BYTES", 1 << 16)  # the pixels stream when written
    out, rep = tmp_path / "out.npz", tmp_path / "r.json"
    args = ["infer", str(src), str(out), "--method", "train", "--observations", "pixels"]
    args += ["--factors", "pixels", "--k", "8", "--no-intervals", "--report", str(rep)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    filled, given = read_dataset(out), read_dataset(src)
    np.testing.assert_array_equal(filled.extras["pixels"], pixels)  # carried bit for bit
    lab = given.labelled_mask
    assert np.array_equal(filled.rewards[lab], given.rewards[lab])  # given rewards untouched
    hidden = ~lab
    assert np.corrcoef(filled.rewards[hidden], true[hidden])[0, 1] > 0.8
    weights = json.loads(rep.read_text())["factor_weights"]
    assert {f"frame{f}_{c}" for f in range(3) for c in "rgb"} <= set(weights)
    res = runner.invoke(app, [*args[:-2], "--pixel-pool", "3"])
    assert res.exit_code == 2
    assert "pixel_pool: 3 does not divide the 32 x 32 images of 'pixels'" in res.output


def test_the_feature_transform_in_row_blocks_gives_the_same_values(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import rewardprop.graph.features as features

    t, _ = smooth_dataset(n=97)
    spec = parse_factor_spec("columns", t.obs_dim, t.act_dim, next_observations=True)
    layout = build_layout(spec, t.observations, t.actions, t.next_observations)
    whole = layout.transform(t.observations, t.actions, t.next_observations)
    monkeypatch.setattr(features, "TRANSFORM_BLOCK_BYTES", 8 * 3)  # rows of 1 or few at a time
    blocks = layout.transform(t.observations, t.actions, t.next_observations)
    assert np.array_equal(whole, blocks)
    expected = (t.observations[:, 1] - layout.mean[1]) / layout.scale[1]
    assert np.array_equal(whole[:, 1], expected)


def test_standardisation_statistics_of_wide_data_in_smaller_blocks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import rewardprop.graph.features as features

    g = np.random.default_rng(7)
    wide = g.normal(3.0, 2.0, size=(500, 40)).astype(np.float32)
    mean, std = features._stats(wide)  # one block
    monkeypatch.setattr(features, "STATS_BLOCK_BYTES", 8 * 40 * 64)  # 64 rows per block
    mean_b, std_b = features._stats(wide)
    np.testing.assert_allclose(mean_b, mean, rtol=1e-12)
    np.testing.assert_allclose(std_b, std, rtol=1e-12)
    np.testing.assert_allclose(mean, wide.astype(np.float64).mean(axis=0), rtol=1e-10)
    monkeypatch.undo()
    # data up to 512 columns (every state dataset here) keeps its 65,536-row blocks, so its
    # statistics are the same, bit for bit, as before the byte bound
    assert features.STATS_BLOCK_BYTES // (8 * 512) >= features.STATS_BLOCK
