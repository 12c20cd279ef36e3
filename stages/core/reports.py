"""The reports that evaluation stages write and other stages read, typed (schemas.reports): one writer and
one reader per report kind.

- The scan evaluation (stage ``evaluate-scans``) writes its Table-1 cells as ``settings.json``: a list of
  `SettingRecord`, in Table-1 order (`settings_json`); `scan_settings` reads them back.
- The trajectory evaluation (stage ``evaluate-trajectories``) writes a `TrajectoryReport` as
  ``trajectory_metrics.json`` (`write_trajectory_report`); `trajectory_report` reads it back.

Outside this module, no module names these files. A missing file is an InputError naming the artifact
(a wrong version was given); a file that does not validate is an ArtifactError naming the artifact, the
file and the fields.
"""

from __future__ import annotations

import json
from typing import TypeVar

from pydantic import TypeAdapter, ValidationError

from schemas.reports import SettingRecord, TrajectoryReport
from stages.core.errors import ArtifactError, InputError
from stages.core.store import Artifact, ArtifactWriter

SETTINGS_FILE = "settings.json"
TRAJECTORY_REPORT_FILE = "trajectory_metrics.json"

_SETTINGS = TypeAdapter(list[SettingRecord])
_TRAJECTORIES = TypeAdapter(TrajectoryReport)
T = TypeVar("T")


def settings_json(records: list[SettingRecord]) -> bytes:
    """The bytes of ``settings.json``: the records in the given order, each with its keys in field order,
    indented by 2."""
    return json.dumps([record.model_dump() for record in records], indent=2).encode()


def write_trajectory_report(writer: ArtifactWriter, report: TrajectoryReport) -> None:
    """Write ``trajectory_metrics.json`` (the artifact writer's JSON: keys sorted, indented by 2)."""
    writer.write_json(TRAJECTORY_REPORT_FILE, report.model_dump())


def _read(artifact: Artifact, name: str, kind: str, adapter: TypeAdapter[T]) -> T:
    """File ``name`` of ``artifact`` validated by ``adapter``; InputError when the artifact has no such file
    (it is not a ``kind``), ArtifactError naming the fields when it does not validate."""
    if name not in artifact.files:
        raise InputError(f"artifact {artifact.stage}/{artifact.version} is not a {kind} (no {name})")
    try:
        return adapter.validate_python(artifact.read_json(name))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or 'report'}: {e['msg']}" for e in exc.errors(include_url=False)
        )
        raise ArtifactError(f"artifact {artifact.stage}/{artifact.version}: bad {name} ({problems})") from None


def scan_settings(artifact: Artifact) -> list[SettingRecord]:
    """The Table-1 cells of a scan evaluation: one record per (setting, method), in the order written."""
    return _read(artifact, SETTINGS_FILE, "scan evaluation", _SETTINGS)


def trajectory_report(artifact: Artifact) -> TrajectoryReport:
    """The report of a trajectory evaluation (methods sorted by name, as published)."""
    return _read(artifact, TRAJECTORY_REPORT_FILE, "trajectory evaluation", _TRAJECTORIES)
