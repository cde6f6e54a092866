"""A model directory: everything detection needs, as plain files, checked before use.

    manifest.json   format, versions, training seed, data hash, fits, accuracy, feature list,
                    decision rule, and the SHA-256 of every other file
    hw.npz          the Hammerstein-Wiener parameters (np.savez, loaded with allow_pickle=False)
    mlp.npz         the classifier weights (same)
    norm.npz        per-feature fault-free mean and std the classifier's inputs are scaled by
    profile.json    the vehicle profile the model's ticks are built with (absent: this project's simulator)

Nothing is unpickled and no code runs on load; a file whose hash differs from the manifest, a
missing file or another format version is refused with one line naming the problem.
"""

from __future__ import annotations

import ast
import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from quadfdi.core.profile import VehicleProfile
from quadfdi.core.profile import load as load_profile
from quadfdi.core.profile import save as save_profile

from .classifier import MLP
from .decision import DecisionRule
from .errors import ModelFileError
from .flight_gate import recorded_flight_gate
from .hammerstein_wiener import HammersteinWiener
from .imu_lag import check_lags
from .residuals import FEATURES

FORMAT = "quadfdi-model-1"
#: The feature code a model was trained with: the classifier's inputs mean nothing with other code.
FEATURE_SOURCES = ("regressors.py", "residuals.py", "pwl.py", "hammerstein_wiener.py", "imu_lag.py")
FILES = ("hw.npz", "mlp.npz", "norm.npz")
PROFILE_FILE = "profile.json"
#: The committed default model, used whenever no --model is given.
DEFAULT_DIR = Path(__file__).parent / "default"
#: Scaled features are clipped here: far outside training, a tanh net's answer means nothing.
CLIP = 50.0


@dataclass
class Bundle:
    """HW model + classifier + normalisation + decision rule, with the manifest's facts."""

    hw: HammersteinWiener
    mlp: MLP | None  # None: residuals only (an identified HW model without a classifier yet)
    features: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray
    rule: DecisionRule = field(default_factory=DecisionRule)
    info: dict = field(default_factory=dict)
    profile: VehicleProfile | None = None  # None: this project's simulator
    digest: str = ""  # of the manifest it was loaded from (names the model in a run's settings)

    def __post_init__(self) -> None:
        unknown = [f for f in self.features if f not in FEATURES]
        if unknown:
            raise ModelFileError(f"model uses unknown features {unknown}")
        self.index = np.array([FEATURES.index(f) for f in self.features], np.int64)

    def scale(self, raw: np.ndarray) -> np.ndarray:
        """Raw features (..., N_FEATURES) -> the classifier's scaled inputs (..., len(features))."""
        return np.clip((raw[..., self.index] - self.mean) / self.std, -CLIP, CLIP)

    def save(self, folder: str | Path) -> Path:
        """Write the directory; the manifest goes last and names every file's hash."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.hw.save(folder / "hw.npz")
        self.mlp.save(folder / "mlp.npz")
        with open(folder / "norm.npz", "wb") as fh:
            np.savez(fh, mean=self.mean, std=self.std)
        files = FILES
        if self.profile is not None:
            save_profile(self.profile, folder / PROFILE_FILE)
            files += (PROFILE_FILE,)
        manifest = {"format": FORMAT, "feature_code": feature_code(), "features": list(self.features),
                    "rule": asdict(self.rule),
                    "files": {name: _sha256(folder / name) for name in files}, **self.info}
        (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
        return folder

    @property
    def imu_lags(self) -> tuple[float, ...]:
        """The IMU lags (ticks) its kinematic residuals are taken at the best of (models.imu_lag); (0,): none."""
        return tuple(float(v) for v in self.info.get("imu_lags", (0.0,)))

    @property
    def residuals_only(self) -> bool:
        """Whether this is an identified HW model without a classifier: residuals, no classes."""
        return self.mlp is None

    @classmethod
    def load(cls, folder: str | Path | None = None, residuals_only: bool = False) -> Bundle:
        """Read and verify a model directory (the committed default when folder is None). With
        `residuals_only`, a folder from `quadfdi identify` (hw.npz and profile.json, no classifier yet)
        is taken too, as a model that gives residuals and no classes."""
        folder = Path(folder) if folder is not None else DEFAULT_DIR
        path = folder / "manifest.json"
        if not folder.is_dir():
            raise ModelFileError(f"{folder}: not a model directory")
        try:
            text = path.read_text()
            manifest = json.loads(text)
        except FileNotFoundError:
            if (folder / "hw.npz").is_file() and residuals_only:
                return cls._identified(folder)
            if (folder / "hw.npz").is_file():
                raise ModelFileError(f"{folder}: a Hammerstein-Wiener model from `quadfdi identify`, not yet a "
                                     f"detector (no manifest.json): `quadfdi train --hw {folder} --out MODEL` makes "
                                     "one") from None
            raise ModelFileError(f"{folder}: no manifest.json (not a model directory)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ModelFileError(f"{path}: unreadable manifest ({exc})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            found = manifest.get("format") if isinstance(manifest, dict) else None
            raise ModelFileError(f"{path}: model format {found!r}, this quadfdi reads {FORMAT!r}")
        if manifest.get("feature_code") != feature_code():
            raise ModelFileError(f"{path}: trained with other feature code than this quadfdi's "
                                 "(retrain it with `quadfdi train`)")
        hashes = manifest.get("files")
        if not isinstance(hashes, dict):
            raise ModelFileError(f"{path}: no file hashes")
        for name in FILES:
            if not (folder / name).is_file():
                raise ModelFileError(f"{folder / name}: missing")
            if _sha256(folder / name) != hashes.get(name):
                raise ModelFileError(f"{folder / name}: SHA-256 differs from the manifest (tampered or mismatched)")
        try:
            with np.load(folder / "norm.npz", allow_pickle=False) as norm:
                mean, std = np.asarray(norm["mean"], float), np.asarray(norm["std"], float)
            rule = DecisionRule(**manifest["rule"])
            features = tuple(manifest["features"])
        except (KeyError, TypeError, ValueError, OSError) as exc:
            raise ModelFileError(f"{folder}: malformed model ({exc})") from None
        if mean.shape != (len(features),) or std.shape != mean.shape or not np.all(std > 0) \
                or not np.all(np.isfinite(mean)):
            raise ModelFileError(f"{folder / 'norm.npz'}: normalisation does not match the {len(features)} features")
        profile = None
        if PROFILE_FILE in hashes:
            if not (folder / PROFILE_FILE).is_file():
                raise ModelFileError(f"{folder / PROFILE_FILE}: missing")
            if _sha256(folder / PROFILE_FILE) != hashes[PROFILE_FILE]:
                raise ModelFileError(f"{folder / PROFILE_FILE}: SHA-256 differs from the manifest (tampered or "
                                     "mismatched)")
            profile = load_profile(folder / PROFILE_FILE)
        mlp = MLP.load(folder / "mlp.npz")
        if mlp.n_in != len(features):
            raise ModelFileError(f"{folder / 'mlp.npz'}: classifier takes {mlp.n_in} inputs, manifest lists "
                                 f"{len(features)} features")
        info = {k: v for k, v in manifest.items() if k not in ("format", "feature_code", "features", "rule", "files")}
        try:
            check_lags(info.get("imu_lags", (0.0,)))
        except (TypeError, ValueError) as exc:
            raise ModelFileError(f"{path}: imu_lags: {exc}") from None
        try:
            recorded_flight_gate(info)
        except ModelFileError as exc:
            raise ModelFileError(f"{path}: {exc}") from None
        return cls(HammersteinWiener.load(folder / "hw.npz"), mlp, features, mean, std, rule, info, profile,
                   hashlib.sha256(text.encode()).hexdigest()[:16])


    @classmethod
    def _identified(cls, folder: Path) -> Bundle:
        """An identify folder: its HW model and the profile it was identified with, no classifier."""
        profile = load_profile(folder / PROFILE_FILE) if (folder / PROFILE_FILE).is_file() else None
        return cls(HammersteinWiener.load(folder / "hw.npz"), None, (), np.zeros(0), np.ones(0),
                   info={"residuals_only": True}, profile=profile, digest=_sha256(folder / "hw.npz")[:16])


def feature_code() -> str:
    """SHA-256 (first 16 hex digits) of the code that computes the classifier's inputs: the syntax trees
    of its sources without their imports, so that moving a name to another module, a comment or the
    layout of a line does not orphan every trained model, while any change to what runs does."""
    digest = hashlib.sha256()
    for name in FEATURE_SOURCES:
        digest.update(code_digest((Path(__file__).parent / name).read_text()).encode())
    return digest.hexdigest()[:16]


def code_digest(source: str) -> str:
    """The syntax tree of a module's source with every import statement removed, as text."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            node.body = [n for n in body if not isinstance(n, ast.Import | ast.ImportFrom)] or [ast.Pass()]
    return ast.dump(tree)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
