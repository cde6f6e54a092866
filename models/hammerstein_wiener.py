"""The Hammerstein-Wiener model: predicts the fault-free outputs (z, roll, pitch, yaw) from telemetry.

One MISO block per output j:

    x_m = f_jm(w_m)                       input piecewise-linear maps (10 breakpoints) of the
                                          physically informed regressors w (models.regressors)
    F(q) v = sum_m B_m(q) x_m + c         linear output-error part, F = (1 - q^-1)(1 - a q^-1)
                                          (a double integrator with one fitted pole: every
                                          channel is an acceleration integrated twice),
                                          B_m = b_m0 + b_m1 q^-1 (nb = 2, delay 0: the inputs of
                                          tick k are means over the interval ending at k)
    y_j = h_j(v)                          output piecewise-linear map (10 breakpoints, monotone)

Fit: an equation-error least-squares start, then scipy.optimize.least_squares on the SIMULATION
error (the model run free from the first two measured outputs), over the breakpoints, values, a,
B and c together, with a small ridge that keeps the maps near the identity (the maps and B share
a scale, so something must pin it). Save and load as one .npz (no pickle).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits

from quadfdi.core.jit import kernel
from quadfdi.core.names import OUTPUTS

from .errors import DataError, ModelFileError
from .flight import Flight
from .pwl import N_BREAKPOINTS, PiecewiseLinear
from .regressors import NAMES, regressors

FORMAT = "quadfdi-hw-1"
#: Weight of the ridge that keeps the maps near the identity, relative to the data term.
RIDGE = 1e-3


@kernel
def simulate_linear(x, a, b, c, restart, v_meas, out):
    """Run F(q) v = B(q) x + c over x (N, M); the two ticks from each restart row (and from row 0)
    take the measured v_meas, after that the model runs free."""
    n, m = x.shape
    for k in range(n):
        if k < 2 or restart[k] or restart[k - 1]:
            out[k] = v_meas[k]
            continue
        acc = (1.0 + a) * out[k - 1] - a * out[k - 2] + c
        for i in range(m):
            acc += b[i, 0] * x[k, i] + b[i, 1] * x[k - 1, i]
        out[k] = acc
    return out


@dataclass
class OutputModel:
    """One output's block: input maps, linear part, output map."""

    inputs: list[PiecewiseLinear]
    a: float
    b: np.ndarray  # (M, 2): b_m0, b_m1
    c: float
    output: PiecewiseLinear

    def mapped(self, w: np.ndarray) -> np.ndarray:
        """The input maps applied to regressors w (N, M)."""
        return np.column_stack([f(w[:, i]) for i, f in enumerate(self.inputs)])

    def simulate(self, w: np.ndarray, y: np.ndarray, restart: np.ndarray) -> np.ndarray:
        """Outputs run free from measured y at the first two ticks and at every restart row."""
        v_meas = self.output.inverse(y)
        x = self.mapped(w)
        v = simulate_linear(x, self.a, self.b, self.c, restart, v_meas, np.empty(y.size))
        return self.output(v)

    # parameter vector for least_squares: input maps (x, v), output map (x, v), a, b, c
    def pack(self) -> np.ndarray:
        parts = [np.concatenate([f.x, f.v]) for f in self.inputs]
        parts += [self.output.x, self.output.v, [self.a], self.b.ravel(), [self.c]]
        return np.concatenate(parts)

    def unpack(self, theta: np.ndarray) -> OutputModel:
        nb, m = self.output.x.size, len(self.inputs)
        i, maps = 0, []
        for f in self.inputs:
            n = f.x.size
            maps.append(PiecewiseLinear(np.sort(theta[i:i + n]), theta[i + n:i + 2 * n]))
            i += 2 * n
        out = PiecewiseLinear(np.sort(theta[i:i + nb]), np.sort(theta[i + nb:i + 2 * nb]))
        i += 2 * nb
        a = float(theta[i])
        b = theta[i + 1:i + 1 + 2 * m].reshape(m, 2)
        return OutputModel(maps, a, b, float(theta[i + 1 + 2 * m]), out)


@dataclass
class HammersteinWiener:
    """sklearn-style estimator: fit(flights) / predict(flight) / simulate(flight, initial_state)."""

    n_breakpoints: int = N_BREAKPOINTS
    max_nfev: int = 60  # simulation-error evaluations per parameter; 0 = equation-error start only
    blocks: list[OutputModel] = field(default_factory=list)
    rate_hz: float = 0.0

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, flights: list[Flight]) -> HammersteinWiener:
        """Identify all four blocks from fault-free flights (concatenated; each starts afresh)."""
        if not flights:
            raise DataError("no flights to identify from")
        flight = Flight.concat(flights)
        check_identifiable(flight)
        self.rate_hz = flight.rate_hz
        w_all = regressors(flight)
        # small matrices: extra BLAS threads only spin, and on busy cores they slow the fit 5-20x
        with threadpool_limits(limits=1, user_api="blas"):
            self.blocks = [self._fit_block(w_all[j], flight.y[:, j], flight.reset) for j in range(len(OUTPUTS))]
        return self

    def _fit_block(self, w: np.ndarray, y: np.ndarray, reset: np.ndarray) -> OutputModel:
        start = _equation_error_start(w, y, reset, self.n_breakpoints)
        if self.max_nfev == 0:
            return start
        theta0 = start.pack()
        ref = theta0.copy()
        scale = np.maximum(np.abs(ref), 1e-3)
        y_scale = max(float(np.std(y)), 1e-6)
        weight = np.sqrt(RIDGE * y.size)

        def residual(theta: np.ndarray) -> np.ndarray:
            try:
                model = start.unpack(theta)
            except ModelFileError:
                return np.full(y.size + theta.size, 1e6)
            err = (model.simulate(w, y, reset) - y) / y_scale
            return np.concatenate([np.nan_to_num(err, nan=1e6, posinf=1e6, neginf=-1e6),
                                   weight * (theta - ref) / scale / np.sqrt(theta.size)])

        result = least_squares(residual, theta0, x_scale=scale, max_nfev=self.max_nfev * theta0.size,
                               method="trf")
        best = start.unpack(result.x)
        if _sse(best, w, y, reset) > _sse(start, w, y, reset):
            return start
        return best

    # -- prediction ------------------------------------------------------------------------
    def predict(self, flight: Flight) -> np.ndarray:
        """Free-run simulation from the flight's first two measured outputs (and its resets)."""
        return self.simulate(flight, flight.reset)

    def simulate(self, flight: Flight, restart: np.ndarray) -> np.ndarray:
        """(N, 4) outputs run free, restarting from the measurements wherever `restart` is set."""
        self._check_fitted()
        w_all = regressors(flight)
        return np.column_stack([blk.simulate(w_all[j], flight.y[:, j], restart) for j, blk in enumerate(self.blocks)])

    def _check_fitted(self) -> None:
        if len(self.blocks) != len(OUTPUTS):
            raise ModelFileError("Hammerstein-Wiener model is not fitted")

    # -- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the parameters as one .npz of plain arrays."""
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT), "rate_hz": np.array(self.rate_hz)}
        for j, (name, blk) in enumerate(zip(OUTPUTS, self.blocks, strict=True)):
            for i, f in enumerate(blk.inputs):
                arrays[f"{name}.in{i}.x"], arrays[f"{name}.in{i}.v"] = f.x, f.v
            arrays[f"{name}.out.x"], arrays[f"{name}.out.v"] = blk.output.x, blk.output.v
            arrays[f"{name}.a"], arrays[f"{name}.b"], arrays[f"{name}.c"] = (np.array(blk.a), blk.b,
                                                                             np.array(blk.c))
            assert len(blk.inputs) == len(NAMES[j])
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> HammersteinWiener:
        """Read a model written by save(); anything missing, malformed or non-finite is refused."""
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except FileNotFoundError:
            raise ModelFileError(f"{path}: no such file") from None
        except (OSError, ValueError) as exc:
            raise ModelFileError(f"{path}: not a Hammerstein-Wiener .npz file ({exc})") from None
        try:
            if str(arrays["format"]) != FORMAT:
                raise ModelFileError(f"{path}: format {str(arrays['format'])!r}, expected {FORMAT!r}")
            blocks = []
            for j, name in enumerate(OUTPUTS):
                maps = [PiecewiseLinear(arrays[f"{name}.in{i}.x"], arrays[f"{name}.in{i}.v"])
                        for i in range(len(NAMES[j]))]
                out = PiecewiseLinear(arrays[f"{name}.out.x"], arrays[f"{name}.out.v"])
                b = np.asarray(arrays[f"{name}.b"], float)
                a, c = float(arrays[f"{name}.a"]), float(arrays[f"{name}.c"])
                if b.shape != (len(maps), 2) or not np.all(np.isfinite(b)) or not np.isfinite(a + c):
                    raise ModelFileError(f"{path}: {name} linear part is malformed")
                if not out.monotone:
                    raise ModelFileError(f"{path}: {name} output map is not monotone")
                blocks.append(OutputModel(maps, a, b, c, out))
            rate = float(arrays["rate_hz"])
        except KeyError as exc:
            raise ModelFileError(f"{path}: missing array {exc.args[0]!r}") from None
        except ModelFileError as exc:
            msg = str(exc)
            raise ModelFileError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
        return cls(n_breakpoints=blocks[0].output.x.size, blocks=blocks, rate_hz=rate)


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
    """%Fit = 100 (1 - ||y - y_hat|| / ||y - mean(y)||) per column (NaN rows ignored)."""
    y = np.atleast_2d(np.asarray(y, float).T).T
    y_hat = np.atleast_2d(np.asarray(y_hat, float).T).T
    ok = np.all(np.isfinite(y), axis=1) & np.all(np.isfinite(y_hat), axis=1)
    y, y_hat = y[ok], y_hat[ok]
    return 100.0 * (1.0 - np.linalg.norm(y - y_hat, axis=0) / np.linalg.norm(y - y.mean(axis=0), axis=0))


def check_identifiable(flight: Flight, min_seconds: float = 20.0, min_rate_hz: float = 5.0) -> None:
    """Refuse data that cannot identify a model, naming which input or output and why."""
    if flight.n < 3:
        raise DataError(f"only {flight.n} ticks: an identification needs at least {min_seconds:g} s of flight")
    seconds = float(flight.t[-1] - flight.t[0])
    if seconds < min_seconds:
        raise DataError(f"only {seconds:.1f} s of flight: an identification needs at least {min_seconds:g} s")
    if flight.rate_hz < min_rate_hz:
        raise DataError(f"ticks arrive at {flight.rate_hz:.2f} Hz: the model needs at least {min_rate_hz:g} Hz")
    names = ("u_z", "u_phi", "u_theta", "u_psi")
    for i, name in enumerate(names):
        col = flight.u[:, i]
        missing = float(np.mean(~np.isfinite(col)))
        if missing > 0.05:
            raise DataError(f"control input {name} is missing in {100 * missing:.0f} % of ticks "
                            "(no ACTUATOR_CONTROL_TARGET or SERVO_OUTPUT_RAW at the tick rate)")
        if np.nanstd(col) < 1e-9:
            raise DataError(f"control input {name} is constant: it cannot excite the model")
    for j, name in enumerate(OUTPUTS):
        col = flight.y[:, j]
        if float(np.mean(~np.isfinite(col))) > 0.05:
            raise DataError(f"output {name} is missing in more than 5 % of ticks")
        if np.nanstd(col) < 1e-9:
            raise DataError(f"output {name} is constant: nothing to identify")
    bad = ~(np.all(np.isfinite(flight.u), axis=1) & np.all(np.isfinite(flight.y), axis=1))
    if bad.any():
        raise DataError(f"{int(bad.sum())} ticks have missing inputs or outputs; cut them out first")


def _equation_error_start(w: np.ndarray, y: np.ndarray, reset: np.ndarray, n_bp: int) -> OutputModel:
    """Identity maps and (a, B, c) from the one-step equation error with the integrator pole fixed:
    dy_k - a dy_{k-1} = sum_m b_m0 w_mk + b_m1 w_m,k-1 + c."""
    ok = np.ones(y.size + 2, bool)
    for lag in range(3):
        ok[np.flatnonzero(reset) + lag] = False
    ok[:2] = False
    k = np.flatnonzero(ok[: y.size])
    dy = np.diff(y, prepend=y[0])
    cols = [dy[k - 1]] + [w[k, i] for i in range(w.shape[1])] + [w[k - 1, i] for i in range(w.shape[1])]
    cols.append(np.ones(k.size))
    a_mat = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(a_mat, dy[k], rcond=None)
    m = w.shape[1]
    b = np.column_stack([coef[1:1 + m], coef[1 + m:1 + 2 * m]])
    maps = [PiecewiseLinear.identity(w[:, i], n_bp) for i in range(m)]
    return OutputModel(maps, float(coef[0]), b, float(coef[-1]), PiecewiseLinear.identity(y, n_bp))


def _sse(model: OutputModel, w: np.ndarray, y: np.ndarray, reset: np.ndarray) -> float:
    err = model.simulate(w, y, reset) - y
    return float(np.sum(err * err)) if np.all(np.isfinite(err)) else np.inf

