"""The dataset format: round trip, atomic writes, and a clear error for each kind of damage."""
import json

import numpy as np
import pytest

from conftest import random_dataset
from ltdt_jax.config import ModelConfig
from ltdt_jax.data import (DatasetError, check_compatible, load_dataset, returns_to_go,
                           tile_image_stats, vector_state_stats, write_dataset)


def test_round_trip(tmp_path, dataset):
    path = write_dataset(dataset, tmp_path / "ds")
    back = load_dataset(path)
    for name, arr in dataset.arrays().items():
        np.testing.assert_array_equal(getattr(back, name), arr)
        assert getattr(back, name).dtype == arr.dtype
    assert back.sentences == dataset.sentences and back.tasks == dataset.tasks
    assert back.meta["env"] == "synthetic" and back.meta["schema_version"] == 1
    # nothing temporary is left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_uint8_images_and_multi_head_actions_round_trip(tmp_path):
    ds = random_dataset(state_shape=(6, 6, 3), action_heads=(3, 5))
    ds.states = (np.abs(ds.states) * 40).astype(np.uint8)
    back = load_dataset(write_dataset(ds, tmp_path / "img"))
    assert back.states.dtype == np.uint8 and back.actions.shape[-1] == 2


def test_overwrite_is_explicit_and_atomic(tmp_path, dataset):
    write_dataset(dataset, tmp_path / "ds")
    with pytest.raises(FileExistsError, match="overwrite"):
        write_dataset(dataset, tmp_path / "ds")
    dataset.meta["env"] = "second"
    write_dataset(dataset, tmp_path / "ds", overwrite=True)
    assert load_dataset(tmp_path / "ds").meta["env"] == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_returns_to_go_are_scaled_suffix_sums():
    rewards = np.array([[0, 0.5, 1.0, 9.0]], np.float32)
    valid = np.array([[True, True, True, False]])
    np.testing.assert_allclose(returns_to_go(rewards, valid, 2.0), [[0.75, 0.75, 0.5, 0.0]])


def test_tile_image_stats_equal_stats_of_rendered_images():
    rng = np.random.default_rng(0)
    atlas = rng.integers(0, 255, (5, 4, 4, 3)).astype(np.uint8)
    ids = rng.integers(0, 5, (3, 7, 2, 2))
    valid = np.ones((3, 7), bool)
    valid[1, 5:] = False
    mean, std = tile_image_stats(ids, valid, atlas)
    images = atlas[ids[valid]].transpose(0, 1, 3, 2, 4, 5).reshape(-1, 8, 8, 3).astype(np.float64)
    np.testing.assert_allclose(mean, images.mean(0), rtol=1e-5)
    np.testing.assert_allclose(std, images.std(0) + 1e-6, rtol=1e-4, atol=1e-4)


def test_a_constant_feature_gets_std_one_so_a_change_stays_small():
    """MetaWorld's peg height is 0.1 in every assembly state and 0.11 on the hammer task: with the
    old std + 1e-6 the assembly agents read it there as 10,000."""
    rng = np.random.default_rng(0)
    states = np.concatenate([rng.normal(size=(2, 5, 2)), np.full((2, 5, 1), 0.1)], -1).astype(np.float32)
    valid = np.ones((2, 5), bool)
    mean, std = vector_state_stats(states, valid)
    assert std[2] == 1.0 and mean[2] == pytest.approx(0.1)
    np.testing.assert_allclose(std[:2], states[valid][:, :2].std(0) + 1e-6, rtol=1e-5)
    assert abs((0.11 - mean[2]) / std[2]) < 0.02
    # the same for a pixel that one tile-id cell never changes (every sprite has it)
    atlas = rng.integers(0, 255, (3, 2, 2, 3)).astype(np.uint8)
    atlas[:, 0, 0, 0], atlas[:, 1, 1, 2] = 7, 201  # 201: its variance from the moments is rounding
    _, image_std = tile_image_stats(rng.integers(0, 3, (2, 5, 1, 1)), valid, atlas)
    assert image_std[0, 0, 0] == 1.0 and image_std[1, 1, 2] == 1.0
    assert (np.delete(image_std.ravel(), [0, 3 * 2 + 3 + 2]) > 1).all()


def _corrupt(path, how):
    meta_file = path / "meta.json"
    meta = json.loads(meta_file.read_text())
    if how == "checksum":
        arr = np.load(path / "rewards.npy")
        arr[0, 0] += 1
        np.save(path / "rewards.npy", arr)
    elif how == "missing_file":
        (path / "lang_ids.npy").unlink()
    elif how == "schema":
        meta["schema_version"] = 99
    elif how == "shape":
        meta["arrays"]["states"]["shape"][0] += 1
    elif how == "missing_field":
        del meta["arrays"]["valid"]
    elif how == "bad_ids":
        arr = np.load(path / "lang_ids.npy")
        arr[0, 0] = 1000
        np.save(path / "lang_ids.npy", arr)
        meta["arrays"]["lang_ids"]["sha256"] = __import__("ltdt_jax.data", fromlist=["file_sha256"]).file_sha256(path / "lang_ids.npy")
    elif how == "truncated":
        raw = (path / "states.npy").read_bytes()
        (path / "states.npy").write_bytes(raw[: len(raw) // 2])
    meta_file.write_text(json.dumps(meta))


@pytest.mark.parametrize("how, file, words", [
    ("checksum", "rewards.npy", "checksum"),
    ("missing_file", "lang_ids.npy", "missing"),
    ("schema", "meta.json", "schema_version"),
    ("shape", "states.npy", "shape"),
    ("missing_field", "meta.json", "'valid'"),
    ("bad_ids", "", "lang_ids"),
])
def test_corrupt_dataset_errors_name_file_field_and_problem(tmp_path, dataset, how, file, words):
    path = write_dataset(dataset, tmp_path / "ds")
    _corrupt(path, how)
    with pytest.raises(DatasetError) as err:
        load_dataset(path)
    assert file in str(err.value) and words in str(err.value)


def test_truncated_array_file_is_reported(tmp_path, dataset):
    path = write_dataset(dataset, tmp_path / "ds")
    _corrupt(path, "truncated")
    with pytest.raises(DatasetError, match="states"):
        load_dataset(path, verify_checksums=False)


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="meta.json is missing"):
        load_dataset(tmp_path)


def test_validation_refuses_gaps_in_valid(dataset):
    dataset.valid[0, 1] = False
    with pytest.raises(DatasetError, match="followed only by padding"):
        dataset.validate()


def test_dataset_that_does_not_fit_the_model_is_refused(dataset):
    ok = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8)
    check_compatible(dataset, ok)
    with pytest.raises(DatasetError, match=r"states have shape \(3,\), the model expects \(5,\)"):
        check_compatible(dataset, ModelConfig(state_shape=(5,), action_heads=(4,), lang_dim=8))
    with pytest.raises(DatasetError, match="model has 2 classes"):
        check_compatible(dataset, ModelConfig(state_shape=(3,), action_heads=(2,), lang_dim=8))
    with pytest.raises(DatasetError, match="1 components, the model expects 2"):
        check_compatible(dataset, ModelConfig(state_shape=(3,), action_heads=(4, 4), lang_dim=8))
    with pytest.raises(DatasetError, match="384"):
        check_compatible(dataset, ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=384))


def test_tile_views_keep_image_statistics_beside_the_symbolic_ones(tmp_path):
    from ltdt_jax.data import stats_dict

    rng = np.random.default_rng(1)
    ds = random_dataset(state_shape=(3, 3))
    ds.states = rng.integers(0, 6, ds.states.shape).astype(np.uint8)
    atlas = rng.integers(0, 255, (6, 4, 4, 3)).astype(np.uint8)
    ds.image_mean, ds.image_std = tile_image_stats(ds.states, ds.valid, atlas)
    back = load_dataset(write_dataset(ds, tmp_path / "tiles"))
    np.testing.assert_array_equal(back.image_mean, ds.image_mean)
    symbolic, rendered = stats_dict(back), stats_dict(back, atlas)
    assert symbolic["mean"].shape == (3, 3) and "atlas" not in symbolic
    assert rendered["mean"].shape == (12, 12, 3) and rendered["atlas"] is atlas
    for stats, kept in ((stats_dict(back, normalise=False), symbolic), (stats_dict(back, atlas, normalise=False), rendered)):
        # state_norm="none" (the official MetaWorld code): the same shapes, mean 0 and std 1
        assert stats["mean"].shape == kept["mean"].shape and not stats["mean"].any() and (stats["std"] == 1).all()
