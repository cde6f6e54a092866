"""The fault classifier: a small tanh MLP over one tick's feature vector, 5 classes.

Architecture ``n_in -> n_hidden (tanh) [-> n_hidden2 (tanh) ...] -> 5 (softmax)``. The paper's
baseline is 4-10-5; the product uses the same shape on a wider feature vector (e.g. 27-16-5).

Training (`MLP.fit`) runs in torch, in float64, on the CPU. The paper trained with scaled
conjugate gradient, which torch does not ship; the closest available method is full-batch
L-BFGS with a strong-Wolfe line search (``optimizer="lbfgs"``, the default: a quasi-Newton
full-batch method like SCG, with no learning rate to tune). Minibatch Adam (``optimizer="adam"``)
is the alternative for data sets too large for full-batch passes. The loss is cross-entropy,
weighted per sample (``sample_weight``) and/or per class (``class_weight``), plus an L2 penalty
``0.5 * weight_decay * sum(W**2)`` on the weight matrices (not the biases). Inputs are
standardised inside the network during training (mean/std of the training set); the
standardisation is folded into the first layer on export, so the stored model is plain layers.
A run is deterministic for a given seed, thread count (``threads``, default 1) and torch build:
the seed drives the weight initialisation and Adam's shuffling through a forked RNG, so the
caller's global torch RNG is left untouched.

Inference never touches torch: after training (or loading) the weights are plain float64 numpy
arrays. `MLP.predict_proba` handles a batch; `MLP.predict_proba_one` is the streaming path for
one row (a few microseconds: two BLAS matrix-vector products and a pure-Python softmax, since
numpy's per-call overhead dominates on 5 elements).

Files are ``.npz`` archives written with `numpy.savez` and read with ``allow_pickle=False``: no
pickle anywhere. `MLP.load` checks format version, class list, architecture, every array's
shape, dtype and finiteness, and raises `ModelFileError` with one line naming the file and the
problem.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from quadfdi.core.names import CLASSES
from quadfdi.models.errors import DataError, ModelFileError

N_CLASSES = len(CLASSES)
FORMAT = "quadfdi-mlp/1"
_MAX_WIDTH = 100_000  # sanity bound on a layer width read from a file

ProgressCallback = Callable[[int, float, float | None], object]


class MLP:
    """A tanh multilayer perceptron with a 5-way softmax output.

    ``MLP(n_in, hidden)`` makes an untrained model; `fit` trains it in place. ``hidden`` is one
    width (one hidden layer) or a sequence of widths. ``feature_names``, if given, are stored in
    the file so a consumer can check it feeds the features in the trained order.

    After `fit` the attributes ``history`` (list of ``(iteration, train_loss, val_loss|None)``)
    and ``best_iteration`` describe the run; ``info`` is a JSON-able dict saved with the model.
    """

    def __init__(self, n_in: int, hidden: int | Sequence[int] = 16, *, feature_names: Sequence[str] | None = None):
        hidden_t = (hidden,) if isinstance(hidden, int | np.integer) else tuple(hidden)
        sizes = (n_in, *hidden_t, N_CLASSES)
        if not hidden_t:
            raise ValueError("MLP needs at least one hidden layer")
        for s in sizes:
            if isinstance(s, bool) or not isinstance(s, int | np.integer) or not 1 <= s <= _MAX_WIDTH:
                raise ValueError(f"MLP layer sizes must be integers in 1..{_MAX_WIDTH}, got {sizes}")
        self.layer_sizes: tuple[int, ...] = tuple(int(s) for s in sizes)
        if feature_names is not None:
            feature_names = tuple(str(f) for f in feature_names)
            if len(feature_names) != n_in:
                raise ValueError(f"{len(feature_names)} feature names for {n_in} inputs")
        self.feature_names: tuple[str, ...] | None = feature_names
        self._weights: list[np.ndarray] | None = None  # W_i, shape (out, in)
        self._biases: list[np.ndarray] | None = None  # b_i, shape (out,)
        self._net = None  # the trained torch module (not saved; for checks against the export)
        self.history: list[tuple[int, float, float | None]] = []
        self.best_iteration: int | None = None
        self.info: dict = {}

    # ------------------------------------------------------------------ properties

    @property
    def n_in(self) -> int:
        return self.layer_sizes[0]

    @property
    def hidden(self) -> tuple[int, ...]:
        return self.layer_sizes[1:-1]

    @property
    def trained(self) -> bool:
        return self._weights is not None

    @property
    def weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Copies of the layers as ``(W, b)`` pairs, W of shape (out, in)."""
        self._require_trained()
        return [(w.copy(), b.copy()) for w, b in zip(self._weights, self._biases, strict=True)]

    def __repr__(self) -> str:
        arch = "-".join(str(s) for s in self.layer_sizes)
        return f"MLP({arch}, {'trained' if self.trained else 'untrained'})"

    @classmethod
    def from_weights(
        cls, layers: Sequence[tuple[np.ndarray, np.ndarray]], *, feature_names: Sequence[str] | None = None
    ) -> MLP:
        """Build a trained model from ``(W, b)`` pairs (W of shape (out, in)); last layer has 5 outputs."""
        if len(layers) < 2:
            raise ValueError("MLP needs at least one hidden layer")
        ws = [np.array(w, dtype=np.float64) for w, _ in layers]
        bs = [np.array(b, dtype=np.float64) for _, b in layers]
        sizes = [ws[0].shape[1] if ws[0].ndim == 2 else -1] + [w.shape[0] for w in ws]
        model = cls(sizes[0], sizes[1:-1], feature_names=feature_names)
        if model.layer_sizes[-1] != sizes[-1]:
            raise ValueError(f"last layer has {sizes[-1]} outputs, expected {N_CLASSES}")
        model._set_weights(ws, bs)
        return model

    def _set_weights(self, ws: list[np.ndarray], bs: list[np.ndarray]) -> None:
        sizes = self.layer_sizes
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            if w.shape != (sizes[i + 1], sizes[i]) or b.shape != (sizes[i + 1],):
                raise ValueError(f"layer {i} has shapes {w.shape}/{b.shape}, expected {(sizes[i + 1], sizes[i])}")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise ValueError(f"layer {i} holds non-finite weights")
        self._weights = [np.ascontiguousarray(w, dtype=np.float64) for w in ws]
        self._biases = [np.ascontiguousarray(b, dtype=np.float64) for b in bs]
        # Streaming fast path: hidden layers as numpy arrays, the output layer also as Python lists.
        self._hidden_layers = list(zip(self._weights[:-1], self._biases[:-1], strict=True))
        self._w_out = self._weights[-1]
        self._b_out = self._biases[-1].tolist()

    def _require_trained(self) -> None:
        if self._weights is None:
            raise RuntimeError("MLP is not trained: call fit() or MLP.load()")

    # ------------------------------------------------------------------ inference (numpy only)

    def predict_proba(self, X) -> np.ndarray:
        """Class probabilities, shape (N, 5), for a batch X of shape (N, n_in) (or one row (n_in,))."""
        self._require_trained()
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.n_in:
            raise DataError(f"features have shape {X.shape}, expected (N, {self.n_in})")
        h = X
        for w, b in self._hidden_layers:
            h = np.tanh(h @ w.T + b)
        z = h @ self._w_out.T + self._biases[-1]
        z -= z.max(axis=1, keepdims=True)
        np.exp(z, out=z)
        z /= z.sum(axis=1, keepdims=True)
        return z

    def predict_proba_one(self, x) -> np.ndarray:
        """Class probabilities, shape (5,), for one feature row of shape (n_in,): the streaming path.

        A non-finite input gives NaN probabilities (the decision stage treats those as no evidence).
        Re-entrant: no buffers are shared between calls.
        """
        if self._weights is None:
            self._require_trained()
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.layer_sizes[0],):
            raise DataError(f"feature row has shape {x.shape}, expected ({self.n_in},)")
        h = x
        for w, b in self._hidden_layers:
            h = np.dot(w, h)
            h += b
            np.tanh(h, out=h)
        z = [v + c for v, c in zip(np.dot(self._w_out, h).tolist(), self._b_out, strict=True)]
        m = max(z)
        if m != m:  # NaN input
            return np.full(N_CLASSES, np.nan)
        e = [math.exp(v - m) for v in z]
        s = sum(e)
        return np.array([v / s for v in e])

    def predict(self, X) -> np.ndarray:
        """Most probable class index per row, shape (N,)."""
        return self.predict_proba(X).argmax(axis=1)

    def accuracy(self, X, y) -> float:
        """Fraction of rows whose most probable class equals the label."""
        y = _labels(y, len(np.atleast_2d(X)))
        return float((self.predict(X) == y).mean()) if len(y) else float("nan")

    def confusion(self, X, y) -> np.ndarray:
        """5x5 int64 confusion matrix C[true, predicted], class order `CLASSES`."""
        y = _labels(y, len(np.atleast_2d(X)))
        c = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
        np.add.at(c, (y, self.predict(X)), 1)
        return c

    # ------------------------------------------------------------------ training (torch)

    def fit(
        self,
        X,
        y,
        *,
        X_val=None,
        y_val=None,
        seed: int = 0,
        optimizer: str = "lbfgs",
        epochs: int | None = None,
        batch_size: int = 256,
        lr: float | None = None,
        weight_decay: float = 1e-4,
        class_weight: None | str | Sequence[float] | Mapping = None,
        sample_weight=None,
        patience: int | None = None,
        progress: ProgressCallback | None = None,
        threads: int = 1,
    ) -> MLP:
        """Train in place and return self.

        ``optimizer``: ``"lbfgs"`` (full batch; ``epochs`` = L-BFGS iterations, default 300; ``lr``
        default 1 with strong-Wolfe line search) or ``"adam"`` (minibatches of ``batch_size``
        shuffled per epoch; ``epochs`` default 200; ``lr`` default 1e-2).
        ``class_weight``: None, ``"balanced"`` (inverse class frequency), a sequence of 5 weights,
        or a mapping from class index or name to weight (missing classes weigh 1). Multiplied
        with ``sample_weight`` (shape (N,), non-negative) if both are given.
        With validation data the weights of the iteration with the lowest validation loss
        (class-weighted cross-entropy, no penalty) are kept; ``patience`` stops the run after that
        many iterations without improvement. Without validation data the final weights are kept.
        ``progress(iteration, train_loss, val_loss | None)`` is called after every iteration
        (``train_loss`` is the weighted cross-entropy without the L2 penalty).
        """
        import torch

        X = _features(X, self.n_in, "X")
        y = _labels(y, len(X))
        if len(X) == 0:
            raise DataError("no training rows")
        has_val = X_val is not None or y_val is not None
        if has_val:
            if X_val is None or y_val is None:
                raise DataError("give both X_val and y_val, or neither")
            X_val = _features(X_val, self.n_in, "X_val")
            y_val = _labels(y_val, len(X_val))
            if len(X_val) == 0:
                raise DataError("no validation rows")
        cw = _class_weights(class_weight, y)
        w = cw[y]
        if sample_weight is not None:
            sw = np.asarray(sample_weight, dtype=np.float64)
            if sw.shape != (len(X),) or not np.isfinite(sw).all() or (sw < 0).any():
                raise DataError(f"sample_weight must be {len(X)} finite non-negative values")
            w = w * sw
        if not w.sum() > 0:
            raise DataError("all training weights are zero")
        if optimizer not in ("lbfgs", "adam"):
            raise ValueError(f"optimizer must be 'lbfgs' or 'adam', not {optimizer!r}")
        if epochs is None:
            epochs = 300 if optimizer == "lbfgs" else 200
        if epochs < 1 or batch_size < 1 or weight_decay < 0 or (patience is not None and patience < 1):
            raise ValueError("epochs, batch_size and patience must be >= 1, weight_decay >= 0")

        mean = X.mean(axis=0)
        std = X.std(axis=0)
        std[~(std > 1e-12)] = 1.0

        old_threads = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                net = _make_torch_mlp(self.layer_sizes, mean, std)
                gen = torch.Generator().manual_seed(seed)
                val = (X_val, y_val, cw[y_val]) if has_val else None
                opts = {"epochs": epochs, "batch_size": batch_size, "lr": lr, "weight_decay": weight_decay}
                self._train(torch, net, (X, y, w), val, optimizer, opts, patience, progress, gen)
        finally:
            torch.set_num_threads(old_threads)

        # Export: fold the input standardisation into the first layer.
        linears = net.linears
        ws = [lin.weight.detach().numpy().copy() for lin in linears]
        bs = [lin.bias.detach().numpy().copy() for lin in linears]
        w0 = ws[0] / std
        bs[0] = bs[0] - w0 @ mean
        ws[0] = w0
        self._set_weights(ws, bs)
        self._net = net
        self.info = {
            "optimizer": optimizer,
            "seed": int(seed),
            "epochs": int(epochs),
            "weight_decay": float(weight_decay),
            "iterations_run": len(self.history),
            "best_iteration": self.best_iteration,
            "train_rows": len(X),
            "val_rows": len(X_val) if has_val else 0,
        }
        return self

    def _train(self, torch, net, data, val, optimizer, opts, patience, progress, gen) -> None:
        X, y, w = data
        epochs, batch_size, lr, weight_decay = opts["epochs"], opts["batch_size"], opts["lr"], opts["weight_decay"]
        Xt = torch.from_numpy(X)
        yt = torch.from_numpy(y)
        wt = torch.from_numpy(w)
        wsum = float(w.sum())
        ce = torch.nn.functional.cross_entropy
        params = list(net.parameters())
        mats = [lin.weight for lin in net.linears]

        def data_loss(xb, yb, wb, wb_sum):
            return (ce(net(xb), yb, reduction="none") * wb).sum() / wb_sum

        def penalty():
            return 0.5 * weight_decay * sum((m * m).sum() for m in mats) if weight_decay else 0.0

        if val is not None:
            Xv, yv, wv = (torch.from_numpy(a) for a in val)
            wv_sum = float(val[2].sum())

        self.history = []
        self.best_iteration = None
        best_val = math.inf
        best_state = None
        since_best = 0

        if optimizer == "lbfgs":
            opt = torch.optim.LBFGS(
                params,
                lr=1.0 if lr is None else lr,
                max_iter=1,
                max_eval=25,
                history_size=20,
                line_search_fn="strong_wolfe",
                tolerance_grad=1e-9,
                tolerance_change=1e-12,
            )

            def closure():
                opt.zero_grad()
                loss = data_loss(Xt, yt, wt, wsum) + penalty()
                loss.backward()
                return loss
        else:
            opt = torch.optim.Adam(params, lr=1e-2 if lr is None else lr)
        n = len(X)

        for it in range(1, epochs + 1):
            net.train()
            if optimizer == "lbfgs":
                n_before = opt.state[params[0]].get("n_iter", 0)
                opt.step(closure)
                converged = opt.state[params[0]].get("n_iter", 0) == n_before
            else:
                converged = False
                perm = torch.randperm(n, generator=gen)
                for start in range(0, n, batch_size):
                    idx = perm[start : start + batch_size]
                    wb = wt[idx]
                    wb_sum = float(wb.sum())
                    if wb_sum <= 0:
                        continue
                    opt.zero_grad()
                    loss = data_loss(Xt[idx], yt[idx], wb, wb_sum) + penalty()
                    loss.backward()
                    opt.step()
            with torch.no_grad():
                train_loss = float(data_loss(Xt, yt, wt, wsum))
                val_loss = float(data_loss(Xv, yv, wv, wv_sum)) if val is not None else None
            if not math.isfinite(train_loss):
                raise DataError(f"training diverged at iteration {it} (loss {train_loss})")
            self.history.append((it, train_loss, val_loss))
            if progress is not None:
                progress(it, train_loss, val_loss)
            if val_loss is not None:
                if val_loss < best_val:
                    best_val = val_loss
                    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                    self.best_iteration = it
                    since_best = 0
                else:
                    since_best += 1
                    if patience is not None and since_best >= patience:
                        break
            if converged:
                break
        if best_state is not None:
            net.load_state_dict(best_state)
        elif val is None:
            self.best_iteration = len(self.history)

    # ------------------------------------------------------------------ files

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to ``path`` (an .npz archive, no pickle) atomically; return the path."""
        self._require_trained()
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(FORMAT),
            "classes": np.array(CLASSES),
            "layer_sizes": np.array(self.layer_sizes, dtype=np.int64),
            "feature_names": np.array(self.feature_names or (), dtype=np.str_),
            "info": np.array(json.dumps(self.info, sort_keys=True)),
        }
        for i, (w, b) in enumerate(zip(self._weights, self._biases, strict=True)):
            arrays[f"W{i}"] = w
            arrays[f"b{i}"] = b
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> MLP:
        """Read a model written by `save`; raise `ModelFileError` naming the file and the problem."""
        path = Path(path)

        def bad(problem: str) -> ModelFileError:
            return ModelFileError(f"{path}: {problem}".replace("\n", " "))

        try:
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise bad("not an .npz archive (a single .npy array)")
            try:
                arrays = {k: z[k] for k in z.files}
            finally:
                z.close()
        except FileNotFoundError:
            raise bad("no such file") from None
        except IsADirectoryError:
            raise bad("is a directory, not a model file") from None
        except ModelFileError:
            raise
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, UnicodeError) as e:
            raise bad(f"not a readable .npz archive ({type(e).__name__}: {e})") from None

        def take(name: str, kind: str, ndim: int) -> np.ndarray:
            if name not in arrays:
                raise bad(f"missing array {name!r}")
            a = arrays.pop(name)
            if a.dtype.kind not in kind:
                raise bad(f"array {name!r} has dtype {a.dtype}, expected {_KIND_NAMES[kind]}")
            if a.ndim != ndim:
                raise bad(f"array {name!r} has shape {a.shape}, expected {ndim} dimension(s)")
            return a

        fmt = str(take("format", "U", 0))
        if fmt != FORMAT:
            raise bad(f"format version {fmt!r} is not supported (expected {FORMAT!r})")
        classes = tuple(str(c) for c in take("classes", "U", 1))
        if classes != CLASSES:
            raise bad(f"classes {classes} differ from {CLASSES}")
        sizes = tuple(int(s) for s in take("layer_sizes", "iu", 1))
        if len(sizes) < 3 or any(not 1 <= s <= _MAX_WIDTH for s in sizes) or sizes[-1] != N_CLASSES:
            raise bad(f"layer_sizes {sizes} is not an architecture n_in-hidden...-{N_CLASSES}")
        names = None
        if "feature_names" in arrays:
            fn = take("feature_names", "U", 1)
            if len(fn) not in (0, sizes[0]):
                raise bad(f"{len(fn)} feature names for {sizes[0]} inputs")
            names = tuple(str(f) for f in fn) or None
        info: dict = {}
        if "info" in arrays:
            try:
                info = json.loads(str(take("info", "U", 0)))
            except json.JSONDecodeError:
                info = None
            if not isinstance(info, dict):
                raise bad("array 'info' is not a JSON object")
        ws, bs = [], []
        for i in range(len(sizes) - 1):
            for name, shape, out in ((f"W{i}", (sizes[i + 1], sizes[i]), ws), (f"b{i}", (sizes[i + 1],), bs)):
                a = take(name, "f", len(shape))
                if a.shape != shape:
                    raise bad(f"array {name!r} has shape {a.shape}, expected {shape}")
                if not np.isfinite(a).all():
                    raise bad(f"array {name!r} holds non-finite values (NaN or inf)")
                out.append(a.astype(np.float64))
        if arrays:
            raise bad(f"unexpected array(s) {sorted(arrays)}")
        model = cls(sizes[0], sizes[1:-1], feature_names=names)
        model._set_weights(ws, bs)
        model.info = info
        return model


_KIND_NAMES = {"U": "a string", "iu": "integers", "f": "floats"}


def _features(X, n_in: int, what: str) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != n_in:
        raise DataError(f"{what} has shape {X.shape}, expected (N, {n_in})")
    if not np.isfinite(X).all():
        raise DataError(f"{what} holds non-finite values")
    return np.ascontiguousarray(X)


def _labels(y, n: int) -> np.ndarray:
    y = np.asarray(y)
    if y.ndim != 1 or len(y) != n:
        raise DataError(f"labels have shape {y.shape}, expected ({n},)")
    if y.dtype.kind not in "iu":
        if y.dtype.kind == "f" and np.all(np.isfinite(y)) and np.all(y == np.round(y)):
            y = y.astype(np.int64)
        else:
            raise DataError(f"labels must be class indices 0..{N_CLASSES - 1}, got dtype {y.dtype}")
    if len(y) and (y.min() < 0 or y.max() >= N_CLASSES):
        raise DataError(f"labels must be class indices 0..{N_CLASSES - 1}")
    return y.astype(np.int64)


def _class_weights(class_weight, y: np.ndarray) -> np.ndarray:
    if class_weight is None:
        return np.ones(N_CLASSES)
    if isinstance(class_weight, str):
        if class_weight != "balanced":
            raise ValueError(f"class_weight must be None, 'balanced', a sequence or a mapping, not {class_weight!r}")
        counts = np.bincount(y, minlength=N_CLASSES).astype(np.float64)
        cw = np.where(counts > 0, len(y) / (N_CLASSES * np.maximum(counts, 1)), 1.0)
    elif isinstance(class_weight, Mapping):
        cw = np.ones(N_CLASSES)
        for k, v in class_weight.items():
            idx = CLASSES.index(k) if isinstance(k, str) else int(k)
            if not 0 <= idx < N_CLASSES:
                raise ValueError(f"class_weight key {k!r} is not a class")
            cw[idx] = float(v)
    else:
        cw = np.asarray(class_weight, dtype=np.float64)
        if cw.shape != (N_CLASSES,):
            raise ValueError(f"class_weight needs {N_CLASSES} values, got shape {cw.shape}")
    if not np.isfinite(cw).all() or (cw < 0).any():
        raise ValueError("class weights must be finite and non-negative")
    return cw


def _torch_module_class():
    import torch

    class TorchMLP(torch.nn.Module):
        """Standardise -> (Linear -> tanh)* -> Linear; outputs logits. float64."""

        def __init__(self, sizes, mean, std):
            super().__init__()
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float64))
            self.register_buffer("std", torch.as_tensor(std, dtype=torch.float64))
            self.linears = torch.nn.ModuleList(
                torch.nn.Linear(a, b, dtype=torch.float64) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
            )
            for lin in self.linears:
                torch.nn.init.xavier_uniform_(lin.weight)
                torch.nn.init.zeros_(lin.bias)

        def forward(self, x):
            h = (x - self.mean) / self.std
            for lin in self.linears[:-1]:
                h = torch.tanh(lin(h))
            return self.linears[-1](h)

    return TorchMLP


def _make_torch_mlp(sizes, mean, std):
    """The torch twin of an MLP (class defined on first use so importing this module skips torch)."""
    global _TORCH_MLP
    if _TORCH_MLP is None:
        _TORCH_MLP = _torch_module_class()
    return _TORCH_MLP(sizes, mean, std)


_TORCH_MLP = None
