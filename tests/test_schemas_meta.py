"""Typed artifact metadata: validation of each kind, and the one dataset writer's checks."""

import numpy as np
import pyarrow as pa
import pytest
from pydantic import ValidationError

from schemas.meta import DatasetMeta, DetectionsMeta, DetectorModelMeta, QuarantineRecord
from schemas.tables import boxes_table, frames_table, points_table
from stages.core.config import StageParams
from stages.core.datasets import SequenceTables, load_dataset, publish_dataset, publish_sequence
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.geometry.rangemap import get_preset

TINY = get_preset("tiny-32x512")


class _Params(StageParams):
    name: str
    preset: str = "tiny-32x512"


def _sequence(store: ArtifactStore, name: str, spec=TINY, table_name: str | None = None):
    """A two-frame sequence artifact of empty range maps; ``table_name`` labels its frames rows."""
    frames = np.arange(2)

    def tables() -> SequenceTables:
        zeros = np.zeros((2, spec.height, spec.width))
        return SequenceTables(
            frames=frames_table(spec, table_name or name, frames, 0.1 * frames, np.tile(np.eye(4), (2, 1, 1)),
                                zeros, zeros.astype(bool), np.zeros(2)),
            points=points_table(name, np.zeros(0), np.zeros((0, 4))),
            boxes=boxes_table(name, np.zeros(0), np.zeros(0), [], np.zeros((0, 7))),
        )

    return publish_sequence(store, "test", _Params(name=name, preset=spec.name), name, tables)


def test_dataset_meta_refuses_mismatched_lists() -> None:
    with pytest.raises(ValidationError, match="sequence_names has 1 entries, sequences 2"):
        DatasetMeta(sequences=["a1", "b2"], sequence_names=["a"], range_spec=TINY)
    with pytest.raises(ValidationError, match="repeat a name"):
        DatasetMeta(sequences=["a1", "b2"], sequence_names=["a", "a"], range_spec=TINY)
    with pytest.raises(ValidationError, match="at least 1 item"):
        DatasetMeta(sequences=[], sequence_names=[], range_spec=TINY)


def test_detector_metas_tie_forecasts_to_forecast_scans() -> None:
    DetectionsMeta(detector="clustering", dataset="d", scans="real", rows=0)
    DetectionsMeta(detector="pp", dataset="d", scans="forecast", forecasts="f", model="m", rows=3)
    with pytest.raises(ValidationError, match="forecasts must be given exactly when"):
        DetectionsMeta(detector="pp", dataset="d", scans="forecast", rows=3)
    with pytest.raises(ValidationError, match="forecasts must be given exactly when"):
        DetectorModelMeta(detector="pp", dataset="d", scans="real", forecasts="f", categories=["Car"])
    with pytest.raises(ValidationError, match="at least 1 item"):
        DetectorModelMeta(detector="pp", dataset="d", scans="real", categories=[])


def test_one_writer_round_trips_a_dataset_and_its_spec(tmp_path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    a, b = _sequence(store, "a"), _sequence(store, "b")
    quarantine = [QuarantineRecord(sequence="c", reason="bad file")]
    dataset = publish_dataset(store, "test", _Params(name="ab"), [b, a], quarantine)
    view = load_dataset(store, dataset.version[:8])
    assert view.meta == DatasetMeta(
        sequences=[b.version, a.version], sequence_names=["b", "a"], range_spec=TINY, quarantined=quarantine
    )
    assert view.spec == TINY and {n: s.version for n, s in view.by_name().items()} == {"b": b.version, "a": a.version}
    assert dataset.read_json("dataset.json") == {
        "sequences": {"b": b.version, "a": a.version}, "quarantined": {"c": "bad file"}
    }
    subset = publish_dataset(store, "test", _Params(name="a"), [a])
    assert subset.read_json("dataset.json") == {"sequences": {"a": a.version}}


def test_one_writer_refuses_mixed_specs_and_stray_rows(tmp_path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    a, other = _sequence(store, "a"), _sequence(store, "n", get_preset("nuscenes-hdl32"))
    with pytest.raises(InputError, match="uses range-map spec 'nuscenes-hdl32'.*a dataset has one spec"):
        publish_dataset(store, "test", _Params(name="mixed"), [a, other])
    with pytest.raises(InputError, match=r"sequence x: its frames.parquet holds rows of \['y'\]"):
        _sequence(store, "x", table_name="y")
    assert store.ls("dataset") == []


def test_a_sequence_table_holding_another_sequences_rows_is_refused_by_name(tmp_path) -> None:
    store = ArtifactStore(str(tmp_path))

    def tables() -> SequenceTables:
        zeros = np.zeros((1, TINY.height, TINY.width))
        return SequenceTables(
            frames=frames_table(TINY, "a", np.arange(1), np.zeros(1), np.eye(4)[None], zeros, zeros.astype(bool),
                                np.zeros(1)),
            points=pa.concat_tables([points_table("a", np.zeros(1), np.zeros((1, 4))),
                                     points_table("c", np.zeros(2), np.zeros((2, 4))),
                                     points_table("b", np.zeros(1), np.zeros((1, 4)))]),
            boxes=boxes_table("a", np.zeros(0), np.zeros(0), [], np.zeros((0, 7))),
        )

    with pytest.raises(InputError, match=r"sequence a: its points.parquet holds rows of \['b', 'c'\]"):
        publish_sequence(store, "test", _Params(name="a", preset=TINY.name), "a", tables)
    assert store.ls("ingest") == []
