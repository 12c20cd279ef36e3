"""The reports that evaluation stages write and other stages read, typed (schemas.reports): one writer and
one reader per report kind.

- The scan evaluation (stage ``evaluate-scans``) writes its Table-1 cells as ``settings.json``: a list of
  `SettingRecord`, in Table-1 order (`settings_json`); `scan_settings` reads them back. Its Table 1 as
  markdown is ``table1.md`` (`SCAN_TABLE_FILE`); `scan_table_markdown` reads it.
- The trajectory evaluation (stage ``evaluate-trajectories``) writes a `TrajectoryReport` as
  ``trajectory_metrics.json`` (`write_trajectory_report`); `trajectory_report` reads it back.
- The detection evaluation (stage ``evaluate-detections``) writes its AP rows, a list of `DetectionApRow`, as
  ``detection_ap.json`` and their table as ``detection_ap.md`` (`write_detection_ap`); `detection_ap` and
  `detection_markdown` read them back.
- The tracking evaluation (stage ``evaluate-tracking``) writes a `TrackingReport` as
  ``tracking_metrics.json`` and its table as ``tracking.md`` (`write_tracking_report`); `tracking_report`
  and `tracking_markdown` read them back.

Outside this module, no module names these files. A missing file is an InputError naming the artifact
(a wrong version was given); a file that does not validate is an ArtifactError naming the artifact, the
file and the fields.
"""

from __future__ import annotations

import json
from typing import TypeVar

from pydantic import TypeAdapter, ValidationError

from schemas.reports import DetectionApRow, SettingRecord, TrackingReport, TrajectoryReport
from stages.core.errors import ArtifactError, InputError
from stages.core.store import Artifact, ArtifactWriter

SETTINGS_FILE = "settings.json"
SCAN_TABLE_FILE = "table1.md"
TRAJECTORY_REPORT_FILE = "trajectory_metrics.json"
DETECTION_AP_FILE = "detection_ap.json"
DETECTION_TABLE_FILE = "detection_ap.md"
TRACKING_REPORT_FILE = "tracking_metrics.json"
TRACKING_TABLE_FILE = "tracking.md"

_SETTINGS = TypeAdapter(list[SettingRecord])
_TRAJECTORIES = TypeAdapter(TrajectoryReport)
_DETECTION_AP = TypeAdapter(list[DetectionApRow])
_TRACKING = TypeAdapter(TrackingReport)
T = TypeVar("T")


def settings_json(records: list[SettingRecord]) -> bytes:
    """The bytes of ``settings.json``: the records in the given order, each with its keys in field order,
    indented by 2."""
    return json.dumps([record.model_dump() for record in records], indent=2).encode()


def write_trajectory_report(writer: ArtifactWriter, report: TrajectoryReport) -> None:
    """Write ``trajectory_metrics.json`` (the artifact writer's JSON: keys sorted, indented by 2)."""
    writer.write_json(TRAJECTORY_REPORT_FILE, report.model_dump())


def write_detection_ap(writer: ArtifactWriter, rows: list[DetectionApRow], table: str) -> None:
    """Write ``detection_ap.json`` (the rows in the given order, the artifact writer's JSON: keys sorted,
    indented by 2) and ``detection_ap.md`` (``table``, the rows' markdown)."""
    writer.write_json(DETECTION_AP_FILE, [row.model_dump() for row in rows])
    writer.write_bytes(DETECTION_TABLE_FILE, table.encode())


def write_tracking_report(writer: ArtifactWriter, report: TrackingReport, table: str) -> None:
    """Write ``tracking_metrics.json`` (the artifact writer's JSON: keys sorted, indented by 2) and
    ``tracking.md`` (``table``, the report's markdown)."""
    writer.write_json(TRACKING_REPORT_FILE, report.model_dump())
    writer.write_bytes(TRACKING_TABLE_FILE, table.encode())


def _require(artifact: Artifact, name: str, kind: str) -> None:
    """InputError unless ``artifact`` has file ``name`` (without it, it is not a ``kind``)."""
    if name not in artifact.files:
        raise InputError(f"artifact {artifact.stage}/{artifact.version} is not a {kind} (no {name})")


def _read(artifact: Artifact, name: str, kind: str, adapter: TypeAdapter[T]) -> T:
    """File ``name`` of ``artifact`` validated by ``adapter``; InputError when the artifact has no such file
    (it is not a ``kind``), ArtifactError naming the fields when it does not validate."""
    _require(artifact, name, kind)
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


def scan_table_markdown(artifact: Artifact) -> str:
    """Table 1 of a scan evaluation (markdown, as the front page shows it)."""
    _require(artifact, SCAN_TABLE_FILE, "scan evaluation")
    return artifact.read_bytes(SCAN_TABLE_FILE).decode()


def trajectory_report(artifact: Artifact) -> TrajectoryReport:
    """The report of a trajectory evaluation (methods sorted by name, as published)."""
    return _read(artifact, TRAJECTORY_REPORT_FILE, "trajectory evaluation", _TRAJECTORIES)


def detection_ap(artifact: Artifact) -> list[DetectionApRow]:
    """The AP rows of a detection evaluation, in the order written."""
    return _read(artifact, DETECTION_AP_FILE, "detection evaluation", _DETECTION_AP)


def detection_markdown(artifact: Artifact) -> str:
    """The AP table of a detection evaluation (markdown, as the front page shows it)."""
    _require(artifact, DETECTION_TABLE_FILE, "detection evaluation")
    return artifact.read_bytes(DETECTION_TABLE_FILE).decode()


def tracking_report(artifact: Artifact) -> TrackingReport:
    """The report of a tracking evaluation (methods sorted by name, as published)."""
    return _read(artifact, TRACKING_REPORT_FILE, "tracking evaluation", _TRACKING)


def tracking_markdown(artifact: Artifact) -> str:
    """The tracking table of a tracking evaluation (markdown, as the front page shows it)."""
    _require(artifact, TRACKING_TABLE_FILE, "tracking evaluation")
    return artifact.read_bytes(TRACKING_TABLE_FILE).decode()
