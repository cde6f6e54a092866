"""The one detector configuration: a model and the vehicle profile its ticks are built with, resolved
in one place for every command that runs a pipeline (daemon, replay, evaluate, identify).

The profile is taken, field by field, with this precedence:

    option given (flag > environment QUADFDI_* > config file)  >  --profile FILE
        >  the settings recorded in the MCAP being replayed  >  the model directory's profile.json
        >  this project's simulator (VehicleProfile())

The model is the one given, else (replaying a daemon's MCAP) the live run's model directory where it is
still at hand, else the committed default. The daemon records what it resolved as MCAP metadata
(`settings`), so `quadfdi replay RUN.mcap` builds the very pipeline the live run had.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadfdi.core.profile import PROFILE_OPTIONS, ProfileError, VehicleProfile, from_dict, load, to_dict

from .align import Aligner
from .bundle import Bundle

#: The MCAP metadata record the daemon writes its settings to.
METADATA_NAME = "quadfdi.detector"
SETTINGS_FORMAT = "quadfdi-detector/1"


@dataclass(frozen=True)
class Detector:
    """A loaded model and the profile its pipeline's ticks are built with."""

    bundle: Bundle
    profile: VehicleProfile
    model: str  # the model directory as given, or "default"

    def aligner(self) -> Aligner:
        """A fresh aligner for this profile."""
        return Aligner(self.profile)

    def settings(self) -> dict[str, Any]:
        """What a run used, for its MCAP metadata: the model (and its manifest's digest) and the profile."""
        return {"format": SETTINGS_FORMAT, "model": self.model, "model_digest": self.bundle.digest,
                "profile": to_dict(self.profile)}

    def notices(self) -> list[str]:
        """What a user should know before the run: a model that gives residuals only."""
        if not self.bundle.residuals_only:
            return []
        return [f"{self.model} is an identified model without a classifier: residuals only, no fault can be "
                "raised"]

    def differences(self, recorded: Mapping[str, Any]) -> list[str]:
        """How this detector differs from a live run's recorded settings (another model, profile fields
        changed by an option): the replay's events may then differ from the live run's."""
        lines = []
        if recorded.get("model_digest") not in (None, self.bundle.digest):
            lines.append(f"recorded with model {recorded.get('model')}, replayed with {self.model}: events may differ")
        if "profile" in recorded:
            mine, theirs = to_dict(self.profile), recorded["profile"]
            changed = [k for k in mine if k != "format" and k in theirs and mine[k] != theirs[k]]
            if changed:
                lines.append(f"replayed with other settings than the live run's ({', '.join(changed)}): events "
                             "may differ")
        return lines


def resolve(model: str | Path | None = None, profile_file: str | Path | None = None,
            options: Mapping[str, Any] | None = None, recorded: Mapping[str, Any] | None = None,
            residuals_only: bool = False) -> Detector:
    """Load the model and resolve the profile (see the module's precedence). `options` holds the
    PROFILE_OPTIONS that were given (None: not given); `recorded` is a replayed run's `settings`;
    `residuals_only` also takes an identified HW model without a classifier (Bundle.load). Without a
    `model`, a replayed run's own model directory is used where it still exists."""
    if model is None and recorded is not None and recorded.get("model", "default") != "default" \
            and Path(recorded["model"]).is_dir():  # the live run's model, where it is still at hand
        model = recorded["model"]
    bundle = Bundle.load(model, residuals_only)
    if profile_file is not None:
        profile = load(profile_file)
    elif recorded is not None and "profile" in recorded:
        profile = from_dict(recorded["profile"], "the settings recorded in the log")
    else:
        profile = bundle.profile or VehicleProfile()
    given = {k: v for k, v in (options or {}).items() if v is not None}
    unknown = sorted(set(given) - set(PROFILE_OPTIONS))
    if unknown:
        raise ProfileError(f"not a profile option: {unknown[0]}")
    return Detector(bundle, profile.with_changes(**given), "default" if model is None else str(Path(model).resolve()))


def recorded_settings(metadata: Mapping[str, Mapping[str, str]]) -> dict[str, Any] | None:
    """The settings a run recorded in its MCAP metadata (name -> string map), None when it recorded none."""
    entry = metadata.get(METADATA_NAME)
    if entry is None or "settings" not in entry:
        return None
    try:
        settings = json.loads(entry["settings"])
    except json.JSONDecodeError as exc:
        raise ProfileError(f"the settings recorded in the log are not valid JSON ({exc})") from None
    if not isinstance(settings, dict) or settings.get("format") != SETTINGS_FORMAT:
        raise ProfileError(f"the settings recorded in the log are of another format "
                           f"({settings.get('format') if isinstance(settings, dict) else settings!r})")
    for key, kinds in (("model", str), ("model_digest", str | None), ("profile", dict)):
        if not isinstance(settings.get(key), kinds):
            raise ProfileError(f"the settings recorded in the log are damaged: {key} is {settings.get(key)!r}")
    return settings


def metadata_of(detector: Detector) -> tuple[str, dict[str, str]]:
    """The MCAP metadata record (name, string map) that records a detector's settings."""
    return METADATA_NAME, {"settings": json.dumps(detector.settings(), sort_keys=True)}

