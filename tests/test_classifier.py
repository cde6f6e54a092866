"""The MLP classifier: training, numpy inference, and the no-pickle model file."""

from __future__ import annotations

import numpy as np
import pytest

from quadfdi.models.classifier import CLASSES, FORMAT, MLP
from quadfdi.models.errors import DataError, ModelFileError

N_FEATURES = 8


def blobs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A separable 5-class problem: Gaussian clusters around well-spaced fixed centres."""
    centres = np.random.default_rng(1234).normal(size=(len(CLASSES), N_FEATURES)) * 3.0
    rng = np.random.default_rng(seed)
    y = rng.integers(0, len(CLASSES), n)
    return centres[y] + rng.normal(size=(n, N_FEATURES)), y


@pytest.fixture(scope="module")
def data():
    X, y = blobs(600, seed=1)
    X_val, y_val = blobs(300, seed=2)
    X_test, y_test = blobs(300, seed=3)
    return X, y, X_val, y_val, X_test, y_test


@pytest.fixture(scope="module")
def trained(data) -> MLP:
    X, y, X_val, y_val, _, _ = data
    return MLP(N_FEATURES, 10).fit(X, y, X_val=X_val, y_val=y_val, seed=0, epochs=60)


@pytest.fixture()
def model_file(trained, tmp_path):
    return trained.save(tmp_path / "mlp.npz")


def rewrite(path, **changes) -> None:
    """Rewrite the npz at ``path`` with arrays replaced (value) or removed (None)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def assert_bad_file(path, *phrases: str) -> None:
    with pytest.raises(ModelFileError) as exc:
        MLP.load(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert "\n" not in msg
    for phrase in phrases:
        assert phrase in msg


# ---------------------------------------------------------------- training


def test_lbfgs_learns_separable_problem(data, trained):
    *_, X_test, y_test = data
    assert trained.accuracy(X_test, y_test) > 0.95


def test_adam_learns_separable_problem(data):
    X, y, X_val, y_val, X_test, y_test = data
    model = MLP(N_FEATURES, 10).fit(X, y, X_val=X_val, y_val=y_val, optimizer="adam", seed=0, epochs=30)
    assert model.accuracy(X_test, y_test) > 0.95


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_training_is_deterministic_for_a_seed(data, optimizer):
    X, y, *_ = data
    runs = [MLP(N_FEATURES, 6).fit(X, y, optimizer=optimizer, seed=7, epochs=10) for _ in range(2)]
    for (w1, b1), (w2, b2) in zip(runs[0].weights, runs[1].weights, strict=True):
        assert np.array_equal(w1, w2) and np.array_equal(b1, b2)
    other = MLP(N_FEATURES, 6).fit(X, y, optimizer=optimizer, seed=8, epochs=10)
    assert not np.array_equal(other.weights[0][0], runs[0].weights[0][0])


def test_training_leaves_global_torch_rng_alone(data):
    import torch

    X, y, *_ = data
    torch.manual_seed(42)
    expected = torch.rand(3)
    torch.manual_seed(42)
    MLP(N_FEATURES, 4).fit(X, y, seed=1, epochs=2)
    assert torch.equal(torch.rand(3), expected)


def test_progress_callback_receives_iteration_and_losses(data):
    X, y, X_val, y_val, _, _ = data
    calls = []
    MLP(N_FEATURES, 4).fit(X, y, X_val=X_val, y_val=y_val, seed=0, epochs=5, progress=lambda *a: calls.append(a))
    assert [c[0] for c in calls] == [1, 2, 3, 4, 5]
    assert all(isinstance(tr, float) and isinstance(va, float) for _, tr, va in calls)
    calls.clear()
    MLP(N_FEATURES, 4).fit(X, y, seed=0, epochs=2, progress=lambda *a: calls.append(a))
    assert [c[2] for c in calls] == [None, None]


def test_early_stopping_keeps_best_validation_weights(data):
    X, y, X_val, y_val, _, _ = data
    # Flip most validation labels so validation loss rises once the model fits the training data.
    y_bad = (y_val + 1) % len(CLASSES)
    model = MLP(N_FEATURES, 6).fit(X, y, X_val=X_val, y_val=y_bad, seed=0, epochs=30, patience=5)
    val_losses = [h[2] for h in model.history]
    best = int(np.argmin(val_losses)) + 1
    assert model.best_iteration == best
    assert len(model.history) == best + 5  # stopped by patience
    p = np.clip(model.predict_proba(X_val)[np.arange(len(y_bad)), y_bad], 1e-300, None)
    assert -np.log(p).mean() == pytest.approx(min(val_losses), rel=1e-9)


def test_class_weight_shifts_decisions_toward_weighted_class(data):
    X, y, *_ = data
    # Overlapping copy of the problem (noisy), so class weights matter.
    Xn = X + np.random.default_rng(5).normal(scale=4.0, size=X.shape)
    plain = MLP(N_FEATURES, 6).fit(Xn, y, seed=0, epochs=40)
    heavy = MLP(N_FEATURES, 6).fit(Xn, y, seed=0, epochs=40, class_weight={"yaw": 20.0})
    assert (heavy.predict(Xn) == 4).sum() > (plain.predict(Xn) == 4).sum()


def test_bad_training_data_rejected(data):
    X, y, *_ = data
    with pytest.raises(DataError, match="shape"):
        MLP(N_FEATURES + 1, 4).fit(X, y, epochs=1)
    with pytest.raises(DataError, match="class indices"):
        MLP(N_FEATURES, 4).fit(X, np.full(len(y), 5), epochs=1)
    X_nan = X.copy()
    X_nan[3, 2] = np.nan
    with pytest.raises(DataError, match="non-finite"):
        MLP(N_FEATURES, 4).fit(X_nan, y, epochs=1)


# ---------------------------------------------------------------- inference


def test_numpy_inference_matches_torch(data, trained):
    import torch

    *_, X_test, _ = data
    with torch.no_grad():
        expected = torch.softmax(trained._net(torch.from_numpy(X_test)), dim=1).numpy()
    np.testing.assert_allclose(trained.predict_proba(X_test), expected, rtol=1e-9, atol=1e-12)
    for row, exp_row in zip(X_test[:20], expected[:20], strict=True):
        np.testing.assert_allclose(trained.predict_proba_one(row), exp_row, rtol=1e-9, atol=1e-12)


def test_probabilities_sum_to_one(data, trained):
    *_, X_test, _ = data
    p = trained.predict_proba(X_test)
    assert p.shape == (len(X_test), len(CLASSES))
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    assert trained.predict_proba_one(X_test[0]).shape == (len(CLASSES),)


def test_nan_row_gives_nan_probabilities(trained):
    assert np.isnan(trained.predict_proba_one(np.full(N_FEATURES, np.nan))).all()


def test_wrong_row_length_rejected(trained):
    with pytest.raises(DataError, match="shape"):
        trained.predict_proba_one(np.zeros(N_FEATURES + 1))
    with pytest.raises(DataError, match="shape"):
        trained.predict_proba(np.zeros((3, N_FEATURES - 1)))


def test_untrained_model_refuses_to_predict():
    with pytest.raises(RuntimeError, match="not trained"):
        MLP(N_FEATURES, 4).predict_proba_one(np.zeros(N_FEATURES))


def test_multiple_hidden_layers(data):
    X, y, X_val, y_val, X_test, y_test = data
    model = MLP(N_FEATURES, [8, 6]).fit(X, y, X_val=X_val, y_val=y_val, seed=0, epochs=40)
    assert model.layer_sizes == (N_FEATURES, 8, 6, 5)
    assert model.accuracy(X_test, y_test) > 0.95
    np.testing.assert_allclose(model.predict_proba_one(X_test[0]), model.predict_proba(X_test[:1])[0])


def test_confusion_matrix(data, trained):
    *_, X_test, y_test = data
    c = trained.confusion(X_test, y_test)
    assert c.shape == (5, 5) and c.dtype.kind == "i"
    assert c.sum() == len(y_test)
    np.testing.assert_array_equal(c.sum(axis=1), np.bincount(y_test, minlength=5))
    assert np.trace(c) / c.sum() == pytest.approx(trained.accuracy(X_test, y_test))


# ---------------------------------------------------------------- files


def test_save_load_round_trip_identical_predictions(data, trained, model_file):
    *_, X_test, _ = data
    loaded = MLP.load(model_file)
    assert loaded.layer_sizes == trained.layer_sizes
    np.testing.assert_array_equal(loaded.predict_proba(X_test), trained.predict_proba(X_test))
    np.testing.assert_array_equal(loaded.predict_proba_one(X_test[0]), trained.predict_proba_one(X_test[0]))
    assert loaded.info["optimizer"] == "lbfgs"


def test_feature_names_round_trip(data, tmp_path):
    X, y, *_ = data
    names = [f"r{i}" for i in range(N_FEATURES)]
    model = MLP(N_FEATURES, 4, feature_names=names).fit(X, y, seed=0, epochs=2)
    assert MLP.load(model.save(tmp_path / "m.npz")).feature_names == tuple(names)


def test_saved_file_needs_no_pickle(model_file):
    with np.load(model_file, allow_pickle=False) as z:
        assert str(z["format"]) == FORMAT
        assert all(z[k].dtype != object for k in z.files)


def test_missing_file(tmp_path):
    assert_bad_file(tmp_path / "absent.npz", "no such file")


def test_not_an_npz(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_text("this is not a model\n")
    assert_bad_file(path, "not a readable .npz")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.npz"
    path.write_bytes(b"")
    assert_bad_file(path, "not a readable .npz")


def test_plain_npy_is_not_a_model(tmp_path):
    path = tmp_path / "array.npy"
    np.save(path, np.zeros(3))
    assert_bad_file(path, "not an .npz")


def test_truncated_file(model_file):
    data = model_file.read_bytes()
    model_file.write_bytes(data[: len(data) // 2])
    assert_bad_file(model_file, "not a readable .npz")


def test_wrong_version(model_file):
    rewrite(model_file, format=np.array("quadfdi-mlp/99"))
    assert_bad_file(model_file, "format version", "quadfdi-mlp/99")


def test_missing_array(model_file):
    rewrite(model_file, W1=None)
    assert_bad_file(model_file, "missing array 'W1'")


def test_wrong_shape(model_file):
    rewrite(model_file, W0=np.zeros((3, 4)))
    assert_bad_file(model_file, "'W0'", "shape (3, 4)")


def test_nan_weights(model_file):
    with np.load(model_file) as z:
        b1 = z["b1"].copy()
    b1[2] = np.nan
    rewrite(model_file, b1=b1)
    assert_bad_file(model_file, "'b1'", "non-finite")


def test_wrong_dtype(model_file):
    with np.load(model_file) as z:
        w0 = z["W0"]
    rewrite(model_file, W0=np.zeros(w0.shape, dtype=np.int64))
    assert_bad_file(model_file, "'W0'", "dtype int64")


def test_object_array_refused(model_file):
    rewrite(model_file, info=np.array([{"evil": 1}], dtype=object))
    assert_bad_file(model_file, "not a readable .npz")


def test_inconsistent_architecture(model_file):
    rewrite(model_file, layer_sizes=np.array([N_FEATURES, 10, 4]))
    assert_bad_file(model_file, "layer_sizes")


def test_wrong_classes(model_file):
    rewrite(model_file, classes=np.array(["none", "a", "b", "c", "d"]))
    assert_bad_file(model_file, "classes")


def test_unexpected_array(model_file):
    rewrite(model_file, W9=np.zeros(2))
    assert_bad_file(model_file, "unexpected", "W9")
