"""The tuning panel's Save and Load: policy JSON files in the panel's folder, never replaced unless asked.

A part of :class:`jugglelib.tuning.TuningPanel` (:class:`PanelFiles`).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from jugglelib import policy as pol
from jugglelib.policy import JugglingPolicy, PolicyError
from jugglelib.tuning.layout import LAST_SAVED, NO_COMPARE


class PanelFiles:
    """Save and Load (a part of :class:`jugglelib.tuning.TuningPanel`)."""

    # ---- files ----------------------------------------------------------------------------------

    def _scan_files(self) -> None:
        files = sorted(p.name for p in self.policy_dir.glob("*.json")) if self.policy_dir.is_dir() else []
        current = self.files.value
        self.files.options = files
        if current in files:
            self.files.value = current
        chosen = self.compare.value
        self._syncing = True
        try:
            self.compare.options = [NO_COMPARE, LAST_SAVED, *files]
            self.compare.value = chosen if chosen in self.compare.options else NO_COMPARE
        finally:
            self._syncing = False

    def _policy_to_save(self, name: str) -> tuple[JugglingPolicy, str]:
        """The edited pattern as a policy named ``name``, and a note on what happened to the Gaussian.

        A Gaussian of the loaded policy is kept with its covariance and re-centred on the edited pattern
        (it describes the exploration around the via points being tuned); it is dropped when the
        pattern left the reduced view (the Gaussian lives on the 21 reduced parameters).
        """
        edited = dataclasses.replace(self._policy, name=name)
        if self._base.mean is None:
            return edited, ""
        try:
            theta = edited.to_vector(strict=True)
        except pol.NotInReducedViewError:
            return edited, "; its Gaussian was dropped (the pattern is not in the reduced view)"
        return edited.with_gaussian(theta, self._base.cov), "; Gaussian re-centred on the edited pattern"

    def save(self, filename: str | None = None, *, overwrite: bool | None = None) -> Path | None:
        """Save the edited policy to ``policy_dir / filename`` (default: the "save as" field).

        An existing file is replaced only with ``overwrite`` (default: the checkbox); otherwise nothing is
        written and the panel says so. Returns the path written, or None.
        """
        filename = (self.save_name.value if filename is None else filename).strip()
        overwrite = self.overwrite.value if overwrite is None else bool(overwrite)
        if not filename or "/" in filename or "\\" in filename or filename.startswith("."):
            self._say("file", [f"not saved: {filename!r} is not a plain file name"], "#d62728")
            return None
        if not filename.endswith(".json"):
            filename += ".json"
        with self._lock:
            if self._policy is None:
                self._say("file", ["not saved: the sliders do not make a valid policy"], "#d62728")
                return None
            path = self.policy_dir / filename
            existed = path.exists()
            if existed and not overwrite:
                self._say(
                    "file",
                    [f"not saved: {path} exists; tick 'overwrite an existing file' to replace it"],
                    "#b35900",
                )
                return None
            policy, note = self._policy_to_save(Path(filename).stem)
            try:
                policy.save(path, overwrite=overwrite)
            except (OSError, PolicyError) as exc:
                self._say("file", [f"not saved: {exc}"], "#d62728")
                return None
            self.last_saved = policy
            unsafe = "" if self.report.ok else " (WARNING: the pattern is unsafe)"
            verb = "replaced" if existed else "saved"
            self._say("file", [f"{verb} {path}{note}{unsafe}"], "#1a7f37" if self.report.ok else "#b35900")
            self._scan_files()
            if self.compare.value == LAST_SAVED:
                self.compare_with(policy)
            return path

    def load(self, path: str | os.PathLike) -> bool:
        """Load a policy file (a bare name is looked up in ``policy_dir``); a bad file leaves everything as it was.

        Returns True when loaded (the history starts afresh); otherwise the panel shows the reason.
        """
        path = Path(path)
        if not path.is_absolute() and not path.exists():
            path = self.policy_dir / path
        try:
            policy = JugglingPolicy.load(path)
        except PolicyError as exc:
            self._say("file", [f"not loaded: {exc}"], "#d62728")
            return False
        note = self._set_policy(policy, source=path.name)
        lines = [f"loaded {path}"] + ([note] if note else [])
        self._say("file", lines, "#1a7f37" if not note else "#b35900")
        return True
